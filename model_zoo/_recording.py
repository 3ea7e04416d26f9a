"""``tomd predict --recording``: a bag's messages copied, with the predictions added.

The output (ROS1 ``.bag``, or ROS2 ``.mcap``: one MCAP file, as Foxglove opens
it) holds every message of the source, converted between ROS1 and CDR where the
formats differ (rosbags' own converter, as ``rosbags-convert`` uses it), plus per
predicted frame:

- :data:`MASK_TOPIC`: ``sensor_msgs/Image``, mono8, :data:`MASK_TRAIL` where
  traversable and 0 elsewhere, at the left image's size;
- :data:`OVERLAY_TOPIC`: ``sensor_msgs/CompressedImage`` (jpeg or png), the left
  image with the predicted trail drawn over it.

Both carry the left image's header (stamp and ``frame_id``) and are written
right after that image, at its record time, so the file stays in record-time
order and a viewer shows them beside the camera they were computed from.

One pass: :class:`TeeSource` hands frame assembly the samples it asks for while
keeping every message it reads in :class:`RecordingWriter`'s queue, which is
written out up to each frame's left image once that frame is predicted. The
queue holds what assembly reads ahead (under a second of messages); a stretch
without frames is written out once it is :data:`HOLD_NS` older than the newest
message, so memory does not grow with the recording. The file is written to a
temporary name and renamed when closed: closing (also on Ctrl-C) leaves an
indexed, readable recording of everything read so far.
"""

from __future__ import annotations

import os
import shutil
import threading
from collections import deque
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Literal, NamedTuple

import cv2
import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection
from rosbags.typesys import Stores, get_typestore

from tomd_datasets.errors import ConfigError
from tomd_datasets.frames import FrameTolerances
from tomd_datasets.sources.records import Sample, Stream
from tomd_datasets.sources.rosbag import BagSource, recording_converters
from tomd_datasets.sources.topicmap import TopicInfo, TopicMap

__all__ = [
    "HOLD_NS",
    "MASK_TOPIC",
    "MASK_TRAIL",
    "OVERLAY_TOPIC",
    "RECORDING_SUFFIXES",
    "OverlayFormat",
    "RecordingWriter",
    "TeeSource",
    "check_recording_path",
]

MASK_TOPIC: Final = "/tomd/traversable/mask"
#: image_transport's naming: a ``CompressedImage`` topic is ``<base>/compressed``.
OVERLAY_TOPIC: Final = "/tomd/traversable/overlay/compressed"
#: The mask's value for traversable pixels (0 elsewhere): an OpenCV-style binary
#: mask, visible as white in any image viewer (class ids 0/1 would look black).
MASK_TRAIL: Final = 255
RECORDING_SUFFIXES: Final = (".bag", ".mcap")
_OURS: Final = frozenset({MASK_TOPIC, OVERLAY_TOPIC})
_TOL = FrameTolerances()
#: How far behind the newest message a frame's left image can be when assembly
#: yields the frame (it reads ``future_ns + lookahead_ns`` past the LiDAR stamp; the
#: image lies within ``image_ns`` of it), with a second's margin for record times
#: that trail the stamps. Messages older than that are written without waiting.
HOLD_NS: Final = _TOL.future_ns + _TOL.lookahead_ns + _TOL.image_ns + 1_000_000_000
_JPEG_QUALITY: Final = 90

OverlayFormat = Literal["jpeg", "png"]


def check_recording_path(path: Path) -> Path:
    """``path`` if it names a recording this writes (``.bag`` or ``.mcap``).

    Raises:
        ConfigError: another suffix, or a folder there.
    """
    if path.suffix.lower() not in RECORDING_SUFFIXES:
        raise ConfigError(
            f"--recording {path}: name a .mcap (ROS2, MCAP storage) or .bag (ROS1) file"
        )
    if path.is_dir():
        raise ConfigError(f"--recording {path}: is a folder; name a file")
    return path


class _Queued(NamedTuple):
    conn: Connection
    time_ns: int
    raw: bytes
    left_stamp_ns: int | None  # the Sample's stamp, for messages of the left image's topic
    keep: bool  # inside --start/--end


def _converters(reader: Any, writer: Any) -> tuple[dict[tuple[int, object], Any], dict[str, Any]]:
    """Output connections for ``reader``'s, and a raw-message converter per type.

    The source's own :data:`MASK_TOPIC` and :data:`OVERLAY_TOPIC` (a recording
    this wrote, predicted on again) are left out: the new predictions replace them.
    """
    kept = [c for c in reader.connections if c.topic not in _OURS]
    return recording_converters(reader, kept, writer)


class RecordingWriter:
    """One output recording of one open :class:`BagSource` (a context manager).

    Args:
        path: ``.bag`` or ``.mcap`` (see :func:`check_recording_path`).
        source: the open bag whose messages are copied.
        overlay_format: the overlay's compression.
        start_ns, stop_ns: copy only messages recorded in ``[start, stop)``.

    Raises:
        ConfigError: ``path`` cannot be written.
    """

    def __init__(
        self,
        path: Path,
        source: BagSource,
        *,
        overlay_format: OverlayFormat = "jpeg",
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> None:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        self.path = check_recording_path(path)
        self.is2 = path.suffix.lower() == ".mcap"
        self.source = source
        self.reader = source.reader
        self.overlay_format = overlay_format
        self.start_ns, self.stop_ns = start_ns, stop_ns
        left = source.resolved.get(Stream.LEFT)
        self.left_topic = None if left is None else left.topic
        self.partial = path.with_name(f"{path.name}.partial")
        self._remove(self.partial)
        self.writer: Any
        if self.is2:
            self.writer = Writer2(self.partial, version=9, storage_plugin=StoragePlugin.MCAP)
        else:
            self.writer = Writer1(self.partial)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer.open()
        except OSError as err:
            raise ConfigError(f"--recording {path}: cannot be written ({err})") from err
        self.connmap, self.convmap = _converters(self.reader, self.writer)
        self.ts = get_typestore(Stores.ROS2_HUMBLE if self.is2 else Stores.ROS1_NOETIC)
        self.mask_conn = self.writer.add_connection(
            MASK_TOPIC, "sensor_msgs/msg/Image", typestore=self.ts
        )
        self.overlay_conn = self.writer.add_connection(
            OVERLAY_TOPIC, "sensor_msgs/msg/CompressedImage", typestore=self.ts
        )
        self.queue: deque[_Queued] = deque()
        self.recent: deque[_Queued] = deque(maxlen=4)  # left images written, newest last
        self.last_ns = 0
        self.copied = 0
        self.masks = 0
        self._seq = 0
        self._open = True
        # the prepare stage takes messages while the write stage adds frames (pipelined)
        self._lock = threading.Lock()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @staticmethod
    def _remove(p: Path) -> None:
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink(missing_ok=True)

    # -- the source's messages ---------------------------------------------------
    def take(self, conn: Connection, time_ns: int, raw: bytes, sample: Sample | None) -> None:
        """Queue one source message; write out what no frame can still come before."""
        with self._lock:
            self._take(conn, time_ns, raw, sample)

    def _take(self, conn: Connection, time_ns: int, raw: bytes, sample: Sample | None) -> None:
        left = sample is not None and conn.topic == self.left_topic
        stamp = sample.timestamp_ns if sample is not None and left else None
        keep = (self.start_ns is None or time_ns >= self.start_ns) and (
            self.stop_ns is None or time_ns < self.stop_ns
        )
        self.queue.append(_Queued(conn, time_ns, raw, stamp, keep))
        while self.queue and time_ns - self.queue[0].time_ns > HOLD_NS:
            self._copy(self.queue.popleft())

    def _copy(self, item: _Queued) -> None:
        if item.left_stamp_ns is not None:
            self.recent.append(item)
        out = self.connmap.get((item.conn.id, item.conn.owner))
        if not item.keep or out is None:  # outside --start/--end, or an old prediction
            return
        self.writer.write(out, item.time_ns, self.convmap[item.conn.msgtype](item.raw))
        self.last_ns = max(self.last_ns, item.time_ns)
        self.copied += 1

    # -- the predictions ---------------------------------------------------------
    def frame(
        self,
        left_stamp_ns: int,
        mask: npt.NDArray[np.uint8] | None = None,
        overlay: npt.NDArray[np.uint8] | None = None,
    ) -> None:
        """Write the source up to the frame's left image, then its mask and overlay.

        Args:
            left_stamp_ns: the frame's left image stamp (``Frame.left_timestamp_ns``).
            mask: ``(H, W)`` 1 traversable, or ``None`` for a frame not predicted
                (``--every``): the source is written up to its image, nothing added.
            overlay: ``(H, W, 3)`` RGB, the image with the trail drawn over it.
        """
        with self._lock:
            self._frame(left_stamp_ns, mask, overlay)

    def _frame(
        self,
        left_stamp_ns: int,
        mask: npt.NDArray[np.uint8] | None,
        overlay: npt.NDArray[np.uint8] | None,
    ) -> None:
        anchor: _Queued | None = None
        for i, item in enumerate(self.queue):
            if item.left_stamp_ns == left_stamp_ns:
                for _ in range(i + 1):
                    self._copy(self.queue.popleft())
                anchor = item
                break
        else:  # written already (an image two sweeps share, or held past HOLD_NS)
            anchor = next((r for r in self.recent if r.left_stamp_ns == left_stamp_ns), None)
        if mask is None:
            return
        frame_id = "" if anchor is None else self._frame_id(anchor)
        time_ns = max(self.last_ns, anchor.time_ns if anchor is not None else 0)
        header = self._header(left_stamp_ns, frame_id)
        self._write(self.mask_conn, time_ns, self._mask_msg(header, mask), "sensor_msgs/msg/Image")
        if overlay is not None:
            msg = self._overlay_msg(header, overlay)
            self._write(self.overlay_conn, time_ns, msg, "sensor_msgs/msg/CompressedImage")
        self.masks += 1

    def _frame_id(self, item: _Queued) -> str:
        ts = self.reader.typestore
        deser = ts.deserialize_cdr if self.reader.is2 else ts.deserialize_ros1
        msg: Any = deser(item.raw, item.conn.msgtype)
        return str(msg.header.frame_id)

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        T = self.ts.types
        stamp = T["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        )
        if self.is2:
            return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)
        self._seq += 1
        return T["std_msgs/msg/Header"](seq=self._seq - 1, stamp=stamp, frame_id=frame_id)

    def _mask_msg(self, header: Any, mask: npt.NDArray[np.uint8]) -> Any:
        h, w = mask.shape
        px = np.where(mask.astype(bool), np.uint8(MASK_TRAIL), np.uint8(0)).astype(np.uint8)
        return self.ts.types["sensor_msgs/msg/Image"](
            header=header,
            height=h,
            width=w,
            encoding="mono8",
            is_bigendian=0,
            step=w,
            data=px.reshape(-1),
        )

    def _overlay_msg(self, header: Any, rgb: npt.NDArray[np.uint8]) -> Any:
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        if self.overlay_format == "jpeg":
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])
        else:
            ok, buf = cv2.imencode(".png", bgr)
        if not ok:  # pragma: no cover - cv2 encodes every uint8 BGR image
            raise ConfigError(f"{self.overlay_format} encoding failed for a {rgb.shape} image")
        return self.ts.types["sensor_msgs/msg/CompressedImage"](
            header=header, format=self.overlay_format, data=buf.reshape(-1)
        )

    def _write(self, conn: Connection, time_ns: int, msg: Any, msgtype: str) -> None:
        ser = self.ts.serialize_cdr if self.is2 else self.ts.serialize_ros1
        self.writer.write(conn, time_ns, ser(msg, msgtype))
        self.last_ns = max(self.last_ns, time_ns)

    # -- the end -----------------------------------------------------------------
    def close(self) -> None:
        """Write what is queued, close the file (index, footer) and give it its name."""
        with self._lock:
            self._close()

    def _close(self) -> None:
        if not self._open:
            return
        self._open = False
        try:
            while self.queue:
                self._copy(self.queue.popleft())
        finally:
            self.writer.close()
        if self.is2:  # the ROS2 writer makes a bag folder; the recording is its one .mcap
            inner = self.partial / f"{self.partial.name}.mcap"
            os.replace(inner, self.path)
            shutil.rmtree(self.partial)
        else:
            os.replace(self.partial, self.path)


class TeeSource:
    """An open :class:`BagSource` read once for two: frame assembly gets the samples it
    asks for, ``recording`` every message (:meth:`RecordingWriter.take`)."""

    def __init__(self, source: BagSource, recording: RecordingWriter) -> None:
        self.source = source
        self.recording = recording
        self.name: str = source.name
        self.topic_map: TopicMap = source.topic_map
        self.topics: list[TopicInfo] = source.topics
        self.resolved: dict[Stream, TopicInfo] = source.resolved

    def __enter__(self) -> TeeSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        return None  # the bag is the caller's to close

    def check_required(self) -> None:
        self.source.check_required()

    def time_span(self) -> tuple[int, int]:
        return self.source.time_span()

    def scan(self) -> Iterator[tuple[str, int, Sample | None]]:
        return self.source.scan()

    def samples(
        self,
        streams: Sequence[Stream] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[Sample]:
        wanted = set(streams) if streams is not None else set(self.resolved)
        for conn, time_ns, raw, sample in self.source.records(start_ns=start_ns, stop_ns=stop_ns):
            self.recording.take(conn, time_ns, raw, sample)
            if sample is not None and sample.stream in wanted:
                yield sample
