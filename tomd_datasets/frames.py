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
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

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
from tomd_datasets.timestamps import parse_timestamp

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


# -- interpolation helpers ------------------------------------------------------------------


def _slerp(
    q0: tuple[float, float, float, float], q1: tuple[float, float, float, float], a: float
) -> tuple[float, float, float, float]:
    """Spherical interpolation of unit quaternions (x, y, z, w), shortest path."""
    v0 = np.asarray(q0, np.float64)
    v1 = np.asarray(q1, np.float64)
    n0, n1 = np.linalg.norm(v0), np.linalg.norm(v1)
    if n0 == 0 or n1 == 0:
        return q0 if a < 0.5 else q1
    v0, v1 = v0 / n0, v1 / n1
    dot = float(np.dot(v0, v1))
    if dot < 0:
        v1, dot = -v1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to float precision and stable
        v = v0 + a * (v1 - v0)
    else:
        th = math.acos(dot)
        v = (math.sin((1 - a) * th) * v0 + math.sin(a * th) * v1) / math.sin(th)
    v /= np.linalg.norm(v)
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


def _lerp3(
    a: tuple[float, float, float], b: tuple[float, float, float], f: float
) -> tuple[float, float, float]:
    return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))


def _interp_imu(s0: ImuReading, s1: ImuReading, f: float) -> ImuReading:
    return ImuReading(
        _slerp(s0.orientation, s1.orientation, f),
        _lerp3(s0.angular_velocity, s1.angular_velocity, f),
        _lerp3(s0.linear_acceleration, s1.linear_acceleration, f),
    )


# -- assembly -------------------------------------------------------------------------------


class _Buffer:
    """Recent samples of one stream, in stamp order (inserted nearly sorted)."""

    def __init__(self) -> None:
        self.items: deque[Sample] = deque()

    def add(self, s: Sample) -> None:
        items = self.items
        if not items or items[-1].timestamp_ns <= s.timestamp_ns:
            items.append(s)
            return
        # out of order by receive time: insert in place (rare, small distance)
        i = len(items) - 1
        while i >= 0 and items[i].timestamp_ns > s.timestamp_ns:
            i -= 1
        items.insert(i + 1, s)

    def prune(self, before_ns: int, keep_last: bool) -> None:
        """Forget samples older than ``before_ns`` (keeping the newest of them if asked)."""
        items = self.items
        while len(items) > (1 if keep_last else 0) and items[0].timestamp_ns < before_ns:
            if keep_last and len(items) > 1 and items[1].timestamp_ns > before_ns:
                break
            items.popleft()

    def nearest(self, t: int, tol: int) -> list[Sample]:
        """Samples within ``tol`` of t, nearest first (ties: the earlier first)."""
        c = [s for s in self.items if abs(s.timestamp_ns - t) <= tol]
        c.sort(key=lambda s: (abs(s.timestamp_ns - t), s.timestamp_ns))
        return c

    def around(self, t: int) -> tuple[Sample | None, Sample | None]:
        """The last sample at or before t and the first after it."""
        before: Sample | None = None
        after: Sample | None = None
        for s in self.items:
            if s.timestamp_ns <= t:
                before = s
            else:
                after = s
                break
        return before, after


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
    absent = [s for s in Stream if s in tol.require and s not in source.resolved]
    if absent:
        have = "; ".join(f"{t.topic} ({t.msgtype})" for t in source.topics)
        raise StreamError(
            f"{source.name}: frames need {' and '.join(str(s) for s in absent)}, which the "
            f"source does not have; it contains: {have or 'nothing'}"
        )
    rep = report if report is not None else FrameReport(source.name)
    # a window's frames look back as far as the horizon (cmd_vel's age) but ahead
    # only as far as future_ns; lookahead covers stamps that trail record times.
    # Past the window nothing further can match, and every byte read there is
    # read again by the next window (mostly images: bag chunks mix all streams)
    read_start = None if start_ns is None else start_ns - tol.horizon_ns - tol.lookahead_ns
    read_stop = None if stop_ns is None else stop_ns + tol.future_ns + tol.lookahead_ns
    streams = [s for s in Stream if s in source.resolved]
    buffers = {s: _Buffer() for s in streams}
    pending: deque[Sample] = deque()
    state = {"index": first_index, "last_t": None}
    watermark = -(2**63)

    def in_window(t: int) -> bool:
        return (start_ns is None or t >= start_ns) and (stop_ns is None or t < stop_ns)

    def flush(limit: int | None) -> Iterator[Frame]:
        while pending and (limit is None or pending[0].timestamp_ns + tol.future_ns <= limit):
            lidar = pending.popleft()
            frame = _make_frame(lidar, sequence, state, buffers, tol, rep, lazy_images)
            if frame is not None:
                yield frame
            oldest = pending[0].timestamp_ns if pending else lidar.timestamp_ns
            prune(oldest)

    def prune(oldest: int) -> None:
        for s, buf in buffers.items():
            buf.prune(oldest - tol.stream_ns(s), keep_last=s is Stream.CMD_VEL)

    for n, raw in enumerate(source.samples(streams, start_ns=read_start, stop_ns=read_stop)):
        sample = _tallied(raw, rep)
        t = sample.timestamp_ns
        if in_window(t):
            # the margin around a window is read by its neighbours too: count each
            # message in the one window its stamp lies in, so shard reports add up
            rep.messages[sample.stream.value] = rep.messages.get(sample.stream.value, 0) + 1
        if sample.stream is Stream.LIDAR:
            if in_window(t):
                pending.append(sample)
        else:
            buffers[sample.stream].add(sample)
        watermark = max(watermark, t)
        yield from flush(watermark - tol.lookahead_ns)
        if not pending and n % 256 == 0:
            # a stretch without LiDAR: keep only what a late cloud could still match
            prune(watermark - tol.lookahead_ns)
    yield from flush(None)
    if start_ns is None and stop_ns is None:
        rep.check()


def _make_frame(
    lidar: Sample,
    sequence: str,
    state: dict[str, Any],
    buffers: dict[Stream, _Buffer],
    tol: FrameTolerances,
    rep: FrameReport,
    lazy_images: bool = False,
) -> Frame | None:
    t = lidar.timestamp_ns
    index = state["index"]
    state["index"] = index + 1
    rep.read += 1
    last = state["last_t"]
    if last is not None and t == last:
        rep.drop(DropReason.DUPLICATE_TIMESTAMP)
        return None
    if last is not None and t < last:
        rep.drop(DropReason.TIMESTAMP_BACKWARDS)
        return None
    state["last_t"] = t
    try:
        cloud = lidar.value()
    except DecodeError as err:
        rep.drop(DropReason.CORRUPT_CLOUD, str(err))
        return None

    images: dict[Stream, tuple[CameraImage, int] | None] = {}
    for stream, none_reason, bad_reason in (
        (Stream.LEFT, DropReason.NO_LEFT_IMAGE, DropReason.CORRUPT_LEFT_IMAGE),
        (Stream.RIGHT, DropReason.NO_RIGHT_IMAGE, DropReason.CORRUPT_RIGHT_IMAGE),
    ):
        buf = buffers.get(stream)
        cands = buf.nearest(t, tol.image_ns) if buf is not None else []
        required = stream in tol.require
        if not cands:
            if required:
                rep.drop(none_reason)
                return None
            images[stream] = None
            continue
        try:
            img = cands[0].image()
            if not lazy_images:
                img.pixels  # noqa: B018 - decode now: a damaged image drops its frame here
            images[stream] = (img, cands[0].timestamp_ns)
        except DecodeError as err:
            if required:
                rep.drop(bad_reason, str(err))
                return None
            if len(rep.decode_errors) < 100:
                rep.decode_errors.append(str(err))
            images[stream] = None

    optional: dict[Stream, Any] = {}
    try:
        optional[Stream.LUX] = _lux(buffers.get(Stream.LUX), t, tol)
        gnss = buffers.get(Stream.GNSS)
        g = gnss.nearest(t, tol.gnss_ns) if gnss is not None else []
        optional[Stream.GNSS] = (g[0].value(), g[0].timestamp_ns) if g else None
        optional[Stream.IMU] = _imu(buffers.get(Stream.IMU), t, tol)
        optional[Stream.CMD_VEL] = _cmd(buffers.get(Stream.CMD_VEL), t, tol)
    except DecodeError as err:
        rep.drop(DropReason.CORRUPT_PAYLOAD, str(err))
        return None
    reasons = {
        Stream.LUX: DropReason.NO_LUX,
        Stream.GNSS: DropReason.NO_GNSS,
        Stream.IMU: DropReason.NO_IMU,
        Stream.CMD_VEL: DropReason.NO_CMD_VEL,
    }
    for stream, value in optional.items():
        if value is None:
            if stream in tol.require:
                rep.drop(reasons[stream])
                return None
            rep.missing[stream.value] = rep.missing.get(stream.value, 0) + 1
    if images.get(Stream.RIGHT) is None:
        rep.missing[Stream.RIGHT.value] = rep.missing.get(Stream.RIGHT.value, 0) + 1
    left = images[Stream.LEFT]
    assert left is not None
    right = images.get(Stream.RIGHT)
    gfix = optional[Stream.GNSS]
    rep.kept += 1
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


def _lux(buf: _Buffer | None, t: int, tol: FrameTolerances) -> float | None:
    if buf is None:
        return None
    if tol.lux_mode == "interpolate":
        b, a = buf.around(t)
        if b is not None and b.timestamp_ns == t:
            return float(b.value())
        if (
            b is not None
            and a is not None
            and t - b.timestamp_ns <= tol.lux_ns
            and a.timestamp_ns - t <= tol.lux_ns
        ):
            f = (t - b.timestamp_ns) / (a.timestamp_ns - b.timestamp_ns)
            v0, v1 = float(b.value()), float(a.value())
            return v0 + f * (v1 - v0)
    near = buf.nearest(t, tol.lux_ns)
    return float(near[0].value()) if near else None


def _imu(buf: _Buffer | None, t: int, tol: FrameTolerances) -> ImuReading | None:
    if buf is None:
        return None
    b, a = buf.around(t)
    if b is not None and b.timestamp_ns == t:
        v: ImuReading = b.value()
        return v
    if b is None or a is None or a.timestamp_ns - b.timestamp_ns > tol.imu_gap_ns:
        return None
    f = (t - b.timestamp_ns) / (a.timestamp_ns - b.timestamp_ns)
    return _interp_imu(b.value(), a.value(), f)


def _cmd(buf: _Buffer | None, t: int, tol: FrameTolerances) -> Twist | None:
    if buf is None:
        return None
    b, _ = buf.around(t)
    if b is None or t - b.timestamp_ns > tol.cmd_vel_max_age_ns:
        return None
    v: Twist = b.value()
    return v


# -- annotations ----------------------------------------------------------------------------


@dataclass
class AnnotationMatch:
    """Annotation files matched to frames.

    Attributes:
        by_frame: frame timestamp (LiDAR clock, ns) → annotation path.
        unmatched: annotation files that match no frame.
        unreadable: files whose name is not a timestamp or image name.
    """

    by_frame: dict[int, Path] = field(default_factory=dict)
    unmatched: list[Path] = field(default_factory=list)
    unreadable: list[Path] = field(default_factory=list)


def match_annotations(
    files: Iterable[Path],
    frames: Sequence[tuple[int, int]],
    *,
    tolerance_ns: int = 1 * _MS,
) -> AnnotationMatch:
    """Match annotation files to frames by the timestamp in their names.

    A file is named by timestamp (``<ns>.png``, or any form
    :func:`~tomd_datasets.timestamps.parse_timestamp` reads) or like its
    image (same stem). It matches the frame whose left-image or LiDAR stamp is
    nearest, within ``tolerance_ns``.

    Args:
        files: annotation file paths.
        frames: (LiDAR timestamp, left-image timestamp) per frame, in ns.
    """
    out = AnnotationMatch()
    if not frames:
        out.unmatched = sorted(files)
        return out
    keys = np.asarray([k for f in frames for k in f], np.int64)
    owners = np.asarray([f[0] for f in frames for _ in (0, 1)], np.int64)
    order = np.argsort(keys, kind="stable")
    keys, owners = keys[order], owners[order]
    for p in sorted(files):
        try:
            ts = parse_timestamp(p.stem)
        except DecodeError:
            out.unreadable.append(p)
            continue
        j = int(np.searchsorted(keys, ts))
        best: int | None = None
        for k in (j - 1, j):
            if not (0 <= k < len(keys)) or abs(int(keys[k]) - ts) > tolerance_ns:
                continue
            if best is None or abs(int(keys[k]) - ts) < abs(int(keys[best]) - ts):
                best = k
        if best is None:
            out.unmatched.append(p)
            continue
        owner = int(owners[best])
        if owner in out.by_frame:
            out.unmatched.append(p)  # a second file for the same frame
            continue
        out.by_frame[owner] = p
    return out
