"""The books of frame assembly (:mod:`tomd_datasets.frames`): the clocks, drops and counts.

Split from :mod:`tomd_datasets.frames`, which re-exports every name here.
A frame clock is the stream whose every message becomes a frame or a counted
drop: the LiDAR (``"lidar"``, conversion's clock) or the left camera
(``"camera"``, for recordings without a LiDAR). :class:`FrameReport` keeps the
books of one clock: ``kept + sum(dropped) == read``, every drop also counted by
the file it came from, and the damaged rows and messages that a conversion
with ``bad_rows="skip"`` (:data:`BadRows`) leaves out instead of refusing them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final, Literal

from tomd_datasets.errors import DecodeError, FrameError
from tomd_datasets.sources.records import BAD_ROWS, BadRows, Stream

__all__ = [
    "BAD_ROWS",
    "CLOCKS",
    "CLOCK_STREAMS",
    "BadRows",
    "Clock",
    "DropReason",
    "FrameReport",
    "SkipReason",
    "drop_lines",
    "named_books",
]

#: Which stream's messages the frames are made on: one frame, or one drop, per message.
Clock = Literal["lidar", "camera"]
#: Each clock's stream.
CLOCK_STREAMS: Final[dict[Clock, Stream]] = {"lidar": Stream.LIDAR, "camera": Stream.LEFT}
#: The clocks, the LiDAR's first (the one a recording with both runs on by default).
CLOCKS: Final[tuple[Clock, ...]] = ("lidar", "camera")
#: Files named per reason at most; the rest are counted under :data:`_OTHER_FILES`.
_MAX_FILES: Final = 100
_OTHER_FILES: Final = "(other files)"


class DropReason(StrEnum):
    """Why a message of the clock (a LiDAR sweep, or a left image on the camera clock)
    did not become a frame."""

    DUPLICATE_TIMESTAMP = "duplicate timestamp"
    TIMESTAMP_BACKWARDS = "timestamp went backwards"
    CORRUPT_CLOUD = "corrupt point cloud"
    NO_LIDAR = "no LiDAR sweep in tolerance"
    NO_LEFT_IMAGE = "no left image in tolerance"
    CORRUPT_LEFT_IMAGE = "corrupt left image"
    NO_RIGHT_IMAGE = "no right image in tolerance"
    CORRUPT_RIGHT_IMAGE = "corrupt right image"
    NO_LUX = "no lux in tolerance"
    NO_GNSS = "no GNSS fix in tolerance"
    NO_IMU = "no IMU around frame time"
    NO_CMD_VEL = "no recent cmd_vel"
    CORRUPT_PAYLOAD = "corrupt payload"


class SkipReason(StrEnum):
    """Why a row or a message (not a frame) was left out, with ``bad_rows="skip"``."""

    UNREADABLE_ROW = "unreadable CSV row"
    UNDECODABLE_MESSAGE = "message that fails to decode"


#: What each skip reason counts.
_SKIP_UNITS: Final = {
    SkipReason.UNREADABLE_ROW.value: "row",
    SkipReason.UNDECODABLE_MESSAGE.value: "message",
}


def _count(books: dict[str, dict[str, int]], reason: str, where: str, n: int = 1) -> None:
    files = books.setdefault(reason, {})
    if where not in files and len(files) >= _MAX_FILES:
        where = _OTHER_FILES
    files[where] = files.get(where, 0) + n


def _add(into: dict[str, dict[str, int]], books: dict[str, dict[str, int]]) -> None:
    for reason, files in books.items():
        for where, n in files.items():
            _count(into, reason, where, n)


def _sorted(books: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    return {r: dict(sorted(f.items())) for r, f in sorted(books.items())}


def _named(sequence: str, where: str) -> str:
    """A file as the user finds it: a released folder's ``SEQ/Pointclouds/T.npy``, a bag's
    ``SEQ /topic`` (``SEQ`` alone where the file is not known)."""
    if not where or where == _OTHER_FILES:
        return f"{sequence} {where}".strip()
    return f"{sequence} {where}" if where.startswith("/") else f"{sequence}/{where}"


def named_books(
    sequence: str, books: Mapping[str, Mapping[str, int]], into: dict[str, dict[str, int]]
) -> dict[str, dict[str, int]]:
    """``books`` (reason → file → count) added to ``into``, each file named with its
    sequence (:func:`drop_lines` takes the books of several sequences so)."""
    for reason, files in books.items():
        for where, n in files.items():
            mine = into.setdefault(reason, {})
            mine[_named(sequence, where)] = mine.get(_named(sequence, where), 0) + n
    return into


def drop_lines(
    dropped: Mapping[str, Mapping[str, int]], skipped: Mapping[str, Mapping[str, int]]
) -> list[str]:
    """One line per reason: how many frames (or rows, or messages) and the first file
    (by name: frames are named by time), from books whose files carry their sequence
    (:func:`named_books`):
    ``1 frame dropped: corrupt point cloud (SEQ/Pointclouds/1721573405400313169.npy)``."""
    out = []
    books = [("frame", r, f) for r, f in sorted(dropped.items())]
    books += [(_SKIP_UNITS.get(r, "row"), r, f) for r, f in sorted(skipped.items())]
    for unit, reason, files in books:
        n = sum(files.values())
        if not n:
            continue
        more = len(files) - 1
        tail = f" and {more} more file{'s' if more > 1 else ''}" if more else ""
        plural = "s" if n != 1 else ""
        first = min((f for f in files if not f.endswith(_OTHER_FILES)), default=_OTHER_FILES)
        out.append(f"{n} {unit}{plural} dropped: {reason} ({first}{tail})")
    return out


@dataclass
class FrameReport:
    """The accounting of one source: ``kept + sum(dropped) == read``.

    ``read`` counts the messages of the ``clock``'s stream (LiDAR sweeps, or left
    images on the camera clock). ``decodes`` counts, per stream, the decodes
    that worked (``ok``) and failed (``failed``, with the ``first`` failure's
    message): a stream none of whose messages decodes is not damaged data but
    the wrong data, and :meth:`check` says so once instead of counting a drop
    per frame. ``dropped_files`` counts each drop again by reason and by the
    file it came from (a released folder's file, relative to it, or a bag's
    topic): its counts add up to ``dropped``'s. ``skipped`` counts the rows
    and messages left out, by :class:`SkipReason` and file.
    """

    source: str
    read: int = 0
    kept: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    messages: dict[str, int] = field(default_factory=dict)
    decode_errors: list[str] = field(default_factory=list)
    decodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    clock: Clock = "lidar"
    dropped_files: dict[str, dict[str, int]] = field(default_factory=dict)
    skipped: dict[str, dict[str, int]] = field(default_factory=dict)
    #: the topic (or file) of the last decode that failed (not part of the books)
    failed_at: str | None = field(default=None, compare=False)

    def drop(self, reason: DropReason, detail: str | None = None, where: str = "") -> None:
        """Count one frame dropped for ``reason``, from file (or topic) ``where``."""
        self.dropped[reason.value] = self.dropped.get(reason.value, 0) + 1
        _count(self.dropped_files, reason.value, where)
        if detail is not None and len(self.decode_errors) < 100:
            self.decode_errors.append(detail)

    def skip(self, reason: SkipReason, where: str, detail: str | None = None, n: int = 1) -> None:
        """Count ``n`` rows or messages of ``where`` left out for ``reason``."""
        _count(self.skipped, reason.value, where, n)
        if detail is not None and len(self.decode_errors) < 100:
            self.decode_errors.append(detail)

    def lines(self) -> list[str]:
        """The drops said: one line per reason (:func:`drop_lines`)."""
        dropped = named_books(self.source, self.dropped_files, {})
        return drop_lines(dropped, named_books(self.source, self.skipped, {}))

    def decoded(
        self, stream: Stream, error: DecodeError | None = None, where: str | None = None
    ) -> None:
        """Count one decode of ``stream``: it worked, or it raised ``error`` (at ``where``)."""
        d = self.decodes.setdefault(stream.value, {"ok": 0, "failed": 0, "first": None})
        if error is None:
            d["ok"] += 1
            return
        d["failed"] += 1
        self.failed_at = where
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
        """Sum of two reports of the same source (shards of one sequence).

        Raises:
            FrameError: the two count different clocks.
        """
        if other.clock != self.clock:
            raise FrameError(
                f"{self.source}: cannot add the books of the {other.clock} clock to the "
                f"{self.clock} clock's"
            )
        out = FrameReport(self.source, self.read + other.read, self.kept + other.kept)
        out.clock = self.clock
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
        for books in (self.dropped_files, other.dropped_files):
            _add(out.dropped_files, books)
        for books in (self.skipped, other.skipped):
            _add(out.skipped, books)
        for tally in (self.decodes, other.decodes):
            for k, counts in tally.items():
                d = out.decodes.setdefault(k, {"ok": 0, "failed": 0, "first": None})
                d["ok"] += int(counts["ok"])
                d["failed"] += int(counts["failed"])
                d["first"] = d["first"] or counts["first"]
        return out

    def to_dict(self) -> dict[str, Any]:
        """The books as JSON: ``clock``, and the clock's messages read as ``<clock>_read``
        (``lidar_read``, ``camera_read``); ``dropped_files`` and ``skipped`` where not
        empty."""
        out: dict[str, Any] = {
            "source": self.source,
            "clock": self.clock,
            f"{self.clock}_read": self.read,
            "kept": self.kept,
            "dropped": dict(sorted(self.dropped.items())),
            "missing_optional": dict(sorted(self.missing.items())),
            "messages": dict(sorted(self.messages.items())),
            "decode_errors": list(self.decode_errors),
            "decodes": {k: dict(v) for k, v in sorted(self.decodes.items())},
        }
        if self.dropped_files:
            out["dropped_files"] = _sorted(self.dropped_files)
        if self.skipped:
            out["skipped"] = _sorted(self.skipped)
        return out
