"""Where ``tomd predict``'s frames come from: the clock, the calibration, the model's inputs.

A recording with a LiDAR gives frames on the LiDAR clock, as conversion does. One
without (a camera, ``Image`` or ``CompressedImage``, and no ``PointCloud2``: most
robots' bags) gives them on the left camera's clock, for a model whose inputs need
no depth (:func:`clock_for`); a model that reads D_s, D_d or rgD is refused there.
A model that reads neither depth nor ``intrinsics`` needs no calibration
(:func:`calibration_for`). Split from :mod:`model_zoo.predict`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Final

from torch import Tensor

from tomd_datasets.dataset.builder import Completion, dense_depth, sparse_depth
from tomd_datasets.dataset.loading import as_stored_depth, model_tensors
from tomd_datasets.dataset.plan import find_calibration
from tomd_datasets.errors import StreamError
from tomd_datasets.frames import Clock, Frame, FrameTolerances, frame_clock
from tomd_datasets.inputs import DENSE_DEPTH, INTRINSICS, RGD_D, RGD_S, SPARSE_DEPTH
from tomd_datasets.rig import Calibration
from tomd_datasets.sources.base import Source, SourceSpec
from tomd_datasets.sources.records import Stream

__all__ = [
    "NEEDS_CALIBRATION",
    "NEEDS_LIDAR",
    "TOLERANCES",
    "calibration_for",
    "clock_for",
    "frame_inputs",
    "span_ns",
    "timed",
]

_SEC: Final = 1_000_000_000
#: The inputs made from the LiDAR: D_s, and D_d and rgD from it.
NEEDS_LIDAR: Final = frozenset({SPARSE_DEPTH, RGD_S, DENSE_DEPTH, RGD_D})
_NEEDS_DENSE: Final = frozenset({DENSE_DEPTH, RGD_D})
#: The inputs made with the calibration: the LiDAR's, and K.
NEEDS_CALIBRATION: Final = NEEDS_LIDAR | {INTRINSICS}
#: Frame rules per clock. On the camera clock (a recording without LiDAR) no sweep is needed.
TOLERANCES: Final[dict[Clock, FrameTolerances]] = {
    "lidar": FrameTolerances(),
    "camera": FrameTolerances(require=frozenset({Stream.LEFT})),
}


def clock_for(src: Source, spec: SourceSpec, inputs: Sequence[str], model: str | None) -> Clock:
    """The clock of ``src``'s frames: the LiDAR's where it has one (the topic map's required
    streams checked, as for conversion), else the left camera's, for a model whose
    ``inputs`` need no depth.

    Raises:
        StreamError: no LiDAR, and a model that reads depth (naming ``model``, its inputs
            and what the recording holds); neither a LiDAR nor a camera; with a LiDAR, a
            stream the topic map requires missing.
    """
    clock = frame_clock(src)
    if clock == "lidar":
        src.check_required()
        return clock
    depth = [k for k in inputs if k in NEEDS_LIDAR]
    if depth:
        have = "; ".join(f"{t.topic} ({t.msgtype}, {t.messages} msgs)" for t in src.topics)
        raise StreamError(
            f"{spec.paths[0]}: {model or 'the model'} reads {', '.join(inputs)}, and "
            f"{', '.join(depth)} {'needs' if len(depth) == 1 else 'need'} a LiDAR, which the "
            f"recording does not have; it holds: {have or 'no topics at all'} (a model that "
            "reads rgb only runs on the left camera's clock)"
        )
    return clock


def calibration_for(
    spec: SourceSpec, calibration: Path | None, inputs: Sequence[str]
) -> tuple[Calibration | None, str]:
    """The calibration of ``spec`` and where it came from (as ``tomd convert`` finds it),
    or ``None`` for a model whose ``inputs`` use none (images of any size will do).

    Raises:
        CalibrationError: the file found does not parse.
    """
    if set(inputs) & NEEDS_CALIBRATION:
        return find_calibration(spec, calibration)
    return None, f"not used (the model reads {', '.join(inputs)})"


def span_ns(src: Any, start_s: float | None, end_s: float | None) -> tuple[int | None, int | None]:
    """``--start``/``--end`` (seconds from the recording's first message) as stamps."""
    if start_s is None and end_s is None:
        return None, None
    first, _last = src.time_span()
    lo = None if start_s is None else first + round(start_s * _SEC)
    hi = None if end_s is None else first + round(end_s * _SEC)
    return lo, hi


def frame_inputs(
    frame: Frame,
    calib: Calibration | None,
    keys: Sequence[str],
    size: tuple[int, int] | None,
    completion: Completion,
    times: dict[str, float],
) -> dict[str, Tensor]:
    """The model's raw inputs for one frame, ``(1, ...)``; fills the geometry stages' times."""
    want = set(keys)
    sparse = dense = None
    t0 = time.perf_counter()
    if want & NEEDS_LIDAR:
        assert calib is not None  # calibration_for finds one for every model that reads depth
        raw = sparse_depth(frame, calib)
        t1 = time.perf_counter()
        times["sparse_depth"] = t1 - t0
        if want & _NEEDS_DENSE:
            dense = as_stored_depth(dense_depth(raw, completion))
        sparse = as_stored_depth(raw)
        times["dense_depth"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    tensors = model_tensors(frame.left, sparse, dense, calib, size=size, modalities=tuple(keys))
    out = {k: v[None] for k, v in tensors.items()}
    times["inputs"] = time.perf_counter() - t2
    return out


def timed(frames: Iterator[Frame]) -> Iterator[tuple[Frame, float]]:
    """Each frame with the seconds its assembly took (reading and decoding its messages)."""
    while True:
        t0 = time.perf_counter()
        try:
            frame = next(frames)
        except StopIteration:
            return
        yield frame, time.perf_counter() - t0
