"""`tomd demo` end to end, at a reduced size (the full demo is timed by hand; see the README)."""

from __future__ import annotations

import json

import pytest
from huggingface_hub import ModelCard

pytest.importorskip("torch")
pytest.importorskip("matplotlib")


@pytest.mark.slow
def test_demo_small(tmp_path, capsys):
    from model_zoo.cli import main

    out = tmp_path / "demo"
    argv = [
        "demo",
        str(out),
        "--duration",
        "70",
        "--test-m",
        "2",
        "--buffer-m",
        "1",
        "--image-size",
        "64x36",
        "--epochs",
        "2",
        "--batch-size",
        "4",
    ]
    assert main(argv) == 0  # not --quiet: what a newcomer sees
    captured = capsys.readouterr()
    text = captured.out
    # the demo loads splits dozens of times; datasets' "Generating ... split" bars stay off
    assert "Generating" not in captured.err
    assert "Generating" not in text
    assert "(a) low (0-100 lux)" in text
    assert "(d) summary" in text
    assert "split by place: test stretch" in text
    for name in ("dmf_none_rgb_rgb", "dmf_cross_rgb_dd", "dmf_mixed_rgb_rgdd"):
        assert (out / "models" / name / "model.safetensors").is_file()
        result = json.loads((out / "results" / f"{name}.json").read_text())
        assert set(result["by_illumination"]) == {"low", "medium", "high"}
        # scored on every frame of the split file's test stretch
        n_test = (out / "splits.csv").read_text().count(",test\n")
        assert n_test > 15
        assert result["dataset"]["frames"] == result["dataset"]["num_examples"] == n_test
        # the kept model is the best of the two epochs' validations, and says so
        log = json.loads((out / "runs" / name / "train_log.json").read_text())
        ious = [e["iou"]["overall"] or 0.0 for e in log["validation"]]
        assert len(ious) == 2
        assert log["best_step"] == log["validation"][ious.index(max(ious))]["step"]
        kept = json.loads((out / "models" / name / "training.json").read_text())
        assert kept["step"] == log["best_step"]
    assert text.count("IoU on its own training frames") == 4
    assert {p.name for p in (out / "figures").iterdir()} == {
        "predictions.png",
        "lidar_on_image.png",
        "lux_over_time.png",
        "iou_vs_lux.svg",
        "learning_curves.png",
        "camera_lux_views.png",
        "camera_snr.png",
    }
    assert (out / "leaderboard" / "leaderboard.md").is_file()
    page = out / "leaderboard" / "index.html"
    assert f"leaderboard page: {page}" in text
    html = page.read_text()
    for name in ("dmf_none_rgb_rgb", "dmf_mixed_rgb_rgdd"):
        assert '<a class="card-link" href="cards/' in html
        assert f"{name}.json" in {
            p.name.split("-", 1)[1] for p in (page.parent / "results").iterdir()
        }
        card = ModelCard.load(out / "models" / name / "README.md")
        result = json.loads((out / "results" / f"{name}.json").read_text())
        ious = {
            r.dataset_split: r.metric_value
            for r in card.data.eval_results
            if r.metric_type == "iou"
        }
        assert ious["test"] == round(100 * result["overall"]["iou"], 4)
        assert set(ious) == {"test", "test_low", "test_medium", "test_high"}


def test_demo_silences_the_datasets_bars_of_its_own_loads(tmp_path, capsys):
    import datasets
    import pyarrow as pa
    import pyarrow.parquet as pq

    from model_zoo.demo import _datasets_bars_off

    pq.write_table(pa.table({"a": [1, 2, 3]}), tmp_path / "train.parquet")

    def load(n: int) -> list[int]:
        files = {"train": str(tmp_path / "train.parquet")}
        got = datasets.load_dataset("parquet", data_files=files, cache_dir=str(tmp_path / f"c{n}"))
        return got["train"]["a"]

    was_off = datasets.are_progress_bars_disabled()
    datasets.enable_progress_bars()
    try:
        with _datasets_bars_off():
            assert load(0) == [1, 2, 3]
        assert "Generating" not in capsys.readouterr().err
        # outside the demo's loads, datasets' bars are as they were
        assert not datasets.are_progress_bars_disabled()
        assert load(1) == [1, 2, 3]
        assert "Generating train split: 3 examples" in capsys.readouterr().err
        datasets.disable_progress_bars()
        with _datasets_bars_off():
            pass
        assert datasets.are_progress_bars_disabled()
    finally:
        (datasets.disable_progress_bars if was_off else datasets.enable_progress_bars)()
