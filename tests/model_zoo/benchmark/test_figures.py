"""Figures: the overlay colours, and every PNG written."""

from __future__ import annotations

import numpy as np
import pytest

from model_zoo.benchmark import BenchmarkError, figures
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


def _read(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not an image"
    return img[..., ::-1].astype(int)  # RGB


def _hues(img):
    """Pixel counts of green-, red- and yellow-dominant colour."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    green = (g > r + 40) & (g > b + 40)
    red = (r > g + 40) & (r > b + 40)
    yellow = (r > b + 40) & (g > b + 40) & (abs(r - g) < 40)
    return int(green.sum()), int(red.sum()), int(yellow.sum())


def test_prediction_overlays_draw_ground_truth_and_predictions(tmp_path):
    pytest.importorskip("matplotlib")
    rgb = np.zeros((36, 64, 3), np.uint8)
    gt = np.zeros((36, 64), np.uint8)
    gt[:, :32] = 1
    frames = [{"rgb": rgb, "mask": gt, "title": "low, 42 lx"}]
    right = _read(figures.prediction_overlays(tmp_path / "right.png", frames, {"a": [gt]}))
    wrong = _read(figures.prediction_overlays(tmp_path / "wrong.png", frames, {"b": [1 - gt]}))
    g_right, r_right, y_right = _hues(right)
    g_wrong, r_wrong, y_wrong = _hues(wrong)
    # a perfect prediction: green (ground truth column) and yellow (overlap), no red
    assert g_right > 200
    assert y_right > 200
    assert r_right == 0
    # the inverted one: red where it predicts, green where it misses, no overlap
    assert r_wrong > 200
    assert g_wrong > g_right
    assert y_wrong == 0


def test_lidar_overlay_draws_the_points(tmp_path):
    pytest.importorskip("matplotlib")
    rgb = np.full((36, 64, 3), 128, np.uint8)
    depth = np.zeros((36, 64), np.float32)
    depth[20, ::4] = np.linspace(2.0, 30.0, 16)
    with_points = _read(figures.lidar_overlay(tmp_path / "p.png", rgb, depth))
    without = _read(figures.lidar_overlay(tmp_path / "n.png", rgb, np.zeros_like(depth)))
    colourful = lambda img: int((img.max(-1) - img.min(-1) > 60).sum())  # noqa: E731
    assert colourful(with_points) > colourful(without) + 16  # 16 coloured dots on the grey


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
    ]
    for path in made:
        img = _read(path)  # decodes, and is a drawing, not a blank canvas
        assert img.shape[0] > 50
        assert img.shape[1] > 50
        assert img.std() > 10


def _frame(seq, t, lux, tp, fp, fn):
    return {
        "sequence": seq,
        "timestamp_ns": t,
        "lux": lux,
        "confusion": {"tp": tp, "fp": fp, "fn": fn, "tn": 9},
    }


def test_iou_vs_lux_is_the_pages_chart_as_a_file(tmp_path):
    """One drawing for the page and the file: a circle per frame with a defined IoU and lux."""
    import xml.etree.ElementTree as ET

    from model_zoo.benchmark import Confusion
    from model_zoo.benchmark._svg import frame_points

    results = [
        {
            "submission": {"name": "m & <n>"},
            "frames": [
                _frame("s", 1, 40.0, 5, 1, 1),
                _frame("s", 2, None, 5, 1, 1),  # no lux: not drawn
                _frame("s", 3, 5e4, 0, 0, 0),  # no traversable pixel: IoU undefined
            ],
        },
        {"submission": {"name": "k"}, "frames": [_frame("t", 4, 0.01, 3, 0, 1)]},
    ]
    path = figures.iou_vs_lux(tmp_path / "i.svg", results)
    root = ET.parse(path).getroot()  # a well-formed standalone SVG document
    ns = {"svg": "http://www.w3.org/2000/svg"}
    marks = root.findall(".//svg:circle[@class='mark']", ns)
    got = sorted(
        (m.get("data-result"), float(m.get("data-lux")), float(m.get("data-iou"))) for m in marks
    )
    want = sorted(
        (f"r{i}", lux, iou) for i, r in enumerate(results) for lux, iou, _ in frame_points(r)[0]
    )
    assert got == want == [("r0", 40.0, 100 * Confusion(5, 1, 1, 9).iou), ("r1", 0.01, 75.0)]
    assert frame_points(results[0])[1] == 2
    legend = [t.text for t in root.findall(".//svg:g[@class='legend']/svg:text", ns)]
    assert legend == ["m & <n>", "k"]  # escaped in the file, read back as written
    with pytest.raises(BenchmarkError, match=r"\.svg"):
        figures.iou_vs_lux(tmp_path / "i.png", results)


def test_lux_over_time_draws_each_sequence_down_to_sub_lux_light(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from tomd_datasets.labels import LOW_MAX_LUX, MEDIUM_MAX_LUX

    drawn = []
    save = figures._save
    monkeypatch.setattr(figures, "_save", lambda fig, path: drawn.append(fig) or save(fig, path))
    t = np.linspace(0.0, 60.0, 121)
    dusk = 0.3 * (80 / 0.3) ** (0.5 + 0.5 * np.cos(t / 60 * 2 * np.pi))  # 80 -> 0.3 -> 80 lx
    canopy = np.where((t > 20) & (t < 30), 0.0, 40.0)  # 0 lx under the canopy: the floor
    canopy[4] = np.nan  # a missing reading (the third drawn point)
    path = figures.lux_over_time(
        tmp_path / "lux.png", {"dusk": (t, dusk), "canopy": (t[::2], canopy[::2])}
    )
    assert _read(path).std() > 10
    (ax,) = drawn[0].axes
    assert ax.get_yscale() == "log"
    lo, hi = ax.get_ylim()
    assert lo < 0.01  # the floor is inside the axes, not on its edge
    assert hi > 83_000  # the lux meter's ceiling too
    visible = [lab.get_text() for lab in ax.get_yticklabels() if lo <= lab.get_position()[1] <= hi]
    assert visible[:4] == ["0.01", "0.1", "1", "10"]  # sub-1-lx decades are labelled
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert list(lines)[-2:] == ["dusk", "canopy"]  # one line per sequence, in order
    np.testing.assert_array_equal(lines["dusk"].get_xdata(), t)
    np.testing.assert_allclose(lines["dusk"].get_ydata(), dusk)
    assert min(lines["dusk"].get_ydata()) == pytest.approx(0.3)
    y = np.asarray(lines["canopy"].get_ydata())
    assert np.isnan(y[2])  # a gap, not a value
    assert set(y[~np.isnan(y)]) == {0.01, 40.0}  # 0 lx drawn at the 0.01 lx floor
    dashed = sorted(ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == "--")
    assert dashed == [LOW_MAX_LUX, MEDIUM_MAX_LUX]
    with pytest.raises(BenchmarkError, match="3 times but 2 lux readings"):
        figures.lux_over_time(tmp_path / "bad.png", {"x": ([0, 1, 2], [1, 2])})


def test_lux_over_time_draws_rows_in_time_order(tmp_path, monkeypatch):
    # the sequences config yields rows window by window: the line must follow time
    drawn = []
    save = figures._save
    monkeypatch.setattr(figures, "_save", lambda fig, path: drawn.append(fig) or save(fig, path))
    t = np.array([20.0, 21.0, 0.0, 1.0, 10.0, 11.0])
    lux = np.array([5.0, 6.0, 1.0, 2.0, 3.0, 4.0])
    figures.lux_over_time(tmp_path / "lux.png", {"seq": (t, lux)})
    (line,) = [ln for ln in drawn[0].axes[0].get_lines() if ln.get_label() == "seq"]
    assert list(line.get_xdata()) == [0.0, 1.0, 10.0, 11.0, 20.0, 21.0]
    assert list(line.get_ydata()) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_learning_curves_of_several_runs(tmp_path):
    import pytest

    from model_zoo.benchmark import BenchmarkError, figures

    def log(best):
        val = [{"step": s, "loss": 0.5, "iou": {"overall": v}} for s, v in ((2, 0.3), (4, 0.6))]
        return {"losses": [0.7, 0.6, 0.5, 0.4], "validation": val, "best_step": best}

    p = figures.learning_curves(tmp_path / "c.png", {"a": log(4), "b": log(None)})
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(BenchmarkError, match="no iou"):
        figures.learning_curves(tmp_path / "bad.png", {"a": {"validation": [{"step": 1}]}})
    with pytest.raises(BenchmarkError, match="smoothing"):
        figures.learning_curves(tmp_path / "bad.png", {}, smoothing=1.0)
