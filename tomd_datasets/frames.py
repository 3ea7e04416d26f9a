"""Frames on one sensor's clock, with every message of that sensor accounted for.

A frame clock (:data:`Clock`) is the stream whose every message becomes one
:class:`Frame`, or is dropped with a named :class:`DropReason`:

- ``clock="lidar"`` (the default, conversion's): each LiDAR sweep (10 Hz);
- ``clock="camera"``: each left image, for recordings without a LiDAR (most
  robots' bags) or whose reference is the camera. The LiDAR is then matched
  like any other stream: the sweep nearest in time within ``lidar_ns``,
  required only where ``require`` names it (a frame without one has
  ``sweep = None``).

For each clock message at time t:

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

:class:`FrameReport` holds, per source, the clock's messages read, kept and
dropped by reason; ``kept + dropped == read`` always (checked on construction
of the summary). :func:`frame_clock` picks a recording's clock: the LiDAR's
where it has one, else the camera's. Annotations are matched to frames by
:func:`match_annotations`, which reports those that match no frame.

The sample buffers and the interpolation live in :mod:`._frame_samples`, the
books (clocks, drop reasons, :class:`FrameReport`) in :mod:`._frame_report`,
:class:`Frame` in :mod:`._frame`, the annotation matching in :mod:`._annotations`
(their names re-exported here).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from typing import Any, TypeVar

from tomd_datasets._annotations import AnnotationMatch, match_annotations
from tomd_datasets._frame import Frame
from tomd_datasets._frame_report import (
    CLOCK_STREAMS,
    CLOCKS,
    BadRows,
    Clock,
    DropReason,
    FrameReport,
    SkipReason,
)
from tomd_datasets._frame_samples import SampleBuffer, cmd_at, imu_at, lux_at
from tomd_datasets.errors import ConfigError, DecodeError, StreamError
from tomd_datasets.sources.base import Source
from tomd_datasets.sources.records import (
    CameraImage,
    PointCloud,
    Sample,
    Stream,
)

__all__ = [
    "CLOCKS",
    "CLOCK_STREAMS",
    "AnnotationMatch",
    "Clock",
    "DropReason",
    "Frame",
    "FrameReport",
    "FrameTolerances",
    "assemble_frames",
    "frame_clock",
    "match_annotations",
]

_MS = 1_000_000


@dataclass(frozen=True)
class FrameTolerances:
    """How far in time each stream may be from the frame's clock message (all in ns).

    Attributes:
        image_ns: left/right image nearest within (default 50 ms, half a 10 Hz period).
        lidar_ns: on the camera clock, the LiDAR sweep nearest within (default 50 ms,
            half a 10 Hz period).
        lux_ns: lux samples used within (default 200 ms).
        lux_mode: ``interpolate`` (default) or ``nearest``.
        gnss_ns: GNSS nearest within (default 250 ms; the F9P runs up to 20 Hz).
        imu_gap_ns: largest gap between the two IMU samples around t (default 50 ms).
        cmd_vel_max_age_ns: oldest teleop command still held (default 1 s).
        lookahead_ns: extra reading ahead, for sources whose order is by receive
            time rather than by stamp (default 500 ms).
        require: streams a frame must have; others may be ``None``. The clock's own
            stream is always among them; the default (LiDAR and left image) makes
            camera-clock frames only where a sweep lies within ``lidar_ns``.
    """

    image_ns: int = 50 * _MS
    lux_ns: int = 200 * _MS
    lux_mode: str = "interpolate"
    gnss_ns: int = 250 * _MS
    imu_gap_ns: int = 50 * _MS
    cmd_vel_max_age_ns: int = 1000 * _MS
    lookahead_ns: int = 500 * _MS
    require: frozenset[Stream] = frozenset({Stream.LIDAR, Stream.LEFT})
    lidar_ns: int = 50 * _MS

    def validated(self, clock: Clock = "lidar") -> FrameTolerances:
        """Self, checked for frames on ``clock``.

        Raises:
            ConfigError: a negative tolerance, an unknown ``lux_mode`` or clock, or a
                ``require`` without the clock's own stream.
        """
        for name in ("image_ns", "lidar_ns", "lux_ns", "gnss_ns", "imu_gap_ns"):
            if getattr(self, name) < 0:
                raise ConfigError(f"tolerance {name} must be >= 0")
        for name in ("cmd_vel_max_age_ns", "lookahead_ns"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0")
        if self.lux_mode not in ("interpolate", "nearest"):
            raise ConfigError(f"lux_mode must be interpolate or nearest, not {self.lux_mode!r}")
        if clock not in CLOCK_STREAMS:
            raise ConfigError(f"clock must be {' or '.join(CLOCKS)}, not {clock!r}")
        if CLOCK_STREAMS[clock] not in self.require:
            raise ConfigError(
                f"the {CLOCK_STREAMS[clock]} stream is the frame clock and is always required"
            )
        return self

    def stream_ns(self, stream: Stream) -> int:
        """How far from a frame's time ``stream`` is looked at."""
        return {
            Stream.LIDAR: self.lidar_ns,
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
        return max(self.image_ns, self.lidar_ns, self.lux_ns, self.gnss_ns, self.imu_gap_ns)

    @property
    def horizon_ns(self) -> int:
        """How far from a frame's time any stream is looked at."""
        return max(self.future_ns, self.cmd_vel_max_age_ns)


# -- assembly -------------------------------------------------------------------------------

#: Per image stream: the reasons for a frame without it, and for one whose image is damaged.
_IMAGE_REASONS = (
    (Stream.LEFT, DropReason.NO_LEFT_IMAGE, DropReason.CORRUPT_LEFT_IMAGE),
    (Stream.RIGHT, DropReason.NO_RIGHT_IMAGE, DropReason.CORRUPT_RIGHT_IMAGE),
)
#: The streams whose damaged messages ``bad_rows="skip"`` leaves out (small, decoded on arrival).
_SKIPPABLE = frozenset({Stream.LUX, Stream.IMU, Stream.GNSS, Stream.CMD_VEL})
#: On the camera clock, the LiDAR's reasons: none in tolerance, a damaged sweep.
_LIDAR_REASONS = (DropReason.NO_LIDAR, DropReason.CORRUPT_CLOUD)
#: Per other stream: the reason for a frame without it, where ``require`` names it.
_OPTIONAL_REASONS = {
    Stream.LUX: DropReason.NO_LUX,
    Stream.GNSS: DropReason.NO_GNSS,
    Stream.IMU: DropReason.NO_IMU,
    Stream.CMD_VEL: DropReason.NO_CMD_VEL,
}

#: An image matched to a frame, with its stamp.
_Stamped = tuple[CameraImage, int]
#: A sweep matched to a frame, with its stamp.
_Swept = tuple[PointCloud, int]

_T = TypeVar("_T")


@dataclass(frozen=True)
class _Drop:
    """A clock message that does not become a frame: why, and the decode failure if any."""

    reason: DropReason
    detail: str | None = None
    where: str | None = None  # the damaged message's topic or file; default: the clock's


def _tallied(sample: Sample, rep: FrameReport) -> Sample:
    """``sample`` with its decodes counted in ``rep`` (see :meth:`FrameReport.check`)."""

    def counted(fn: Callable[[], Any]) -> Callable[[], Any]:
        def run() -> Any:
            try:
                value = fn()
            except DecodeError as err:
                rep.decoded(sample.stream, err, sample.topic)
                raise
            rep.decoded(sample.stream)
            return value

        return run

    encoded = None if sample.encoded is None else counted(sample.encoded)
    return replace(sample, decode=counted(sample.decode), encoded=encoded)


def _have(source: Source) -> str:
    """What ``source`` holds, in words (for errors)."""
    return "; ".join(f"{t.topic} ({t.msgtype})" for t in source.topics) or "nothing"


def _check_required(source: Source, tol: FrameTolerances) -> None:
    """Raise StreamError when ``source`` lacks a stream of ``tol.require``."""
    absent = [s for s in Stream if s in tol.require and s not in source.resolved]
    if absent:
        raise StreamError(
            f"{source.name}: frames need {' and '.join(str(s) for s in absent)}, which the "
            f"source does not have; it contains: {_have(source)}"
        )


def frame_clock(source: Source) -> Clock:
    """The clock an open ``source``'s frames can run on: the LiDAR's where it has one,
    else the left camera's.

    Raises:
        StreamError: it has neither, naming what it holds.
    """
    for clock in CLOCKS:
        if CLOCK_STREAMS[clock] in source.resolved:
            return clock
    raise StreamError(
        f"{source.name}: frames need a lidar or a left camera stream, and it has neither; "
        f"it contains: {_have(source)}"
    )


def _in_window(t: int, start_ns: int | None, stop_ns: int | None) -> bool:
    return (start_ns is None or t >= start_ns) and (stop_ns is None or t < stop_ns)


def assemble_frames(
    source: Source,
    sequence: str,
    tolerances: FrameTolerances | None = None,
    *,
    clock: Clock = "lidar",
    report: FrameReport | None = None,
    start_ns: int | None = None,
    stop_ns: int | None = None,
    first_index: int = 0,
    lazy_images: bool = False,
    bad_rows: BadRows = "error",
) -> Iterator[Frame]:
    """Yield the frames of an open ``source`` on ``clock``.

    Args:
        source: an open source (``with open_source(...) as src``).
        sequence: the sequence name stored in each frame.
        tolerances: matching rules (defaults as documented in :class:`FrameTolerances`;
            on the camera clock of a recording without LiDAR, leave the LiDAR out
            of ``require``).
        clock: ``lidar`` (each sweep a frame) or ``camera`` (each left image).
        report: filled with the accounting as frames are produced (its ``clock``
            is set to ``clock``).
        start_ns, stop_ns: only frames stamped in [start, stop) (a shard);
            other streams are read with a margin around the window.
        first_index: index of the window's first message of the clock in the sequence.
        lazy_images: leave images whose recorded bytes passed their check
            (an 8-bit colour PNG: header and CRCs) undecoded until their pixels
            are asked for, for a writer that stores the bytes as they are. A
            frame is then dropped for a damaged image only where the check
            finds the damage; by default every image is decoded here.
        bad_rows: ``skip``: a lux, IMU, GNSS or cmd_vel message that fails to
            decode is left out (counted in ``report.skipped``), and frames are
            made of the others; ``error`` (default): it drops the frames that
            read it (``corrupt payload``). Every drop is counted by its file.

    Raises:
        ConfigError: invalid tolerances or clock.
        StreamError: the source lacks a stream of ``tolerances.require``.
        SourceError: the source fails while reading (damaged bag).
    """
    tol = (tolerances or FrameTolerances()).validated(clock)
    _check_required(source, tol)
    rep = report if report is not None else FrameReport(source.name)
    rep.clock = clock
    # a window's frames look back as far as the horizon (cmd_vel's age) but ahead
    # only as far as future_ns; lookahead covers stamps that trail record times.
    # Past the window nothing further can match, and every byte read there is
    # read again by the next window (mostly images: bag chunks mix all streams)
    read_start = None if start_ns is None else start_ns - tol.horizon_ns - tol.lookahead_ns
    read_stop = None if stop_ns is None else stop_ns + tol.future_ns + tol.lookahead_ns
    streams = [s for s in Stream if s in source.resolved]
    ticks = CLOCK_STREAMS[clock]
    asm = _Assembler(sequence, tol, rep, streams, first_index, lazy_images, clock)
    asm.root = source.name.rstrip("/") + "/"
    watermark = -(2**63)
    for n, raw in enumerate(source.samples(streams, start_ns=read_start, stop_ns=read_stop)):
        sample = _tallied(raw, rep)
        t = sample.timestamp_ns
        if _in_window(t, start_ns, stop_ns):
            # the margin around a window is read by its neighbours too: count each
            # message in the one window its stamp lies in, so shard reports add up
            rep.messages[sample.stream.value] = rep.messages.get(sample.stream.value, 0) + 1
        if sample.stream is ticks:
            if _in_window(t, start_ns, stop_ns):
                asm.pending.append(sample)
        elif bad_rows == "error" or sample.stream not in _SKIPPABLE:
            asm.buffers[sample.stream].add(sample)
        elif (kept := _decoded(sample, rep, _in_window(t, start_ns, stop_ns))) is not None:
            asm.buffers[sample.stream].add(kept)
        watermark = max(watermark, t)
        yield from asm.flush(watermark - tol.lookahead_ns)
        if not asm.pending and n % 256 == 0:
            # a stretch without the clock: keep only what a late message could still match
            asm.prune(watermark - tol.lookahead_ns)
    yield from asm.flush(None)
    if start_ns is None and stop_ns is None:
        rep.check()


class _Assembler:
    """The state of one :func:`assemble_frames` run: buffers, waiting clock messages, the clock."""

    def __init__(
        self,
        sequence: str,
        tol: FrameTolerances,
        rep: FrameReport,
        streams: Iterable[Stream],
        first_index: int,
        lazy_images: bool,
        clock: Clock,
    ) -> None:
        self.sequence, self.tol, self.rep, self.lazy_images = sequence, tol, rep, lazy_images
        self.clock = clock
        ticks = CLOCK_STREAMS[clock]
        self.buffers = {s: SampleBuffer() for s in streams if s is not ticks}
        self.pending: deque[Sample] = deque()
        self.index = first_index
        self.last_t: int | None = None
        self.root = ""  # the source's folder: files in it are named relative to it

    def flush(self, limit: int | None) -> Iterator[Frame]:
        """Frames of the waiting messages that no sample read later can change (all: ``None``)."""
        pending = self.pending
        while pending and (limit is None or pending[0].timestamp_ns + self.tol.future_ns <= limit):
            clocked = pending.popleft()
            frame = self.frame(clocked)
            if frame is not None:
                yield frame
            self.prune(pending[0].timestamp_ns if pending else clocked.timestamp_ns)

    def prune(self, oldest: int) -> None:
        """Forget the samples no frame at or after ``oldest`` can match."""
        for s, buf in self.buffers.items():
            buf.prune(oldest - self.tol.stream_ns(s), keep_last=s is Stream.CMD_VEL)

    def frame(self, clocked: Sample) -> Frame | None:
        """The frame of one clock message, or ``None`` with the drop counted in the report."""
        index = self.index
        self.index = index + 1
        self.rep.read += 1
        made = self._frame_or_drop(clocked, index)
        if isinstance(made, _Drop):
            where = made.where or clocked.topic
            self.rep.drop(made.reason, made.detail, where.removeprefix(self.root))
            return None
        for stream, value in ((Stream.LIDAR, made.sweep), (Stream.RIGHT, made.right_image)):
            if value is None:
                self.rep.missing[stream.value] = self.rep.missing.get(stream.value, 0) + 1
        self.rep.kept += 1
        return made

    def _frame_or_drop(self, clocked: Sample, index: int) -> Frame | _Drop:
        t = clocked.timestamp_ns
        last = self.last_t
        if last is not None and t == last:
            return _Drop(DropReason.DUPLICATE_TIMESTAMP)
        if last is not None and t < last:
            return _Drop(DropReason.TIMESTAMP_BACKWARDS)
        self.last_t = t
        matched = self._sweep_and_left(clocked)
        if isinstance(matched, _Drop):
            return matched
        sweep, left = matched
        given = {} if left is None else {Stream.LEFT: left}
        images = _pick_images(self.buffers, t, self.tol, self.rep, self.lazy_images, given)
        if isinstance(images, _Drop):
            return images
        optional = _optional_streams(self.buffers, t, self.tol, self.rep)
        if isinstance(optional, _Drop):
            return optional
        return _build_frame(self.sequence, index, t, self.clock, sweep, images, optional)

    def _sweep_and_left(self, clocked: Sample) -> tuple[_Swept | None, _Stamped | None] | _Drop:
        """The clock message's own value (the sweep, or the left image), and the sweep
        matched to a camera-clock frame; ``None`` for what is matched later."""
        t = clocked.timestamp_ns
        if self.clock == "lidar":
            try:
                return (clocked.value(), t), None
            except DecodeError as err:
                return _Drop(DropReason.CORRUPT_CLOUD, str(err))
        try:
            left = (_checked_image(clocked, self.lazy_images), t)
        except DecodeError as err:
            return _Drop(DropReason.CORRUPT_LEFT_IMAGE, str(err))
        buf, required = self.buffers.get(Stream.LIDAR), Stream.LIDAR in self.tol.require
        sweep = _pick_nearest(
            buf, t, self.tol.lidar_ns, required, _LIDAR_REASONS, self.rep, lambda s: s.value()
        )
        if isinstance(sweep, _Drop):
            return sweep
        return sweep, left


def _decoded(sample: Sample, rep: FrameReport, counted: bool) -> Sample | None:
    """``sample`` decoded now (its value kept), or ``None`` where it fails: left out,
    and counted where ``counted`` (its stamp in the window: once over all shards)."""
    try:
        value = sample.value()
    except DecodeError as err:
        if counted:
            rep.skip(SkipReason.UNDECODABLE_MESSAGE, sample.topic, str(err))
        return None
    return replace(sample, decode=lambda: value)


def _checked_image(sample: Sample, lazy_images: bool) -> CameraImage:
    """The image of ``sample``, decoded now unless ``lazy_images`` (DecodeError if damaged)."""
    img = sample.image()
    if not lazy_images:
        img.pixels  # noqa: B018 - decode now: a damaged image drops its frame here
    return img


def _pick_nearest(
    buf: SampleBuffer | None,
    t: int,
    within_ns: int,
    required: bool,
    reasons: tuple[DropReason, DropReason],
    rep: FrameReport,
    read: Callable[[Sample], _T],
) -> tuple[_T, int] | _Drop | None:
    """``read`` of the sample nearest t (with its stamp); ``None`` where the stream may be
    missing (or damaged: the failure noted in ``rep``), else a drop for ``reasons``
    (none within ``within_ns``, damaged)."""
    none_reason, bad_reason = reasons
    cands = buf.nearest(t, within_ns) if buf is not None else []
    if not cands:
        return _Drop(none_reason) if required else None
    try:
        return (read(cands[0]), cands[0].timestamp_ns)
    except DecodeError as err:
        if required:
            return _Drop(bad_reason, str(err), cands[0].topic)
        if len(rep.decode_errors) < 100:
            rep.decode_errors.append(str(err))
        return None


def _pick_images(
    buffers: dict[Stream, SampleBuffer],
    t: int,
    tol: FrameTolerances,
    rep: FrameReport,
    lazy_images: bool,
    given: dict[Stream, _Stamped],
) -> dict[Stream, _Stamped | None] | _Drop:
    """The left and right images of the frame at t (those not ``given``: the camera
    clock's own), or the drop of the first that fails."""
    images: dict[Stream, _Stamped | None] = dict(given)
    for stream, none_reason, bad_reason in _IMAGE_REASONS:
        if stream in given:
            continue
        picked = _pick_nearest(
            buffers.get(stream),
            t,
            tol.image_ns,
            stream in tol.require,
            (none_reason, bad_reason),
            rep,
            lambda s: _checked_image(s, lazy_images),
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
        return _Drop(DropReason.CORRUPT_PAYLOAD, str(err), rep.failed_at)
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
    clock: Clock,
    sweep: _Swept | None,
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
        left_image=left[0],
        left_timestamp_ns=left[1],
        sweep=None if sweep is None else sweep[0],
        lidar_timestamp_ns=None if sweep is None else sweep[1],
        clock=clock,
        right_image=right[0] if right else None,
        right_timestamp_ns=right[1] if right else None,
        lux=optional[Stream.LUX],
        gnss=gfix[0] if gfix else None,
        gnss_timestamp_ns=gfix[1] if gfix else None,
        imu=optional[Stream.IMU],
        cmd_vel=optional[Stream.CMD_VEL],
    )
