"""``tomd predict``'s stages beside the model: prepare (read, D_s, D_d, inputs) and write.

:mod:`model_zoo.predict` (which holds the model stage) runs them one after another
or side by side (:mod:`model_zoo._predict_pipeline`); each stage only touches what
it owns (the write stage alone the outputs and the report's counts), so either way
gives the same files. Split from :mod:`model_zoo.predict`, which re-exports
:class:`PredictFrame`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from torch import Tensor

from tomd_datasets.dataset.builder import Completion
from tomd_datasets.dataset.plan import fit_calibration
from tomd_datasets.frames import Frame
from tomd_datasets.labels import encode_mask_palette
from tomd_datasets.rig import Calibration

from ._predict_frames import frame_inputs, timed
from ._predict_outputs import OverlayVideo, atomic_write, encode_png_rgb, overlay_image
from ._predict_report import LIDAR_HZ, STAGES, PredictReport, SourceSummary
from ._predictors import Predictor
from ._recording import RecordingWriter

__all__ = ["Outputs", "PredictFrame", "Settings", "Work", "prepared", "written"]


class Settings(Protocol):
    """What the stages read of :class:`~model_zoo.predict.PredictConfig`."""

    @property
    def out(self) -> Path: ...
    @property
    def overlay(self) -> bool: ...
    @property
    def every(self) -> int: ...
    @property
    def scale_calibration(self) -> bool: ...
    @property
    def completion(self) -> Completion: ...


@dataclass
class PredictFrame:
    """One predicted frame, as :func:`predict` hands it to ``on_frame``.

    Attributes:
        sequence: the source's sequence name (as ``tomd convert`` names it).
        timestamp_ns: the frame's stamp on its clock: the LiDAR's (the dataset's
            ``timestamp_ns``), or on the camera clock the left image's.
        camera_timestamp_ns: the left image's stamp.
        inputs: the model's raw inputs, ``(1, C, H, W)`` tensors (units as
            ``model_zoo._inputs``), at the model's input size.
        mask: ``(H, W)`` uint8, 1 traversable, at the left image's size.
        latency_s: seconds per stage (:data:`STAGES`; ``write`` is filled in after
            the call, once the outputs are written).
    """

    sequence: str
    timestamp_ns: int
    camera_timestamp_ns: int
    inputs: dict[str, Tensor]
    mask: npt.NDArray[np.uint8]
    latency_s: dict[str, float]


@dataclass
class Outputs:
    """Where one source's predictions go: mask files, the overlay video, the recording."""

    cfg: Settings
    sequence: str
    summary: SourceSummary
    rec: RecordingWriter | None = None
    video: OverlayVideo | None = None

    def skip(self, frame: Frame) -> None:
        """A frame ``--every`` leaves out: the recording still copies its messages."""
        if self.rec is not None:
            self.rec.frame(frame.left_timestamp_ns)

    def write(self, frame: Frame, mask: npt.NDArray[np.uint8]) -> None:
        """The mask file, the overlay video's frame and the recording's messages of ``frame``."""
        cfg = self.cfg
        rel = Path("masks") / self.sequence / f"{frame.timestamp_ns}.png"
        atomic_write(cfg.out / rel, encode_png_rgb(encode_mask_palette(mask)))
        self.summary.outputs.setdefault("masks", str(rel.parent))
        drawn = overlay_image(frame.left, mask) if cfg.overlay or self.rec is not None else None
        if cfg.overlay and drawn is not None:
            if self.video is None:
                name = Path("overlay") / f"{self.sequence}.mp4"
                self.video = OverlayVideo(cfg.out / name, LIDAR_HZ / cfg.every)
                self.summary.outputs["overlay"] = str(name)
            self.video.add(drawn, frame.left_timestamp_ns)
        if self.rec is not None:
            self.rec.frame(frame.left_timestamp_ns, mask, drawn)


@dataclass
class Work:
    """One frame on its way through the stages; ``predicted`` is false for one ``--every``
    leaves out (the recording still copies its messages)."""

    frame: Frame
    times: dict[str, float]
    predicted: bool = True
    inputs: dict[str, Tensor] | None = None
    mask: npt.NDArray[np.uint8] | None = None


def prepared(
    frames: Iterator[Frame],
    cfg: Settings,
    pred: Predictor,
    calib: tuple[Calibration | None, str],
    summary: SourceSummary,
    where: Path,
) -> Iterator[Work]:
    """The prepare stage: each frame read, with its inputs made (D_s, D_d, tensors)."""
    calibration, calib_from = calib
    fitted = calibration is None
    for n, (frame, read_s) in enumerate(timed(frames)):
        if n % cfg.every:
            yield Work(frame, {}, predicted=False)
            continue
        times = {s: 0.0 for s in STAGES}
        times["read"] = read_s
        if not fitted and calibration is not None:
            h, w = frame.left.shape[:2]
            calibration, summary.calibration = fit_calibration(
                calibration, calib_from, (w, h), scale=cfg.scale_calibration, where=where
            )
            fitted = True
        inputs = frame_inputs(frame, calibration, pred.inputs, pred.size, cfg.completion, times)
        yield Work(frame, times, inputs=inputs)


def written(work: Work, outputs: Outputs, report: PredictReport, bar: Any) -> None:
    """The write stage: the frame's outputs, its latencies and the source's counts."""
    if work.mask is None:
        outputs.skip(work.frame)
        return
    t1 = time.perf_counter()
    outputs.write(work.frame, work.mask)
    work.times["write"] = time.perf_counter() - t1
    for s in STAGES:
        report.latency_s[s].append(work.times[s])
    summary = outputs.summary
    summary.frames += 1
    if summary.first_ns is None:
        summary.first_ns = work.frame.timestamp_ns
    summary.last_ns = work.frame.timestamp_ns
    bar.update(1)
