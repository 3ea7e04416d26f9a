"""Pictures of the benchmark (PNG, matplotlib with the non-interactive Agg backend; one SVG).

* :func:`prediction_overlays`: frames × models, ground truth green and prediction
  red (overlap yellow), as the paper's figure of trail predictions.
* :func:`lidar_overlay`: D_s drawn onto the left image, coloured by depth: the
  calibration check (points must sit on the objects they hit).
* :func:`lux_over_time`: lux per sequence against time (log scale, 0.01 lx to
  200 klx), with the low / medium / high bands shaded and their edges dashed.
* :func:`iou_vs_lux`: per-frame IoU against the frame's lux for each submission
  (per-frame values are for looking only; the metric pools pixels): the
  leaderboard page's SVG chart, as a file.
* :func:`camera_lux_views`: one synthetic view at 5, 50, 500, 5 000 and 50 000 lx
  through the ZED X camera model (exposure, gain, noise, ISP, blur, glare).
* :func:`camera_snr`: the camera model's image SNR against lux (grey card), as
  recorded (after the ISP's denoising) and as the sensor gives it.
* :func:`training_curves`: a ``tomd train`` run's curves (``train_log.json``):
  training loss (raw and smoothed) and validation loss; validation IoU per
  illumination level and overall; the best step marked.

matplotlib is imported when a function is called, never at import time.

Raises (every function): BenchmarkError when matplotlib is missing (with the
install hint) or the inputs have the wrong shape (or name).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tomd_datasets.illumination import ILLUMINATION_LEVELS
from tomd_datasets.labels import LOW_MAX_LUX, MEDIUM_MAX_LUX, format_lux
from tomd_datasets.synth._camera import flat_patch_snr
from tomd_datasets.synth.world import ZED_X, SynthConfig, sequence_world

from ._errors import BenchmarkError
from ._svg import IOU_LUX_TITLE, PALETTE, Series, frame_points, iou_lux_svg

__all__ = [
    "GT_RGB",
    "PRED_RGB",
    "VIEW_LUX",
    "camera_lux_views",
    "camera_snr",
    "iou_vs_lux",
    "learning_curves",
    "lidar_overlay",
    "lux_over_time",
    "overlay_masks",
    "prediction_overlays",
    "training_curves",
]

#: Ground truth colour (the paper's figures draw it green).
GT_RGB = (0, 200, 0)
#: Prediction colour.
PRED_RGB = (230, 0, 0)
_LOW, _HIGH = LOW_MAX_LUX, MEDIUM_MAX_LUX
#: Lowest lux drawn on a log axis (the lux meter's 0.01 lx resolution; 0 lx has no log).
_LUX_FLOOR = 1e-2
#: Top of the lux axis: above the Yoctopuce meter's 83 klx ceiling.
_LUX_TOP = 2e5
#: The light levels of :func:`camera_lux_views` (lux at the robot's meter).
VIEW_LUX = (0.5, 5.0, 50.0, 500.0, 5_000.0, 50_000.0)


def _plt() -> Any:
    try:
        import matplotlib  # heavy: matplotlib, only when a figure is drawn
    except ImportError as err:
        raise BenchmarkError(
            "figures need matplotlib: pip install 'tomd-datasets[models]' (or matplotlib)"
        ) from err
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def overlay_masks(
    rgb: npt.ArrayLike, gt: npt.ArrayLike | None, pred: npt.ArrayLike | None, alpha: float = 0.45
) -> npt.NDArray[np.uint8]:
    """Blend masks onto an image: ground truth green, prediction red, both yellow.

    Args:
        rgb: ``(H, W, 3)`` uint8 image.
        gt, pred: ``(H, W)`` masks (non-zero = traversable), or ``None``.
        alpha: opacity of the colours.

    Returns:
        ``(H, W, 3)`` uint8.

    Raises:
        BenchmarkError: shapes differ.
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise BenchmarkError(f"image must be (H, W, 3), got {img.shape}")
    out = img.astype(np.float32)
    colour = np.zeros_like(out)
    hit = np.zeros(img.shape[:2], dtype=bool)
    for mask, rgb_c in ((gt, GT_RGB), (pred, PRED_RGB)):
        if mask is None:
            continue
        m = np.asarray(mask) > 0
        if m.shape != img.shape[:2]:
            raise BenchmarkError(f"mask is {m.shape}, image {img.shape[:2]}")
        colour[m] += np.asarray(rgb_c, np.float32)
        hit |= m
    colour = np.clip(colour, 0, 255)
    out[hit] = (1 - alpha) * out[hit] + alpha * colour[hit]
    result: npt.NDArray[np.uint8] = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    return result


def _save(fig: Any, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return p


def prediction_overlays(
    path: str | Path,
    frames: Sequence[Mapping[str, Any]],
    predictions: Mapping[str, Sequence[npt.ArrayLike]],
) -> Path:
    """A grid: one row per frame, the image with ground truth, then one column per model.

    Args:
        path: PNG to write.
        frames: per row ``{"rgb": (H, W, 3) uint8, "mask": (H, W), "title": str}``.
        predictions: model name → one ``(H, W)`` mask per frame.

    Returns:
        ``path``.
    """
    plt = _plt()
    cols = 1 + len(predictions)
    fig, axes = plt.subplots(
        len(frames), cols, figsize=(3.2 * cols, 2.0 * len(frames)), squeeze=False
    )
    for r, frame in enumerate(frames):
        axes[r][0].imshow(overlay_masks(frame["rgb"], frame["mask"], None))
        axes[r][0].set_ylabel(str(frame.get("title", "")), fontsize=8)
        for c, (name, preds) in enumerate(predictions.items(), start=1):
            axes[r][c].imshow(overlay_masks(frame["rgb"], frame["mask"], preds[r]))
            if r == 0:
                axes[r][c].set_title(name, fontsize=8)
        if r == 0:
            axes[r][0].set_title("ground truth", fontsize=8)
        for ax in axes[r]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("ground truth green, prediction red (overlap yellow)", fontsize=9)
    return _save(fig, path)


def lidar_overlay(
    path: str | Path, rgb: npt.ArrayLike, sparse_depth: npt.ArrayLike, title: str = ""
) -> Path:
    """D_s on the image, coloured by depth (m): the calibration check.

    Args:
        path: PNG to write.
        rgb: ``(H, W, 3)`` uint8.
        sparse_depth: ``(H, W)`` metres, 0 = no point.
    """
    plt = _plt()
    img = np.asarray(rgb)
    d = np.asarray(sparse_depth, dtype=np.float32).squeeze()
    if d.shape != img.shape[:2]:
        raise BenchmarkError(f"depth is {d.shape}, image {img.shape[:2]}")
    v, u = np.nonzero(d > 0)
    fig, ax = plt.subplots(figsize=(img.shape[1] / 50, img.shape[0] / 50 + 0.4))
    ax.imshow(img)
    sc = ax.scatter(
        u,
        v,
        c=d[v, u],
        s=2,
        cmap="turbo",
        vmin=0,
        vmax=float(np.percentile(d[v, u], 98)) if len(v) else 1,
    )
    fig.colorbar(sc, ax=ax, label="depth (m)", fraction=0.03)
    ax.set_title(title or "LiDAR projected onto the left image (D_s)", fontsize=9)
    ax.set_axis_off()
    return _save(fig, path)


def _bands(ax: Any, bottom: float) -> None:
    """Shade the illumination levels from ``bottom`` up and dash their edges (lux on y)."""
    low, high = format_lux(_LOW), format_lux(_HIGH)
    ax.axhspan(bottom, _LOW, color="#3b4cc0", alpha=0.08, label=f"low < {low} lx")
    ax.axhspan(_LOW, _HIGH, color="#999999", alpha=0.08, label="medium")
    ax.axhspan(_HIGH, _LUX_TOP, color="#f4a300", alpha=0.10, label=f"high > {high} lx")
    for edge in (_LOW, _HIGH):
        ax.axhline(edge, color="grey", lw=0.8, ls="--")


def lux_over_time(
    path: str | Path, series: Mapping[str, tuple[npt.ArrayLike, npt.ArrayLike]]
) -> Path:
    """Lux against time for each sequence, log scale, with the illumination bands.

    Each sequence is one line, so light changing along it (canopy, clearings,
    dusk) shows as the line crossing the shaded bands. The y-axis runs from
    just under 0.01 lx to 200 klx with every decade labelled; readings below
    0.01 lx (and 0) are drawn at 0.01 lx, NaN (no reading) leaves a gap.

    Args:
        path: PNG to write.
        series: sequence name → (time in seconds from its start, lux), two
            equally long 1-D arrays.

    Raises:
        BenchmarkError: matplotlib is missing, or a sequence's arrays differ in length.
    """
    plt = _plt()
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter  # heavy: as _plt

    bottom = _LUX_FLOOR / 2  # the floor's tick and a line lying on it stay inside the axes
    fig, ax = plt.subplots(figsize=(7, 3.5))
    _bands(ax, bottom)
    for name, (t, lux) in series.items():
        tt = np.asarray(t, dtype=np.float64).ravel()
        lx = np.clip(np.asarray(lux, dtype=np.float64).ravel(), _LUX_FLOOR, None)
        if tt.shape != lx.shape:
            raise BenchmarkError(f"{name}: {tt.size} times but {lx.size} lux readings")
        order = np.argsort(tt, kind="stable")  # rows may come window by window, unsorted
        ax.plot(tt[order], lx[order], label=name, lw=1.2)
    ax.set_yscale("log")
    ax.set_ylim(bottom, _LUX_TOP)
    ax.yaxis.set_major_locator(LogLocator(base=10.0, numticks=12))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: format_lux(v)))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("time (s)")
    ax.set_ylabel("illuminance (lx)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Lux over time per sequence (dashed: level edges)", fontsize=9)
    return _save(fig, path)


def iou_vs_lux(path: str | Path, results: Sequence[Mapping[str, Any]]) -> Path:
    """Per-frame IoU (%) against lux, one colour per submission, as an SVG file.

    The leaderboard page's chart (:func:`~model_zoo.benchmark._svg.iou_lux_svg`,
    one drawing for both), standalone. Per-frame values are for looking only:
    the metric pools pixels.

    Args:
        path: the ``.svg`` file to write.
        results: result dicts with their ``frames`` records.

    Raises:
        BenchmarkError: ``path`` is not an ``.svg`` file.
    """
    p = Path(path)
    if p.suffix.lower() != ".svg":
        raise BenchmarkError(f"{p}: the IoU-lux chart is an SVG drawing; name the file .svg")
    series = [
        Series(
            key=f"r{i}",
            name=str((r.get("submission") or {}).get("name", f"result {i}")),
            colour=PALETTE[i % len(PALETTE)],
            points=frame_points(r)[0],
        )
        for i, r in enumerate(results)
    ]
    svg = iou_lux_svg(series, title=IOU_LUX_TITLE)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(f'<?xml version="1.0" encoding="UTF-8"?>\n{svg}\n', encoding="utf-8")
    return p


def camera_lux_views(
    path: str | Path,
    *,
    lux: Sequence[float] = VIEW_LUX,
    size: tuple[int, int] = (320, 180),
    seed: int = 0,
    time_s: float = 3.0,
) -> Path:
    """One synthetic view rendered at each ``lux``, under the sky that gives that much light.

    Up to the open-sky illuminance at sunset (:data:`~tomd_datasets.synth._light.TWILIGHT_CURVE`)
    the light is the twilight of a dusk run (sky only, no shadows), up to the
    top of the medium level (:data:`MEDIUM_MAX_LUX`) an overcast sky, above it
    the sun; each is scaled so that the lux meter reads exactly the panel's
    value. Each panel is titled with the lux, exposure time and total gain the
    auto-exposure chose; the LiDAR would see the same scene at every level.
    """
    from tomd_datasets.synth._light import TWILIGHT_CURVE, lighting_for

    cfg = replace(SynthConfig(seed=seed), image_size=size).validated()
    world = sequence_world(cfg, 0)
    t = cfg.start_time_ns + round(time_s * 1e9)
    sunset_lux = TWILIGHT_CURVE[0][1]
    skies = {name: lighting_for(seed, i) for i, name in enumerate(("sun", "overcast", "dusk"))}
    plt = _plt()
    fig, axes = plt.subplots(1, len(lux), figsize=(3.2 * len(lux), 2.3), squeeze=False)
    for ax, lx in zip(axes[0], lux, strict=True):
        sky = "dusk" if lx <= sunset_lux else "overcast" if lx <= MEDIUM_MAX_LUX else "sun"
        r = world.with_lighting(skies[sky]).at_lux(t, lx).render(t)
        ax.imshow(r.rgb)
        ax.set_title(
            f"{format_lux(lx)} lx ({sky}): {r.exposure * 1e3:.1f} ms, gain {r.gain:.0f}×",
            fontsize=9,
        )
        ax.set_axis_off()
    fig.suptitle("The ZED X camera model: one view under falling light", fontsize=10)
    return _save(fig, path)


def camera_snr(
    path: str | Path,
    *,
    lux: Sequence[float] | None = None,
    albedo: float = 0.18,
    size: tuple[int, int] = (320, 180),
) -> Path:
    """Image SNR of a grey card (``albedo``) against lux through the camera model (at ``size``)."""
    levels = np.asarray(lux if lux is not None else np.logspace(-0.5, 5, 23), np.float64)
    rec = [flat_patch_snr(float(v), ZED_X, albedo=albedo, size=size)[0] for v in levels]
    raw = [
        flat_patch_snr(float(v), ZED_X, albedo=albedo, size=size, isp_denoise=False)[0]
        for v in levels
    ]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.axvspan(
        levels.min(), _LOW, color="tab:blue", alpha=0.08, label=f"low < {format_lux(_LOW)} lx"
    )
    ax.axvspan(
        _HIGH, levels.max(), color="tab:orange", alpha=0.08, label=f"high > {_HIGH / 1000:g} klx"
    )
    ax.plot(levels, 20 * np.log10(np.maximum(raw, 1e-3)), "o-", ms=3, label="sensor (before ISP)")
    ax.plot(levels, 20 * np.log10(np.maximum(rec, 1e-3)), "s-", ms=3, label="recorded (after ISP)")
    ax.set_xscale("log")
    ax.set_xlabel("illuminance at the lux meter (lx)")
    ax.set_ylabel("image SNR (dB), 18 % grey card")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


#: Colours of the validation IoU curves (the illumination levels, dark to light; overall black).
_LEVEL_COLOURS: Mapping[str, str] = dict(
    zip(
        (*ILLUMINATION_LEVELS, "overall"),
        ("#0072B2", "#009E73", "#E69F00", "#000000"),
        strict=True,
    )
)


def _smoothed(values: npt.NDArray[np.float64], weight: float) -> npt.NDArray[np.float64]:
    """TensorBoard's smoothing: an exponential moving average, debiased at the start."""
    out = np.empty_like(values)
    avg = 0.0
    for i, v in enumerate(values):
        avg = weight * avg + (1 - weight) * v
        out[i] = avg / (1 - weight ** (i + 1))
    return out


def _val_series(records: Sequence[Mapping[str, Any]], key: str, level: str | None) -> list[float]:
    """One value per validation (NaN where undefined); ``level``: ``iou``'s key, else ``key``."""
    out: list[float] = []
    for e in records:
        try:
            v = e[key] if level is None else e[key][level]
        except (KeyError, TypeError) as err:
            raise BenchmarkError(f"a validation record has no {key} {level or ''}: {err}") from err
        out.append(math.nan if v is None else float(v))
    return out


def training_curves(
    path: str | Path,
    losses: Sequence[float],
    validation: Sequence[Mapping[str, Any]] = (),
    *,
    best_step: int | None = None,
    smoothing: float = 0.9,
) -> Path:
    """A training run's curves as a PNG: loss on the left, validation IoU (%) on the right.

    Steps count optimiser steps from 1. Left: the training loss of every step
    (faint) and smoothed (:func:`_smoothed`, TensorBoard's moving average), the
    validation loss at each evaluation. Right: the validation IoU per
    illumination level and overall. ``best_step`` is marked on both.

    Args:
        path: the ``.png`` to write.
        losses: training loss (nats) per step (``train_log.json``'s ``losses``).
        validation: ``train_log.json``'s ``validation`` records (``step``,
            ``loss``, ``iou`` per level and ``overall`` as fractions, ``None``
            where undefined).
        best_step: the step the kept model comes from.
        smoothing: weight of the moving average, in [0, 1).

    Raises:
        BenchmarkError: matplotlib missing, a malformed record, a bad ``smoothing``.
    """
    if not 0 <= smoothing < 1:
        raise BenchmarkError(f"smoothing must be in [0, 1), got {smoothing}")
    loss = np.asarray(losses, np.float64).reshape(-1)
    steps = [int(v) for v in _val_series(validation, "step", None)]
    plt = _plt()
    fig, (ax_loss, ax_iou) = plt.subplots(1, 2, figsize=(11, 3.8))
    x = np.arange(1, len(loss) + 1)
    ax_loss.plot(x, loss, color="#0072B2", alpha=0.25, lw=0.8, label="training loss")
    if len(loss):
        smooth = _smoothed(loss, smoothing)
        ax_loss.plot(x, smooth, color="#0072B2", lw=1.6, label="training loss (smoothed)")
    if steps:
        vloss = _val_series(validation, "loss", None)
        ax_loss.plot(steps, vloss, "o-", color="#D55E00", ms=3, lw=1.4, label="validation loss")
    top = 5.0  # per cent: a flat curve at 0 still gets an axis
    for level, colour in _LEVEL_COLOURS.items():
        iou = [100 * v for v in _val_series(validation, "iou", level)]
        wide = 2.0 if level == "overall" else 1.2
        ax_iou.plot(steps, iou, "o-", color=colour, ms=3, lw=wide, label=level)
        top = max([top, *(1.08 * v for v in iou if math.isfinite(v))])
    ax_iou.set_ylim(0, min(top, 105.0))
    for ax in (ax_loss, ax_iou):
        if best_step is not None:
            ax.axvline(best_step, color="#CC79A7", ls="--", lw=1.2, label=f"best: step {best_step}")
        ax.set_xlabel("optimiser step")
        ax.grid(True, alpha=0.3)
    ax_loss.set_ylabel("loss (nats / pixel; training: + Dice if weighted)")
    ax_loss.set_title("Loss", fontsize=9)
    ax_iou.set_ylabel("validation IoU (%)")
    ax_iou.set_title("Validation IoU per illumination level (pooled pixels)", fontsize=9)
    if not steps:
        ax_iou.text(0.5, 0.5, "no validation", ha="center", va="center", transform=ax_iou.transAxes)
    for ax in (ax_loss, ax_iou):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    return _save(fig, path)


def learning_curves(
    path: str | Path,
    runs: Mapping[str, Mapping[str, Any]],
    *,
    smoothing: float = 0.9,
) -> Path:
    """Several runs' curves as one PNG: smoothed training loss, validation IoU (overall).

    Args:
        path: the ``.png`` to write.
        runs: model name → a ``train_log.json`` (``losses``, ``validation``,
            ``best_step``), e.g. the demo's models.
        smoothing: weight of the loss's moving average, in [0, 1).

    Raises:
        BenchmarkError: matplotlib missing, a malformed record, a bad ``smoothing``.
    """
    if not 0 <= smoothing < 1:
        raise BenchmarkError(f"smoothing must be in [0, 1), got {smoothing}")
    plt = _plt()
    fig, (ax_loss, ax_iou) = plt.subplots(1, 2, figsize=(11, 3.8))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, log) in enumerate(runs.items()):
        colour = colours[i % len(colours)]
        loss = np.asarray(log.get("losses", ()), np.float64).reshape(-1)
        if len(loss):
            x = np.arange(1, len(loss) + 1)
            ax_loss.plot(x, _smoothed(loss, smoothing), color=colour, lw=1.4, label=name)
        validation = log.get("validation") or ()
        steps = [int(v) for v in _val_series(validation, "step", None)]
        iou = [100 * v for v in _val_series(validation, "iou", "overall")]
        ax_iou.plot(steps, iou, "o-", color=colour, ms=3, lw=1.4, label=name)
        best = log.get("best_step")
        if best is not None and best in steps:
            ax_iou.plot([best], [iou[steps.index(best)]], "*", color=colour, ms=11)
    ax_loss.set_ylabel("training loss (smoothed)")
    ax_iou.set_ylabel("validation IoU (%), overall")
    ax_iou.set_title("Validation IoU (★: the kept model)", fontsize=9)
    ax_loss.set_title("Training loss", fontsize=9)
    for ax in (ax_loss, ax_iou):
        ax.set_xlabel("optimiser step")
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    return _save(fig, path)
