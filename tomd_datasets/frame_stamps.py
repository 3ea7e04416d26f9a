"""A recording's frames by their stamps alone: clock stamp, left-image stamp and lux.

What scoring against an annotation folder needs of a recording
(``tomd evaluate --predictions DIR --annotations DIR SRC...``): which left image
each frame was matched to (annotations are named by either stamp) and the
frame's lux (its illumination level), with nothing else read. No image or cloud
is decoded; only the lux samples are. The rules are frame assembly's
(:mod:`tomd_datasets.frames`): the clock is the LiDAR's where the recording has
one, else the left camera's; the left image is the nearest within
``image_ns``; lux is interpolated (or the nearest) within ``lux_ns``, by
:func:`~tomd_datasets._frame_samples.lux_at` itself. Frames that assembly would
drop (a damaged sweep, no left image) are listed too: a prediction exists only
for those it kept, and scoring asks only for the frames the annotations name.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

from tomd_datasets._frame_report import CLOCK_STREAMS, Clock
from tomd_datasets._frame_samples import SampleBuffer, lux_at
from tomd_datasets.errors import DecodeError
from tomd_datasets.frames import FrameTolerances, frame_clock
from tomd_datasets.sources.base import SourceSpec, open_source
from tomd_datasets.sources.records import Sample, Stream
from tomd_datasets.sources.topicmap import TopicMap

__all__ = ["FrameStamp", "RecordingStamps", "recording_stamps"]


@dataclass(frozen=True)
class FrameStamp:
    """One message of the clock: its stamp, the left image's (``None``: none in
    tolerance) and the lux at it (``None``: no reading in tolerance)."""

    timestamp_ns: int
    left_ns: int | None
    lux: float | None


@dataclass(frozen=True)
class RecordingStamps:
    """The frames of one sequence, in stamp order, and the clock they run on."""

    sequence: str
    clock: Clock
    frames: tuple[FrameStamp, ...]


def _nearest(stamps: Sequence[int], t: int, within_ns: int) -> int | None:
    """The stamp nearest ``t`` within ``within_ns`` (a tie: the earlier), as assembly picks."""
    j = bisect.bisect_left(stamps, t)
    best: int | None = None
    for k in (j - 1, j):
        near = 0 <= k < len(stamps) and abs(stamps[k] - t) <= within_ns
        if near and (best is None or abs(stamps[k] - t) < abs(best - t)):
            best = stamps[k]
    return best


def _lux(
    samples: Sequence[Sample], stamps: Sequence[int], t: int, tol: FrameTolerances
) -> float | None:
    """The lux at ``t`` from the samples within ``lux_ns`` of it (the only ones the rule reads)."""
    lo = bisect.bisect_left(stamps, t - tol.lux_ns)
    hi = bisect.bisect_right(stamps, t + tol.lux_ns)
    buf = SampleBuffer()
    for s in samples[lo:hi]:
        buf.add(s)
    try:
        return lux_at(buf, t, tol.lux_ns, tol.lux_mode == "interpolate")
    except DecodeError:
        return None  # a damaged reading: no level rather than a wrong one


def recording_stamps(
    spec: SourceSpec, topic_map: TopicMap | None = None, tolerances: FrameTolerances | None = None
) -> RecordingStamps:
    """The frames of one recording by their stamps (see the module docstring).

    Raises:
        SourceError: the recording cannot be read (naming it); StreamError: it has
            neither a LiDAR nor a left camera.
    """
    tol = tolerances or FrameTolerances()
    ticks: list[int] = []
    lefts: list[int] = []
    lux: list[Sample] = []
    with open_source(spec, topic_map) as src:
        clock = frame_clock(src)
        own = CLOCK_STREAMS[clock]
        streams = [s for s in (own, Stream.LEFT, Stream.LUX) if s in src.resolved]
        for sample in src.samples(streams):
            if sample.stream is Stream.LUX:
                lux.append(sample)
            if sample.stream is own:
                ticks.append(sample.timestamp_ns)
            if sample.stream is Stream.LEFT:
                lefts.append(sample.timestamp_ns)
    lefts.sort()
    lux.sort(key=lambda s: s.timestamp_ns)
    lux_stamps = [s.timestamp_ns for s in lux]
    frames = []
    for t in sorted(set(ticks)):
        left = t if clock == "camera" else _nearest(lefts, t, tol.image_ns)
        frames.append(FrameStamp(t, left, _lux(lux, lux_stamps, t, tol)))
    return RecordingStamps(spec.name, clock, tuple(frames))
