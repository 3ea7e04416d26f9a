"""Frames on the LiDAR clock, with every LiDAR message accounted for.

The LiDAR (10 Hz) is the master clock: each cloud becomes one :class:`Frame`,
or is dropped with a named :class:`DropReason`. For each cloud at time t:

- left (and right) image: the nearest in time within ``image_ns`` (default 50 ms);
- lux: linearly interpolated between the samples around t when both lie within
  ``lux_ns``, else the nearest within ``lux_ns`` (``lux_mode="nearest"`` always
  takes the nearest);
- GNSS: the nearest within ``gnss_ns``;
- IMU: interpolated at t from the samples around it (orientation by slerp,
  rates and accelerations linearly) when their gap is at most ``imu_gap_ns``;
- cmd_vel: the last command at or before t, if not older than ``cmd_vel_max_age_ns``.

Streams outside ``require`` may be missing from a kept frame (``None``); the
report counts how often. Streaming: samples are buffered only over a window of
``max tolerance + lookahead_ns`` around the frames being assembled, so memory
does not grow with the recording's length. Samples are decoded only when used.

:class:`FrameReport` holds, per source, the LiDAR messages read, kept and
dropped by reason; ``kept + dropped == read`` always (checked on construction
of the summary). Annotations are matched to frames by
:func:`match_annotations`, which reports those that match no frame.

The sample buffers and the interpolation live in :mod:`._frame_samples`, the
annotation matching in :mod:`._annotations` (its names re-exported here).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from tomd_datasets._annotations import AnnotationMatch, match_annotations
from tomd_datasets._frame_samples import SampleBuffer, cmd_at, imu_at, lux_at
from tomd_datasets.errors import ConfigError, DecodeError, FrameError, StreamError
from tomd_datasets.sources.base import Source
from tomd_datasets.sources.records import (
    CameraImage,
    GnssFix,
    ImuReading,
    PointCloud,
    Sample,
    Stream,
    Twist,
)

__all__ = [
    "AnnotationMatch",
    "DropReason",
    "Frame",
    "FrameReport",
    "FrameTolerances",
    "assemble_frames",
    "match_annotations",
]

_MS = 1_000_000


class DropReason(StrEnum):
    """Why a LiDAR message did not become a frame."""

    DUPLICATE_TIMESTAMP = "duplicate timestamp"
    TIMESTAMP_BACKWARDS = "timestamp went backwards"
    CORRUPT_CLOUD = "corrupt point cloud"
    NO_LEFT_IMAGE = "no left image in tolerance"
    CORRUPT_LEFT_IMAGE = "corrupt left image"
    NO_RIGHT_IMAGE = "no right image in tolerance"
    CORRUPT_RIGHT_IMAGE = "corrupt right image"
    NO_LUX = "no lux in tolerance"
    NO_GNSS = "no GNSS fix in tolerance"
    NO_IMU = "no IMU around frame time"
    NO_CMD_VEL = "no recent cmd_vel"
    CORRUPT_PAYLOAD = "corrupt payload"


@dataclass(frozen=True)
class FrameTolerances:
    """How far in time each stream may be from the LiDAR frame (all in ns).

    Attributes:
        image_ns: left/right image nearest within (default 50 ms, half a 10 Hz period).
        lux_ns: lux samples used within (default 200 ms).
        lux_mode: ``interpolate`` (default) or ``nearest``.
        gnss_ns: GNSS nearest within (default 250 ms; the F9P runs up to 20 Hz).
        imu_gap_ns: largest gap between the two IMU samples around t (default 50 ms).
        cmd_vel_max_age_ns: oldest teleop command still held (default 1 s).
        lookahead_ns: extra reading ahead, for sources whose order is by receive
            time rather than by stamp (default 500 ms).
        require: streams a frame must have; others may be ``None``.
    """

    image_ns: int = 50 * _MS
    lux_ns: int = 200 * _MS
    lux_mode: str = "interpolate"
    gnss_ns: int = 250 * _MS
    imu_gap_ns: int = 50 * _MS
    cmd_vel_max_age_ns: int = 1000 * _MS
    lookahead_ns: int = 500 * _MS
    require: frozenset[Stream] = frozenset({Stream.LIDAR, Stream.LEFT})

    def validated(self) -> FrameTolerances:
        for name in ("image_ns", "lux_ns", "gnss_ns", "imu_gap_ns", "cmd_vel_max_age_ns"):
            if getattr(self, name) < 0:
                raise ConfigError(f"tolerance {name} must be >= 0")
        if self.lookahead_ns < 0:
            raise ConfigError("lookahead_ns must be >= 0")
        if self.lux_mode not in ("interpolate", "nearest"):
            raise ConfigError(f"lux_mode must be interpolate or nearest, not {self.lux_mode!r}")
        if Stream.LIDAR not in self.require:
            raise ConfigError("the LiDAR is the frame clock and is always required")
        return self

    def stream_ns(self, stream: Stream) -> int:
        """How far from a frame's time ``stream`` is looked at."""
        return {
            Stream.LEFT: self.image_ns,
            Stream.RIGHT: self.image_ns,
            Stream.LUX: self.lux_ns,
            Stream.GNSS: self.gnss_ns,
            Stream.IMU: self.imu_gap_ns,
            Stream.CMD_VEL: self.cmd_vel_max_age_ns,
        }.get(stream, 0)

    @property
    def future_ns(self) -> int:
        """How far past a frame's time a stream can still match (cmd_vel only looks back)."""
        return max(self.image_ns, self.lux_ns, self.gnss_ns, self.imu_gap_ns)

    @property
    def horizon_ns(self) -> int:
        """How far from a frame's time any stream is looked at."""
        return max(
            self.image_ns, self.lux_ns, self.gnss_ns, self.imu_gap_ns, self.cmd_vel_max_age_ns
        )


@dataclass
class Frame:
    """One LiDAR sweep with everything matched to it (units as in ``records``).

    ``index`` counts the sequence's LiDAR messages from 0 (dropped ones included),
    so it identifies the sweep in the recording whatever was dropped.
    ``left_image`` / ``right_image`` carry the images' sizes, their recorded
    bytes where those decode to exactly the pixels (``left_encoded``: a
    released 8-bit colour PNG, a bag's ``CompressedImage``), and the pixels
    (``left`` / ``right``: H×W×3 uint8 RGB), decoded on first use where the
    bytes were only checked (see ``assemble_frames(lazy_images=...)``).
    """

    sequence: str
    index: int
    timestamp_ns: int
    cloud: PointCloud
    left_image: CameraImage
    left_timestamp_ns: int
    right_image: CameraImage | None = None
    right_timestamp_ns: int | None = None
    lux: float | None = None
    gnss: GnssFix | None = None
    gnss_timestamp_ns: int | None = None
    imu: ImuReading | None = None
    cmd_vel: Twist | None = None

    @property
    def left(self) -> npt.NDArray[np.uint8]:
        """The left image, H×W×3 uint8 RGB (decoded now if only checked so far)."""
        return self.left_image.pixels

    @property
    def right(self) -> npt.NDArray[np.uint8] | None:
        return None if self.right_image is None else self.right_image.pixels

    @property
    def left_encoded(self) -> bytes | None:
        return self.left_image.encoded

    @property
    def right_encoded(self) -> bytes | None:
        return None if self.right_image is None else self.right_image.encoded


@dataclass
class FrameReport:
    """The accounting of one source: ``kept + sum(dropped) == read``.

    ``decodes`` counts, per stream, the decodes that worked (``ok``) and failed
    (``failed``, with the ``first`` failure's message): a stream none of whose
    messages decodes is not damaged data but the wrong data, and :meth:`check`
    says so once instead of counting a drop per frame.
    """

    source: str
    read: int = 0
    kept: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    messages: dict[str, int] = field(default_factory=dict)
    decode_errors: list[str] = field(default_factory=list)
    decodes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def drop(self, reason: DropReason, detail: str | None = None) -> None:
        self.dropped[reason.value] = self.dropped.get(reason.value, 0) + 1
        if detail is not None and len(self.decode_errors) < 100:
            self.decode_errors.append(detail)

    def decoded(self, stream: Stream, error: DecodeError | None = None) -> None:
        """Count one decode of ``stream``: it worked, or it raised ``error``."""
        d = self.decodes.setdefault(stream.value, {"ok": 0, "failed": 0, "first": None})
        if error is None:
            d["ok"] += 1
            return
        d["failed"] += 1
        if d["first"] is None:
            d["first"] = str(error)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def check(self) -> None:
        """Check the books of a whole sequence.

        Raises:
            DecodeError: every decode of a stream failed, naming the stream and the
                first failure (its topic and cause).
            FrameError: the books do not balance (a bug, never expected).
        """
        if self.kept + self.dropped_total != self.read:
            raise FrameError(
                f"{self.source}: accounting broken: kept {self.kept} + dropped "
                f"{self.dropped_total} != read {self.read}"
            )
        for stream, d in sorted(self.decodes.items()):
            if d["failed"] and not d["ok"]:
                raise DecodeError(
                    f"{self.source}: no {stream} message decodes ({d['failed']} tried, none "
                    f"worked); the first: {d['first']}"
                )

    def merge(self, other: FrameReport) -> FrameReport:
        """Sum of two reports of the same source (shards of one sequence)."""
        out = FrameReport(self.source, self.read + other.read, self.kept + other.kept)
        for src in (self.dropped, other.dropped):
            for k, v in src.items():
                out.dropped[k] = out.dropped.get(k, 0) + v
        for src in (self.missing, other.missing):
            for k, v in src.items():
                out.missing[k] = out.missing.get(k, 0) + v
        for src in (self.messages, other.messages):
            for k, v in src.items():
                out.messages[k] = out.messages.get(k, 0) + v
        out.decode_errors = (self.decode_errors + other.decode_errors)[:100]
        for tally in (self.decodes, other.decodes):
            for k, counts in tally.items():
                d = out.decodes.setdefault(k, {"ok": 0, "failed": 0, "first": None})
                d["ok"] += int(counts["ok"])
                d["failed"] += int(counts["failed"])
                d["first"] = d["first"] or counts["first"]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "lidar_read": self.read,
            "kept": self.kept,
            "dropped": dict(sorted(self.dropped.items())),
            "missing_optional": dict(sorted(self.missing.items())),
            "messages": dict(sorted(self.messages.items())),
            "decode_errors": list(self.decode_errors),
            "decodes": {k: dict(v) for k, v in sorted(self.decodes.items())},
        }


# -- assembly -------------------------------------------------------------------------------

#: Per image stream: the reasons for a frame without it, and for one whose image is damaged.
_IMAGE_REASONS = (
    (Stream.LEFT, DropReason.NO_LEFT_IMAGE, DropReason.CORRUPT_LEFT_IMAGE),
    (Stream.RIGHT, DropReason.NO_RIGHT_IMAGE, DropReason.CORRUPT_RIGHT_IMAGE),
)
#: Per other stream: the reason for a frame without it, where ``require`` names it.
_OPTIONAL_REASONS = {
    Stream.LUX: DropReason.NO_LUX,
    Stream.GNSS: DropReason.NO_GNSS,
    Stream.IMU: DropReason.NO_IMU,
    Stream.CMD_VEL: DropReason.NO_CMD_VEL,
}

#: An image matched to a frame, with its stamp.
_Stamped = tuple[CameraImage, int]


@dataclass(frozen=True)
class _Drop:
    """A cloud that does not become a frame: why, and the decode failure where one is."""

    reason: DropReason
    detail: str | None = None


def _tallied(sample: Sample, rep: FrameReport) -> Sample:
    """``sample`` with its decodes counted in ``rep`` (see :meth:`FrameReport.check`)."""

    def counted(fn: Callable[[], Any]) -> Callable[[], Any]:
        def run() -> Any:
            try:
                value = fn()
            except DecodeError as err:
                rep.decoded(sample.stream, err)
                raise
            rep.decoded(sample.stream)
            return value

        return run

    encoded = None if sample.encoded is None else counted(sample.encoded)
    return replace(sample, decode=counted(sample.decode), encoded=encoded)


def _check_required(source: Source, tol: FrameTolerances) -> None:
    """Raise StreamError when ``source`` lacks a stream of ``tol.require``."""
    absent = [s for s in Stream if s in tol.require and s not in source.resolved]
    if absent:
        have = "; ".join(f"{t.topic} ({t.msgtype})" for t in source.topics)
        raise StreamError(
            f"{source.name}: frames need {' and '.join(str(s) for s in absent)}, which the "
            f"source does not have; it contains: {have or 'nothing'}"
        )


def _in_window(t: int, start_ns: int | None, stop_ns: int | None) -> bool:
    return (start_ns is None or t >= start_ns) and (stop_ns is None or t < stop_ns)


def assemble_frames(
    source: Source,
    sequence: str,
    tolerances: FrameTolerances | None = None,
    *,
    report: FrameReport | None = None,
    start_ns: int | None = None,
    stop_ns: int | None = None,
    first_index: int = 0,
    lazy_images: bool = False,
) -> Iterator[Frame]:
    """Yield the frames of an open ``source`` on the LiDAR clock.

    Args:
        source: an open source (``with open_source(...) as src``).
        sequence: the sequence name stored in each frame.
        tolerances: matching rules (defaults as documented in :class:`FrameTolerances`).
        report: filled with the accounting as frames are produced.
        start_ns, stop_ns: only LiDAR frames stamped in [start, stop) (a shard);
            other streams are read with a margin around the window.
        first_index: index of the first LiDAR message of the window in the sequence.
        lazy_images: leave images whose recorded bytes passed their check
            (an 8-bit colour PNG: header and CRCs) undecoded until their pixels
            are asked for, for a writer that stores the bytes as they are. A
            frame is then dropped for a damaged image only where the check
            finds the damage; by default every image is decoded here.

    Raises:
        ConfigError: invalid tolerances.
        StreamError: the source lacks a stream of ``tolerances.require``.
        SourceError: the source fails while reading (damaged bag).
    """
    tol = (tolerances or FrameTolerances()).validated()
    _check_required(source, tol)
    rep = report if report is not None else FrameReport(source.name)
    # a window's frames look back as far as the horizon (cmd_vel's age) but ahead
    # only as far as future_ns; lookahead covers stamps that trail record times.
    # Past the window nothing further can match, and every byte read there is
    # read again by the next window (mostly images: bag chunks mix all streams)
    read_start = None if start_ns is None else start_ns - tol.horizon_ns - tol.lookahead_ns
    read_stop = None if stop_ns is None else stop_ns + tol.future_ns + tol.lookahead_ns
    streams = [s for s in Stream if s in source.resolved]
    asm = _Assembler(sequence, tol, rep, streams, first_index, lazy_images)
    watermark = -(2**63)
    for n, raw in enumerate(source.samples(streams, start_ns=read_start, stop_ns=read_stop)):
        sample = _tallied(raw, rep)
        t = sample.timestamp_ns
        if _in_window(t, start_ns, stop_ns):
            # the margin around a window is read by its neighbours too: count each
            # message in the one window its stamp lies in, so shard reports add up
            rep.messages[sample.stream.value] = rep.messages.get(sample.stream.value, 0) + 1
        if sample.stream is Stream.LIDAR:
            if _in_window(t, start_ns, stop_ns):
                asm.pending.append(sample)
        else:
            asm.buffers[sample.stream].add(sample)
        watermark = max(watermark, t)
        yield from asm.flush(watermark - tol.lookahead_ns)
        if not asm.pending and n % 256 == 0:
            # a stretch without LiDAR: keep only what a late cloud could still match
            asm.prune(watermark - tol.lookahead_ns)
    yield from asm.flush(None)
    if start_ns is None and stop_ns is None:
        rep.check()


class _Assembler:
    """The state of one :func:`assemble_frames` run: buffers, waiting clouds, the clock."""

    def __init__(
        self,
        sequence: str,
        tol: FrameTolerances,
        rep: FrameReport,
        streams: Iterable[Stream],
        first_index: int,
        lazy_images: bool,
    ) -> None:
        self.sequence, self.tol, self.rep, self.lazy_images = sequence, tol, rep, lazy_images
        self.buffers = {s: SampleBuffer() for s in streams}
        self.pending: deque[Sample] = deque()
        self.index = first_index
        self.last_t: int | None = None

    def flush(self, limit: int | None) -> Iterator[Frame]:
        """Frames of the waiting clouds that no sample read later can change (all: ``None``)."""
        pending = self.pending
        while pending and (limit is None or pending[0].timestamp_ns + self.tol.future_ns <= limit):
            lidar = pending.popleft()
            frame = self.frame(lidar)
            if frame is not None:
                yield frame
            self.prune(pending[0].timestamp_ns if pending else lidar.timestamp_ns)

    def prune(self, oldest: int) -> None:
        """Forget the samples no frame at or after ``oldest`` can match."""
        for s, buf in self.buffers.items():
            buf.prune(oldest - self.tol.stream_ns(s), keep_last=s is Stream.CMD_VEL)

    def frame(self, lidar: Sample) -> Frame | None:
        """The frame of one cloud, or ``None`` with the drop counted in the report."""
        index = self.index
        self.index = index + 1
        self.rep.read += 1
        made = self._frame_or_drop(lidar, index)
        if isinstance(made, _Drop):
            self.rep.drop(made.reason, made.detail)
            return None
        if made.right_image is None:
            self.rep.missing[Stream.RIGHT.value] = self.rep.missing.get(Stream.RIGHT.value, 0) + 1
        self.rep.kept += 1
        return made

    def _frame_or_drop(self, lidar: Sample, index: int) -> Frame | _Drop:
        t = lidar.timestamp_ns
        last = self.last_t
        if last is not None and t == last:
            return _Drop(DropReason.DUPLICATE_TIMESTAMP)
        if last is not None and t < last:
            return _Drop(DropReason.TIMESTAMP_BACKWARDS)
        self.last_t = t
        try:
            cloud = lidar.value()
        except DecodeError as err:
            return _Drop(DropReason.CORRUPT_CLOUD, str(err))
        images = _pick_images(self.buffers, t, self.tol, self.rep, self.lazy_images)
        if isinstance(images, _Drop):
            return images
        optional = _optional_streams(self.buffers, t, self.tol, self.rep)
        if isinstance(optional, _Drop):
            return optional
        return _build_frame(self.sequence, index, t, cloud, images, optional)


def _pick_image(
    buf: SampleBuffer | None,
    t: int,
    tol: FrameTolerances,
    rep: FrameReport,
    lazy_images: bool,
    stream: Stream,
    reasons: tuple[DropReason, DropReason],
) -> _Stamped | _Drop | None:
    """The image of ``stream`` nearest t; ``None`` where it may be missing, else a drop."""
    none_reason, bad_reason = reasons
    cands = buf.nearest(t, tol.image_ns) if buf is not None else []
    required = stream in tol.require
    if not cands:
        return _Drop(none_reason) if required else None
    try:
        img = cands[0].image()
        if not lazy_images:
            img.pixels  # noqa: B018 - decode now: a damaged image drops its frame here
        return (img, cands[0].timestamp_ns)
    except DecodeError as err:
        if required:
            return _Drop(bad_reason, str(err))
        if len(rep.decode_errors) < 100:
            rep.decode_errors.append(str(err))
        return None


def _pick_images(
    buffers: dict[Stream, SampleBuffer],
    t: int,
    tol: FrameTolerances,
    rep: FrameReport,
    lazy_images: bool,
) -> dict[Stream, _Stamped | None] | _Drop:
    """The left and right images of the frame at t, or the drop of the first that fails."""
    images: dict[Stream, _Stamped | None] = {}
    for stream, none_reason, bad_reason in _IMAGE_REASONS:
        picked = _pick_image(
            buffers.get(stream), t, tol, rep, lazy_images, stream, (none_reason, bad_reason)
        )
        if isinstance(picked, _Drop):
            return picked
        images[stream] = picked
    return images


def _optional_streams(
    buffers: dict[Stream, SampleBuffer], t: int, tol: FrameTolerances, rep: FrameReport
) -> dict[Stream, Any] | _Drop:
    """Lux, GNSS (fix, stamp), IMU and cmd_vel at t; missing ones counted, or a drop."""
    optional: dict[Stream, Any] = {}
    try:
        optional[Stream.LUX] = lux_at(
            buffers.get(Stream.LUX), t, tol.lux_ns, tol.lux_mode == "interpolate"
        )
        gnss = buffers.get(Stream.GNSS)
        g = gnss.nearest(t, tol.gnss_ns) if gnss is not None else []
        optional[Stream.GNSS] = (g[0].value(), g[0].timestamp_ns) if g else None
        optional[Stream.IMU] = imu_at(buffers.get(Stream.IMU), t, tol.imu_gap_ns)
        optional[Stream.CMD_VEL] = cmd_at(buffers.get(Stream.CMD_VEL), t, tol.cmd_vel_max_age_ns)
    except DecodeError as err:
        return _Drop(DropReason.CORRUPT_PAYLOAD, str(err))
    for stream, value in optional.items():
        if value is None:
            if stream in tol.require:
                return _Drop(_OPTIONAL_REASONS[stream])
            rep.missing[stream.value] = rep.missing.get(stream.value, 0) + 1
    return optional


def _build_frame(
    sequence: str,
    index: int,
    t: int,
    cloud: PointCloud,
    images: dict[Stream, _Stamped | None],
    optional: dict[Stream, Any],
) -> Frame:
    left = images[Stream.LEFT]
    assert left is not None
    right = images.get(Stream.RIGHT)
    gfix = optional[Stream.GNSS]
    return Frame(
        sequence=sequence,
        index=index,
        timestamp_ns=t,
        cloud=cloud,
        left_image=left[0],
        left_timestamp_ns=left[1],
        right_image=right[0] if right else None,
        right_timestamp_ns=right[1] if right else None,
        lux=optional[Stream.LUX],
        gnss=gfix[0] if gfix else None,
        gnss_timestamp_ns=gfix[1] if gfix else None,
        imu=optional[Stream.IMU],
        cmd_vel=optional[Stream.CMD_VEL],
    )
