"""Evaluation of models and prediction folders, and the rejection of malformed submissions."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
import torch

import model_zoo
from model_zoo.benchmark import (
    Confusion,
    ResultFormatError,
    SubmissionError,
    dataset_identity,
    evaluate_model,
    evaluate_predictions,
    read_result,
    write_result,
)
from model_zoo.benchmark.leaderboard import Leaderboard, load_results, validate_result


@pytest.fixture(scope="module")
def scored(tiny_repo, tmp_path_factory):
    """An untrained tiny model scored on the test split, its predictions saved."""
    torch.manual_seed(0)
    spec = model_zoo.get_model_spec("dmf_none_rgb_rgb")
    model = model_zoo.create_model("dmf_none_rgb_rgb", **spec.tiny_kwargs)
    preds = tmp_path_factory.mktemp("preds") / "p"
    result = evaluate_model(
        model, tiny_repo, input_size=(32, 18), batch_size=4, progress=False, save_predictions=preds
    )
    return result, preds


def test_result_is_pooled_at_the_stored_resolution(scored, tiny_repo):
    result, preds = scored
    from tomd_datasets.dataset import load

    test = load(tiny_repo, "annotated", split="test", modalities=())
    assert result["dataset"]["resolution"] == [64, 36]
    assert result["overall"]["pixels"] == len(test) * 64 * 36
    # recount by hand from the saved masks and the ground truth
    total, levels = Confusion(), {}
    for i in range(len(test)):
        row = test[i]
        pred = cv2.imread(
            str(preds / row["sequence"] / f"{row['timestamp_ns']}.png"), cv2.IMREAD_UNCHANGED
        )
        gt = row["mask"].numpy()
        p = pred > 0
        c = Confusion(
            tp=int((p & (gt == 1)).sum()),
            fp=int((p & (gt == 0)).sum()),
            fn=int((~p & (gt == 1)).sum()),
            tn=int((~p & (gt == 0)).sum()),
        )
        total = total + c
        name = ("low", "medium", "high")[int(row["illumination"])]
        levels[name] = levels.get(name, Confusion()) + c
    assert Confusion.from_dict(result["overall"]["confusion"]) == total
    assert result["overall"]["iou"] == pytest.approx(total.iou)
    assert set(result["by_illumination"]) == set(levels) == {"low", "medium", "high"}
    for name, c in levels.items():
        assert Confusion.from_dict(result["by_illumination"][name]["confusion"]) == c
    summed = sum(
        (Confusion.from_dict(e["confusion"]) for e in result["by_illumination"].values()),
        Confusion(),
    )
    assert summed == total
    assert result["speed"]["fps"] > 0
    assert result["metric"]["version"] == "1.0"
    assert result["submission"]["fusion"] == "none"
    validate_result(result, dataset=dataset_identity(tiny_repo, "annotated", "test"))


def test_predictions_folder_scores_like_the_model(scored, tiny_repo):
    result, preds = scored
    again = evaluate_predictions(preds, tiny_repo, progress=False)
    assert again["overall"] == result["overall"]
    assert again["by_illumination"] == result["by_illumination"]
    assert again["speed"] is None
    assert again["submission"]["name"] == "dmf_none_rgb_rgb"  # from the manifest


def _copy(preds, tmp_path, manifest=True):
    out = tmp_path / "sub"
    shutil.copytree(preds, out)
    if not manifest:
        (out / "predictions.json").unlink()
    return out


def test_rejects_wrong_size(scored, tiny_repo, tmp_path):
    sub = _copy(scored[1], tmp_path)
    victim = sorted(sub.rglob("*.png"))[0]
    cv2.imwrite(str(victim), np.zeros((18, 32), np.uint8))
    with pytest.raises(SubmissionError, match="rejected") as info:
        evaluate_predictions(sub, tiny_repo, progress=False)
    assert victim.name in str(info.value)
    assert "64x36" in str(info.value)


def test_rejects_missing_frames(scored, tiny_repo, tmp_path):
    sub = _copy(scored[1], tmp_path)
    victim = sorted(sub.rglob("*.png"))[0]
    victim.unlink()
    with pytest.raises(SubmissionError, match=r"missing predictions for 1 of 9 frames") as info:
        evaluate_predictions(sub, tiny_repo, progress=False)
    assert victim.stem in str(info.value)


def test_rejects_wrong_split(scored, tiny_repo, tmp_path):
    # the manifest says test: scoring it as validation is refused
    with pytest.raises(SubmissionError, match="wrong split"):
        evaluate_predictions(scored[1], tiny_repo, split="validation", progress=False)
    # without a manifest the frame names give it away: none of the split's is there
    sub = _copy(scored[1], tmp_path, manifest=False)
    with pytest.raises(SubmissionError, match=r"missing predictions for 9 of 9.*wrong split"):
        evaluate_predictions(sub, tiny_repo, split="validation", progress=False)


def test_rejects_another_dataset_version(scored, tiny_repo, tmp_path):
    sub = _copy(scored[1], tmp_path)
    m = json.loads((sub / "predictions.json").read_text())
    m["data_sha256"] = "0" * 64
    (sub / "predictions.json").write_text(json.dumps(m))
    with pytest.raises(SubmissionError, match="another version of the dataset"):
        evaluate_predictions(sub, tiny_repo, progress=False)


def test_rejects_undecodable_mask(scored, tiny_repo, tmp_path):
    sub = _copy(scored[1], tmp_path)
    victim = sorted(sub.rglob("*.png"))[0]
    cv2.imwrite(str(victim), np.full((36, 64), 128, np.uint8))
    with pytest.raises(SubmissionError, match="rejected"):
        evaluate_predictions(sub, tiny_repo, progress=False)


def _write(result, path, **edits):
    r = json.loads(json.dumps(result))
    for dotted, value in edits.items():
        cur = r
        *head, last = dotted.split(".")
        for k in head:
            cur = cur[k]
        cur[last] = value
    return write_result(r, path)


def test_result_files_are_validated(scored, tiny_repo, tmp_path):
    result = scored[0]
    ident = dataset_identity(tiny_repo, "annotated", "test")
    good = write_result(result, tmp_path / "good.json")
    assert load_results([good], dataset=ident)[0]["overall"] == read_result(good)["overall"]
    cases = {
        "dataset.split": ("validation", SubmissionError, "wrong split"),
        "dataset.data_sha256": ("f" * 64, SubmissionError, "another dataset version"),
        "dataset.frames": (5, SubmissionError, "missing frames|do not add up"),
        "metric.version": ("0.9", ResultFormatError, "metric version '0.9'"),
        "result_version": (99, ResultFormatError, "result version 99"),
        "overall.iou": (0.999, SubmissionError, "does not follow from its confusion matrix"),
    }
    for dotted, (value, exc, why) in cases.items():
        path = _write(result, tmp_path / f"{dotted}.json", **{dotted: value})
        with pytest.raises(exc, match=why) as info:
            load_results([good, path] if dotted != "dataset.data_sha256" else [path], dataset=ident)
        assert str(path) in str(info.value)
    # another dataset version than the first result, with no reference given
    other = _write(result, tmp_path / "other.json", **{"dataset.data_sha256": "e" * 64})
    with pytest.raises(SubmissionError, match="another dataset version"):
        load_results([good, other])
    # a level that does not add up to overall
    lv = next(iter(result["by_illumination"]))
    c = dict(result["by_illumination"][lv]["confusion"])
    c["tn"] += 1
    broken = json.loads(json.dumps(result))
    from model_zoo.benchmark.metrics import Confusion as C

    broken["by_illumination"][lv].update(confusion=c, **C.from_dict(c).metrics())
    with pytest.raises(SubmissionError, match="do not add up"):
        validate_result(broken)
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(SubmissionError, match="not a readable JSON"):
        load_results([tmp_path / "junk.json"])
    (tmp_path / "other_format.json").write_text(json.dumps({"format": "coco"}))
    with pytest.raises(ResultFormatError, match="not a TOMD result"):
        load_results([tmp_path / "other_format.json"])


def test_result_reader_types_every_field(scored, tmp_path):
    """The one reader gives back what the writer wrote, and names a malformed field."""
    result = scored[0]
    good = write_result(result, tmp_path / "good.json")
    assert read_result(good) == json.loads(json.dumps(result))
    cases = {
        "overall.confusion.tp": ("many", r"overall\.confusion\.tp should be an integer"),
        "dataset.frames": (None, r"dataset\.frames should be an integer, not None"),
        "speed.fps": ("fast", r"speed\.fps should be a number"),
        "by_illumination": ([], r"by_illumination should be an object"),
        "submission.inputs": ("rgb", r"submission\.inputs should be a list"),
    }
    for dotted, (value, why) in cases.items():
        path = _write(result, tmp_path / f"{dotted}.json", **{dotted: value})
        with pytest.raises(ResultFormatError, match=why) as info:
            read_result(path)
        assert str(info.value).startswith(f"{path}: not a TOMD result file: ")
    missing = json.loads(json.dumps(result))
    del missing["dataset"]["data_sha256"]
    with pytest.raises(ResultFormatError, match=r"dataset\.data_sha256 is missing"):
        validate_result(missing, source="r.json")


def test_leaderboard_tables(scored):
    result = scored[0]
    a = json.loads(json.dumps(result))
    b = json.loads(json.dumps(result))
    c = json.loads(json.dumps(result))
    b["submission"].update(name="fused", fusion="mixed", input1="rgb", input2="rgd_d")
    c["submission"].update(name="third", fusion="cross", input1="rgb", input2="dense_depth")
    a["overall"]["iou"], b["overall"]["iou"], c["overall"]["iou"] = 0.5, 0.9, 0.7
    board = Leaderboard([a, b, c])
    t3 = board.table3()
    assert "| fused | RGB | rgD_d |" in t3
    assert "**90.00**" in t3
    assert "<u>70.00</u>" in t3
    assert "50.00" in t3
    assert "**50.00**" not in t3
    assert "<u>50.00</u>" not in t3
    ranking = board.ranking()
    assert ranking.index("fused") < ranking.index("third") < ranking.index("dmf_none_rgb_rgb")
    t4 = board.table4()
    assert "(a) low (0-100 lux)" in t4
    assert "(d) summary" in t4
    assert "| Mixed | RGB | rgD_d | fused |" in t4
    csv4 = board.table4(markdown=False).splitlines()
    assert csv4[0] == "level,data fusion,input 1,input 2,model,accuracy,iou,f1"
    assert len(csv4) == 1 + 3 * 4  # 3 submissions x (3 levels + overall)
    assert any(
        line.startswith("overall,Mixed,RGB,rgD_d,fused,") and ",90.0," in line for line in csv4
    )
