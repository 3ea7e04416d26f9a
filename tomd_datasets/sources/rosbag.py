"""ROS1 bags, ROS2 bag folders and MCAP files, read through the rosbags adapter.

Streaming: messages are read one at a time in time order and decoded only when
a caller asks (``Sample.value()``); from an uncompressed ROS1 chunk a large
message's bytes are read only then, so memory stays flat however long the bag.
Timestamps are the message header's stamp (the sensor's clock), falling back to
the bag's record time where a type has no header or the stamp is zero.

The decoders are in :mod:`~tomd_datasets.sources._decoders`, the ROS1 layout
guard in :mod:`~tomd_datasets.sources._ros1_guard`, and all that is known of
rosbags' internals in :mod:`~tomd_datasets.sources._rosbags`.
"""

from __future__ import annotations

import struct
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from tomd_datasets.errors import DecodeError, SourceError, SourceNotFoundError, StreamError
from tomd_datasets.sources import _ros1
from tomd_datasets.sources._decoders import (
    cloud_dtype,
    decode_image_msg,
    decoder_for,
    encoded_decoder,
)
from tomd_datasets.sources._ros1 import MAX_MESSAGE_BYTES, decompress_bounded, is_ros1_bag
from tomd_datasets.sources._ros1_guard import check_ros1_layout
from tomd_datasets.sources._rosbags import (
    PAYLOAD_ERRORS,
    BagReader,
    Connection,
    Payload,
    deserializer,
    has_header,
    numeric_fields,
    recording_converters,
)
from tomd_datasets.sources.records import Sample, Stream
from tomd_datasets.sources.topicmap import TopicInfo, TopicMap, default_topic_map

__all__ = [
    "MAX_MESSAGE_BYTES",
    "BagSource",
    "check_ros1_layout",
    "cloud_dtype",
    "decode_image_msg",
    "decompress_bounded",
    "is_ros1_bag",
    "recording_converters",
]

_LUX_FIELD_PREFERENCE = ("lux", "illuminance", "value", "data")


class BagSource:
    """One recording: a ROS1 bag (or several split parts), a ROS2 bag folder, or an MCAP file.

    Use as a context manager::

        with BagSource([Path("seq1.bag")]) as src:
            for sample in src.samples():
                ...

    Opening asks for no stream: a bag without a camera opens, with only the
    streams it has in ``resolved``. :meth:`check_required` refuses one that lacks
    a stream the topic map marks ``required`` (conversion calls it).

    A stream with several candidate topics is refused on enter, unless
    ``keep_ambiguous``: then it is left out of ``resolved`` and its candidates
    are in ``ambiguous`` (``tomd inspect`` lists them).

    Raises (on enter):
        SourceNotFoundError: a path does not exist.
        BagDamagedError: the bag is truncated or unindexed (``tomd salvage`` rebuilds it).
        SourceError: the file is not a bag rosbags can read.
        StreamError: a stream's topic is mistyped, or ambiguous (without ``keep_ambiguous``).
    """

    def __init__(
        self,
        paths: Sequence[str | Path],
        topic_map: TopicMap | None = None,
        *,
        streams: Sequence[Stream] | None = None,
        keep_ambiguous: bool = False,
    ) -> None:
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise SourceError("no bag paths given")
        self.name = str(self.paths[0]) if len(self.paths) == 1 else f"{self.paths[0]} (+parts)"
        self.topic_map = topic_map or default_topic_map()
        self._wanted = list(streams) if streams is not None else None
        self._keep_ambiguous = keep_ambiguous
        self._reader: BagReader | None = None
        self.topics: list[TopicInfo] = []
        self.resolved: dict[Stream, TopicInfo] = {}
        self.ambiguous: dict[Stream, tuple[TopicInfo, ...]] = {}
        #: always empty: a damaged message is left out by frame assembly (``bad_rows``)
        self.skipped_rows: dict[str, tuple[int, str]] = {}
        self._decoders: dict[str, Callable[[bytes], Any]] = {}
        self._encoders: dict[str, Callable[[bytes], Any]] = {}
        self._stamp_kind: dict[str, str] = {}
        self._tmpdir: tempfile.TemporaryDirectory[str] | None = None

    # -- lifecycle ---------------------------------------------------------------
    def __enter__(self) -> BagSource:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        for p in self.paths:
            if not p.exists():
                raise SourceNotFoundError(f"{p}: no such bag")
        try:
            reader = BagReader(self._reader_paths(), [str(p) for p in self.paths])
            reader.open()
        except BaseException:
            self.close()  # the symlinks' folder
            raise
        self._reader = reader
        try:
            counts: dict[str, int] = {}
            types: dict[str, str] = {}
            for c in reader.connections:
                counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
                types.setdefault(c.topic, c.msgtype)
            self.topics = [TopicInfo(t, types[t], counts[t]) for t in sorted(types)]
            res = self.topic_map.resolution(
                self.topics,
                source=self.name,
                custom_numeric=lambda mt: self._lux_field(mt) is not None,
                streams=self._wanted,
            )
            if not self._keep_ambiguous:
                self.topic_map.refuse_ambiguous(res, source=self.name)
            self.resolved, self.ambiguous = res
            for stream, info in self.resolved.items():
                self._decoders[info.topic] = self._make_decoder(stream, info)
                if stream in (Stream.LEFT, Stream.RIGHT) and info.msgtype.endswith(
                    "/CompressedImage"
                ):
                    self._encoders[info.topic] = encoded_decoder(deserializer(reader, info.msgtype))
        except BaseException:
            self.close()
            raise

    def check_required(self) -> None:
        """Refuse a bag that lacks a stream the topic map marks ``required``.

        Raises:
            StreamError: naming the missing streams and every topic the bag holds.
        """
        self.topic_map.require(self.resolved, self.topics, source=self.name, streams=self._wanted)

    def close(self) -> None:
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    def _reader_paths(self) -> list[Path]:
        """The paths for the reader, which tells ROS1 from ROS2 by the ``.bag`` suffix.

        A ROS1 bag under another name (``x.bag.active``, left by a recorder that
        died, or ``x.partial``) is recognised by its magic bytes and handed over
        through a ``.bag`` symlink in a private temporary folder.
        """
        out: list[Path] = []
        for p in self.paths:
            if p.is_file() and p.suffix != ".bag" and is_ros1_bag(p):
                if self._tmpdir is None:
                    self._tmpdir = tempfile.TemporaryDirectory(prefix="tomd-bag-")
                link = Path(self._tmpdir.name) / f"{len(out)}_{p.name}.bag"
                link.symlink_to(p.resolve())
                out.append(link)
            else:
                out.append(p)
        return out

    @property
    def reader(self) -> BagReader:
        if self._reader is None:
            raise SourceError(f"{self.name}: source is not open")
        return self._reader

    # -- type helpers ------------------------------------------------------------
    def _lux_field(self, msgtype: str) -> str | None:
        """The numeric field a lux reading of a bag-defined type is taken from."""
        numeric = numeric_fields(self.reader.typestore, msgtype)
        for pref in _LUX_FIELD_PREFERENCE:
            for name in numeric:
                if name.lower() == pref:
                    return name
        return numeric[0] if numeric else None

    def _make_decoder(self, stream: Stream, info: TopicInfo) -> Callable[[bytes], Any]:
        mt = info.msgtype
        lux_field = self._lux_field(mt) if stream is Stream.LUX else None
        if stream is Stream.LUX and not mt.endswith("/Illuminance") and lux_field is None:
            raise StreamError(f"{self.name}: lux topic {info.topic} ({mt}) has no numeric field")
        return decoder_for(stream, mt, deserializer(self.reader, mt), lux_field)

    def _stamp(self, payload: Payload, msgtype: str, bag_time: int) -> int:
        kind = self._stamp_kind.get(msgtype)
        if kind is None:
            kind = "header" if has_header(self.reader.typestore, msgtype) else "bag"
            self._stamp_kind[msgtype] = kind
        raw = payload.head
        if kind == "bag" or len(raw) < 12:
            return bag_time
        if self.reader.is2:  # CDR: 4-byte encapsulation, then int32 sec, uint32 nanosec
            little = raw[1] == 1
            sec, nsec = struct.unpack_from("<iI" if little else ">iI", raw, 4)
        else:  # ROS1: uint32 seq, uint32 secs, uint32 nsecs
            sec, nsec = struct.unpack_from("<II", raw, 4)
        if sec == 0 and nsec == 0:
            return bag_time
        return int(sec) * 1_000_000_000 + int(nsec)

    # -- reading -----------------------------------------------------------------
    def time_span(self) -> tuple[int, int]:
        """(first, last) bag record time in ns, over all topics."""
        r = self.reader
        return int(r.start_time), int(r.end_time)

    def samples(
        self,
        streams: Sequence[Stream] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[Sample]:
        """Yield the resolved streams' messages in bag-time order.

        ``start_ns`` / ``stop_ns`` select by bag record time ([start, stop)).

        Raises:
            BagDamagedError: the bag turns out to be damaged while reading.
        """
        wanted = set(streams) if streams is not None else set(self.resolved)
        topic_stream = {i.topic: s for s, i in self.resolved.items() if s in wanted}
        conns = [c for c in self.reader.connections if c.topic in topic_stream]
        for conn, bag_time, payload in self._read(conns, start_ns, stop_ns):
            yield self._sample(topic_stream[conn.topic], conn, bag_time, payload)

    def scan(self) -> Iterator[tuple[str, int, Sample | None]]:
        """Every message of every topic, in bag-time order, decoding nothing.

        Yields ``(topic, stamp_ns, sample)``: the stamp as :meth:`samples` gives it
        (header stamp, else record time), and the :class:`Sample` where the topic
        is resolved to a stream (``None`` for topics the map does not use).

        Raises:
            BagDamagedError: the bag turns out to be damaged while reading.
        """
        topic_stream = {i.topic: s for s, i in self.resolved.items()}
        for conn, bag_time, payload in self._read(list(self.reader.connections), None, None):
            stream = topic_stream.get(conn.topic)
            if stream is not None:
                sample = self._sample(stream, conn, bag_time, payload)
                yield conn.topic, sample.timestamp_ns, sample
            else:
                yield conn.topic, self._stamp(payload, conn.msgtype, bag_time), None

    def records(
        self, *, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[tuple[Connection, int, bytes, Sample | None]]:
        """Every message of every topic in bag-time order, as recorded.

        Yields ``(connection, record_time_ns, raw, sample)``: the connection (one
        of ``self.reader.connections``), the record time, the serialised message
        (CDR if ``self.reader.is2``, else ROS1) and its :class:`Sample` where the
        topic is a resolved stream (``None`` otherwise). For copying a recording
        with messages added (``tomd predict --recording``). ``start_ns`` /
        ``stop_ns`` select by record time, as :meth:`samples`.

        Raises:
            BagDamagedError: the bag turns out to be damaged while reading.
        """
        topic_stream = {i.topic: s for s, i in self.resolved.items()}
        conns = list(self.reader.connections)
        for conn, bag_time, payload in self._read(conns, start_ns, stop_ns):
            stream = topic_stream.get(conn.topic)
            sample = None if stream is None else self._sample(stream, conn, bag_time, payload)
            yield conn, bag_time, payload.read(), sample

    def _read(
        self, conns: list[Connection], start_ns: int | None, stop_ns: int | None
    ) -> Iterator[tuple[Connection, int, Payload]]:
        if conns:
            yield from self.reader.payloads(conns, start_ns, stop_ns)

    def _sample(self, stream: Stream, conn: Connection, bag_time: int, payload: Payload) -> Sample:
        topic = conn.topic
        if payload.size > _ros1.MAX_MESSAGE_BYTES:
            return Sample(stream, bag_time, topic, _refuse(self.name, topic, payload.size))
        stamp = self._stamp(payload, conn.msgtype, bag_time)
        enc = self._encoders.get(topic)
        return Sample(
            stream,
            stamp,
            topic,
            _lazy(self._decoders[topic], payload, self.name, topic, stamp),
            None if enc is None else _lazy(enc, payload, self.name, topic, stamp),
        )


def _refuse(name: str, topic: str, size: int) -> Callable[[], Any]:
    def fail() -> Any:
        raise DecodeError(
            f"{name}: message on {topic} is {size} bytes, over the "
            f"{_ros1.MAX_MESSAGE_BYTES} byte limit"
        )

    return fail


def _lazy(
    fn: Callable[[bytes], Any], payload: Payload, name: str, topic: str, stamp: int
) -> Callable[[], Any]:
    def decode() -> Any:
        try:
            return fn(payload.read())
        except DecodeError as err:
            raise DecodeError(f"{name}: {topic} at {stamp} ns: {err}") from err
        except PAYLOAD_ERRORS as err:
            raise DecodeError(
                f"{name}: {topic} at {stamp} ns: payload does not decode "
                f"({type(err).__name__}: {err})"
            ) from err

    return decode
