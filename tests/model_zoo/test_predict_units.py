"""``tomd predict``'s pieces that need no recording: options, the overlay, the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model_zoo._predictors import RuntimeOptions
from model_zoo.predict import (
    OVERLAY_ALPHA,
    STAGES,
    PredictConfig,
    PredictReport,
    SourceSummary,
    overlay_image,
    read_report,
)
from tomd_datasets.errors import ConfigError


@pytest.mark.parametrize(
    ("pipeline", "spin", "runs"), [(True, None, False), (False, None, None), (True, True, True)]
)
def test_pipelined_onnx_runtime_does_not_spin_unless_told(
    pipeline: bool, spin: bool | None, runs: bool | None, tmp_path: Path
) -> None:
    cfg = PredictConfig(
        sources=("x.bag",),
        weights="w",
        out=tmp_path,
        pipeline=pipeline,
        runtime=RuntimeOptions(spin=spin),
    )
    assert cfg.model_runtime().spin is runs
    so = cfg.model_runtime().session_options()
    entry = (
        so.get_session_config_entry("session.intra_op.allow_spinning") if runs is not None else ""
    )
    assert entry == {True: "1", False: "0", None: ""}[runs]


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"sources": ()}, "nothing to predict"),
        ({"every": 0}, "--every"),
        ({"start_s": -1.0}, "--start"),
        ({"start_s": 2.0, "end_s": 1.0}, "after --start"),
        ({"size": (0, 10)}, "--size"),
        ({"recording": Path("x.db3")}, "--recording x.db3"),
        ({"recording": Path("x.mcap"), "recording_overlay": "gif"}, "--recording-overlay"),
    ],
)
def test_bad_options_are_refused(changes, needle, tmp_path: Path) -> None:
    fields = {"sources": ("x.bag",), "weights": "w", "out": tmp_path, **changes}
    with pytest.raises(ConfigError, match=needle):
        PredictConfig(**fields).validated()


def test_overlay_tints_only_the_predicted_pixels() -> None:
    left = np.full((4, 6, 3), 100, np.uint8)
    mask = np.zeros((4, 6), np.uint8)
    mask[1, 2] = 1
    out = overlay_image(left, mask)
    expected = np.rint((1 - OVERLAY_ALPHA) * 100 + OVERLAY_ALPHA * np.array([255, 0, 0]))
    assert out[1, 2].tolist() == expected.astype(int).tolist()
    untouched = np.ones((4, 6), bool)
    untouched[1, 2] = False
    assert (out[untouched] == 100).all()
    assert (left == 100).all()  # the input is left alone


def test_report_round_trip_and_statistics(tmp_path: Path) -> None:
    report = PredictReport(model={"name": "m"}, settings={})
    report.sources.append(SourceSummary("seq", "seq.bag", "default", frames=20))
    for i in range(20):  # 1..20 ms in every stage
        for s in STAGES:
            report.latency_s[s].append((i + 1) / 1000)
    report.seconds = 4.0
    d = read_report(report.write(tmp_path))
    assert d["frames"] == 20
    assert d["fps"] == 5.0
    assert d["realtime_factor"] == 0.5
    assert d["latency"]["model"]["median_ms"] == pytest.approx(10.5)
    assert d["latency"]["model"]["p95_ms"] == pytest.approx(19.05)
    assert d["latency"]["frame"]["median_ms"] == pytest.approx(10.5 * len(STAGES))
    assert not list(tmp_path.glob(".*.tmp"))  # written whole, no temporary left


def test_report_of_another_version_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "predict.json"
    path.write_text(json.dumps({"format": "tomd-predict", "report_version": 99}))
    with pytest.raises(ConfigError, match="version 99"):
        read_report(tmp_path)
    path.write_text("{")
    with pytest.raises(ConfigError, match="not a readable"):
        read_report(path)
