"""The books of frame assembly (:mod:`tomd_datasets.frames`): the clocks, drops and counts.

Split from :mod:`tomd_datasets.frames`, which re-exports every name here.
A frame clock is the stream whose every message becomes a frame or a counted
drop: the LiDAR (``"lidar"``, conversion's clock) or the left camera
(``"camera"``, for recordings without a LiDAR). :class:`FrameReport` keeps the
books of one clock: ``kept + sum(dropped) == read``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Final, Literal

from tomd_datasets.errors import DecodeError, FrameError
from tomd_datasets.sources.records import Stream

__all__ = ["CLOCKS", "CLOCK_STREAMS", "Clock", "DropReason", "FrameReport"]

#: Which stream's messages the frames are made on: one frame, or one drop, per message.
Clock = Literal["lidar", "camera"]
#: Each clock's stream.
CLOCK_STREAMS: Final[dict[Clock, Stream]] = {"lidar": Stream.LIDAR, "camera": Stream.LEFT}
#: The clocks, the LiDAR's first (the one a recording with both runs on by default).
CLOCKS: Final[tuple[Clock, ...]] = ("lidar", "camera")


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


@dataclass
class FrameReport:
    """The accounting of one source: ``kept + sum(dropped) == read``.

    ``read`` counts the messages of the ``clock``'s stream (LiDAR sweeps, or left
    images on the camera clock). ``decodes`` counts, per stream, the decodes
    that worked (``ok``) and failed (``failed``, with the ``first`` failure's
    message): a stream none of whose messages decodes is not damaged data but
    the wrong data, and :meth:`check` says so once instead of counting a drop
    per frame.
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
        for tally in (self.decodes, other.decodes):
            for k, counts in tally.items():
                d = out.decodes.setdefault(k, {"ok": 0, "failed": 0, "first": None})
                d["ok"] += int(counts["ok"])
                d["failed"] += int(counts["failed"])
                d["first"] = d["first"] or counts["first"]
        return out

    def to_dict(self) -> dict[str, Any]:
        """The books as JSON: ``clock``, and the clock's messages read as ``<clock>_read``
        (``lidar_read``, ``camera_read``)."""
        return {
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
