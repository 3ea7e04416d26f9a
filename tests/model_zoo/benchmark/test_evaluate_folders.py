"""Scoring what users have: a predictions folder that holds more than the split, and a
predictions folder against the annotation folder itself (no converted repository)."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from model_zoo.benchmark import (
    SubmissionError,
    evaluate_annotations,
    evaluate_predictions,
    format_result,
    read_result,
    write_result,
)
from model_zoo.cli import main
from tomd_datasets.dataset import load


def _damaged(mask: np.ndarray, key: int) -> np.ndarray:
    """The ground truth with a different amount of damage per frame."""
    out = mask.copy()
    rows = 2 + key % 7
    out[:rows] = 1 - out[:rows]
    return out


@pytest.fixture(scope="module")
def whole(tiny_repo: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Predictions for every annotated frame of every split, as ``tomd predict`` names them."""
    folder = tmp_path_factory.mktemp("whole") / "masks"
    for split in ("train", "validation", "test"):
        rows = load(tiny_repo, "annotated", split=split, modalities=())
        for i in range(len(rows)):
            row = rows[i]
            mask = _damaged(row["mask"].numpy().astype(np.uint8), int(row["timestamp_ns"]) // 1000)
            path = folder / row["sequence"] / f"{row['timestamp_ns']}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), mask * 255)
    return folder


def _test_only(whole: Path, tiny_repo: Path, out: Path) -> Path:
    rows = load(tiny_repo, "annotated", split="test", modalities=())
    for i in range(len(rows)):
        rel = Path(rows[i]["sequence"]) / f"{rows[i]['timestamp_ns']}.png"
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(whole / rel, out / rel)
    return out


def test_extra_predictions_are_counted_named_and_not_scored(whole, tiny_repo, tmp_path):
    result = evaluate_predictions(whole, tiny_repo, progress=False)
    only = evaluate_predictions(
        _test_only(whole, tiny_repo, tmp_path / "t"), tiny_repo, progress=False
    )
    assert result["overall"] == only["overall"]
    assert result["by_illumination"] == only["by_illumination"]
    assert result["dataset"]["frames"] == 9
    assert "ignored" not in only
    (entry,) = result["ignored"]
    assert entry["what"] == "predictions"
    assert entry["count"] == 81 == len(entry["names"])  # train 72 + validation 9
    assert "not in split 'test' of 'annotated'" in entry["reason"]
    assert all("/" in n for n in entry["names"])
    lines = [ln for ln in format_result(result).splitlines() if "ignored" in ln]
    (line,) = lines
    assert "ignored 81 predictions" in line
    assert "78 more" in line
    again = read_result(write_result(result, tmp_path / "r.json"))  # the reader keeps them
    assert again["ignored"] == result["ignored"]


def test_missing_split_frames_are_still_refused(whole, tiny_repo, tmp_path):
    sub = tmp_path / "sub"
    shutil.copytree(whole, sub)
    test = load(tiny_repo, "annotated", split="test", modalities=())
    victims = [f"{test[i]['sequence']}/{test[i]['timestamp_ns']}" for i in (0, 4)]
    for v in victims:
        (sub / f"{v}.png").unlink()
    with pytest.raises(SubmissionError, match=r"missing predictions for 2 of 9 frames") as info:
        evaluate_predictions(sub, tiny_repo, progress=False)
    assert all(v in str(info.value) for v in victims)
    # a folder of another split's frames only: every frame missing, with the hint
    val = _test_only(whole, tiny_repo, tmp_path / "t")
    with pytest.raises(SubmissionError, match=r"9 of 9 frames.*wrong split"):
        evaluate_predictions(val, tiny_repo, split="validation", progress=False)


def test_annotation_folder_scores_like_the_converted_split(whole, tiny_repo):
    synth = tiny_repo.parent / "synth"
    result = evaluate_annotations(whole, synth / "annotations", [synth / "bags"], progress=False)
    on_split = evaluate_predictions(whole, tiny_repo, progress=False)
    assert result["dataset"]["config"] == "annotations"
    assert result["dataset"]["frames"] == 90  # every annotation, each matched to its frame
    assert "ignored" not in result
    by_key = {(f["sequence"], f["timestamp_ns"]): f for f in result["frames"]}
    for f in on_split["frames"]:  # the same frames: the same counts, lux and level
        mine = by_key[(f["sequence"], f["timestamp_ns"])]
        assert mine["confusion"] == f["confusion"]
        assert mine["illumination"] == f["illumination"]
        assert mine["lux"] == pytest.approx(f["lux"], rel=1e-6)
    assert set(result["by_illumination"]) == {"low", "medium", "high"}


def test_annotation_folder_names_leftovers_and_refuses_gaps(whole, tiny_repo, tmp_path):
    synth = tiny_repo.parent / "synth"
    ann = tmp_path / "ann"
    shutil.copytree(synth / "annotations", ann)
    seq = sorted(p for p in ann.iterdir())[0]
    dropped = sorted(seq.glob("*.png"))[:3]
    for p in dropped:  # three frames no longer annotated: their predictions are extras
        p.unlink()
    (seq / "12345.png").write_bytes(b"")  # stamped far from every frame: matches none
    result = evaluate_annotations(whole, ann, [synth / "bags"], progress=False)
    entries = {e["what"]: e for e in result["ignored"]}
    assert entries["predictions"]["count"] == 3
    assert entries["annotations"]["names"] == [f"{seq.name}/12345.png"]
    assert result["dataset"]["frames"] == 87
    preds = tmp_path / "p"
    shutil.copytree(whole, preds)
    victim = sorted((preds / seq.name).glob("*.png"))[5]
    victim.unlink()
    with pytest.raises(SubmissionError, match=r"missing predictions for 1 of 87 frames") as info:
        evaluate_annotations(preds, ann, [synth / "bags"], progress=False)
    assert victim.stem in str(info.value)


def test_cli_scores_a_whole_recording_folder_and_an_annotation_folder(whole, tiny_repo, capsys):
    assert main(["evaluate", str(tiny_repo), "--predictions", str(whole), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert sum("ignored" in ln for ln in out.splitlines()) == 1
    synth = tiny_repo.parent / "synth"
    argv = ["evaluate", str(synth / "bags"), "--predictions", str(whole)]
    assert main([*argv, "--annotations", str(synth / "annotations"), "--quiet"]) == 0
    assert "on annotations/all (90 frames" in capsys.readouterr().out
    assert main(["evaluate", str(tiny_repo), str(tiny_repo), "--predictions", str(whole)]) == 2
    assert "one converted repository" in capsys.readouterr().err
    assert main(["evaluate", str(synth / "bags"), "--annotations", str(synth)]) == 2
    assert "give both" in capsys.readouterr().err
