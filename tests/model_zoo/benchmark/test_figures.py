"""Figures: the overlay colours, and every PNG written."""

from __future__ import annotations

import numpy as np
import pytest

from model_zoo.benchmark import figures
from model_zoo.benchmark.figures import GT_RGB, PRED_RGB, overlay_masks


def test_overlay_colours():
    rgb = np.zeros((2, 3, 3), np.uint8)
    gt = np.array([[1, 1, 0], [0, 0, 0]])
    pred = np.array([[1, 0, 1], [0, 0, 0]])
    out = overlay_masks(rgb, gt, pred, alpha=1.0)
    assert tuple(out[0, 1]) == GT_RGB  # ground truth only: green
    assert tuple(out[0, 2]) == PRED_RGB  # prediction only: red
    assert out[0, 0, 0] > 200
    assert out[0, 0, 1] > 190
    assert out[0, 0, 2] == 0  # both: yellow
    assert tuple(out[1, 1]) == (0, 0, 0)  # neither: the image


def test_pngs_are_written(tmp_path):
    pytest.importorskip("matplotlib")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (18, 32, 3), dtype=np.uint8)
    mask = np.zeros((18, 32), np.uint8)
    mask[9:, 10:20] = 1
    depth = np.where(rng.random((18, 32)) < 0.1, rng.random((18, 32)) * 30, 0).astype(np.float32)
    frames = [{"rgb": rgb, "mask": mask, "title": "low, 42 lx"}]
    made = [
        figures.prediction_overlays(tmp_path / "p.png", frames, {"a": [mask], "b": [1 - mask]}),
        figures.lidar_overlay(tmp_path / "l.png", rgb, depth),
        figures.lux_over_time(
            tmp_path / "x.png", {"seq": (np.arange(5.0), [40, 50, 3000, 9e4, 8e4])}
        ),
        figures.iou_vs_lux(
            tmp_path / "i.png",
            [
                {
                    "submission": {"name": "m"},
                    "frames": [{"lux": 40.0, "confusion": {"tp": 5, "fp": 1, "fn": 1, "tn": 9}}],
                }
            ],
        ),
    ]
    for path in made:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
