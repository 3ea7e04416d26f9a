"""Everything this package knows of rosbags beyond its documented use, in one place.

rosbags reads ROS1 bags, ROS2 bag folders and MCAP files. This adapter:

- checks that the installed rosbags is a release this code was written against
  (:func:`check_version`; pyproject.toml pins the same range);
- reads ROS1 bags through :class:`Ros1Reader`, a ``rosbags.rosbag1.Reader``
  whose ``open`` first runs the layout guard (:mod:`._ros1_guard`), whose chunk
  reading caps decompression at each chunk's declared size, and whose messages
  are read one at a time at their index offset (:meth:`Ros1Reader.entries`):
  from an uncompressed chunk only the record and its first bytes are read, the
  data when a caller asks (:class:`Payload`, with the file and chunk spans it
  reads from, in :mod:`._payloads`: a part of this adapter kept in its own file);
- tells damage by exception type and by what it checks itself: every failure
  leaves here as a :class:`~tomd_datasets.errors.SourceError` subclass (or a
  :class:`~tomd_datasets.errors.DependencyError` for another rosbags release);
  a rosbags bug (``AssertionError``, ``KeyError``...) is left as it is;
- offers what salvage and the recording writer need (:data:`Writer`,
  :data:`WriterError`, :func:`definition_matches`, :func:`recording_converters`).
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import importlib.metadata
import io
import re
import sqlite3
import struct
from collections.abc import Callable, Collection, Iterator, Sequence
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, MessageDefinitionFormat, Nodetype
from rosbags.rosbag1 import Reader as _Reader1
from rosbags.rosbag1 import ReaderError as _Reader1Error
from rosbags.rosbag1 import Writer, WriterError
from rosbags.rosbag1.reader import Chunk, IndexData
from rosbags.rosbag2 import Reader as _Reader2
from rosbags.rosbag2 import ReaderError as _Reader2Error
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from tomd_datasets.errors import BagDamagedError, DependencyError, SourceError, SourceNotFoundError
from tomd_datasets.sources._payloads import STAMP_BYTES, BagFile, Payload, Span
from tomd_datasets.sources._ros1 import (
    MAX_RECORD_HEADER,
    Op,
    decompress_bounded,
    field_time,
    field_uint,
    parse_header,
    record_op,
)
from tomd_datasets.sources._ros1_guard import ChunkLayout, check_ros1_layout

__all__ = [
    "PAYLOAD_ERRORS",
    "SUPPORTED",
    "BagReader",
    "Connection",
    "Payload",
    "Ros1Reader",
    "Writer",
    "WriterError",
    "check_version",
    "definition_matches",
    "deserializer",
    "has_header",
    "numeric_fields",
    "recording_converters",
]

#: The rosbags releases whose internals this module is written against: [low, high).
SUPPORTED = ((0, 11, 9), (0, 12, 0))

#: Bytes read at a message record: its header, and small messages whole.
_HEAD = 4096
#: An uncompressed chunk up to this size is read whole (one read for its many small
#: messages); a larger one holds few large messages, read one at a time.
_WHOLE_CHUNK = 2 << 20
_NUMERIC = {
    "float32",
    "float64",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
}
#: What a deserialiser raises on a payload that does not fit its type (a short
#: buffer, a bad length or string). Not TypeError or AttributeError: a decoder that
#: raises them is wrong, not the data.
PAYLOAD_ERRORS = (SerdeError, ValueError, IndexError, OverflowError, struct.error)
# What rosbags' ROS1 index parsing lets escape on a file the guard let through
# (a field of the wrong size or text): the index is damaged.
_INDEX_ERRORS = (struct.error, ValueError, IndexError, EOFError, OverflowError)
# What rosbags' ROS2 readers (metadata YAML, MCAP records, SQLite) raise on a
# damaged file besides their own ReaderError. Not AssertionError, KeyError or
# RuntimeError: those are bugs, ours or rosbags', and surface as such.
_ROS2_ERRORS = (
    _Reader2Error,
    struct.error,
    ValueError,
    IndexError,
    EOFError,
    OverflowError,
    OSError,
    sqlite3.DatabaseError,
)


@functools.cache
def check_version() -> str:
    """The installed rosbags release, checked against :data:`SUPPORTED`.

    Raises:
        DependencyError: another release (its internals may differ).
    """
    version = importlib.metadata.version("rosbags")
    m = re.match(r"(\d+)\.(\d+)\.(\d+)", version)
    have = tuple(int(x) for x in m.groups()) if m else ()
    low, high = SUPPORTED
    if not low <= have < high:
        raise DependencyError(
            f"rosbags {version} is not a release this package supports (>= "
            f"{'.'.join(map(str, low))}, < {'.'.join(map(str, high))}); its reader "
            "internals may differ. Install the rosbags version pyproject.toml names."
        )
    return version


def _changed(what: str) -> DependencyError:
    return DependencyError(
        f"rosbags {check_version()} does not behave as this package expects ({what}); "
        "install the rosbags version pyproject.toml names"
    )


def _damaged(name: str, what: str) -> BagDamagedError:
    return BagDamagedError(f"{name}: {what}; try `tomd salvage`")


# -- message records ---------------------------------------------------------------------


def _u32(buf: bytes, pos: int) -> int:
    return int.from_bytes(buf[pos : pos + 4], "little")


def _message_at(span: Span, offset: int, name: str) -> tuple[int, int, Payload]:
    """(connection id, record time, payload) of the message record an index entry points at.

    Connection records before it are skipped, as rosbags does. Every length is
    checked against the chunk; a record that is not a message, or lacks its
    ``conn`` or ``time`` field, is damage.
    """
    pos = offset
    while True:
        head = span.read(pos, _HEAD)
        hlen = _u32(head, 0) if len(head) >= 4 else -1
        if hlen < 0 or hlen > MAX_RECORD_HEADER or pos + 8 + hlen > span.size:
            raise _damaged(name, f"a record at chunk offset {pos} runs past its chunk")
        need = 8 + hlen + STAMP_BYTES
        if len(head) < need and pos + len(head) < span.size:  # a long header: read on
            head = span.read(pos, need)
        fields = parse_header(head[4 : 4 + hlen])
        op = record_op(fields)
        dlen = _u32(head, 4 + hlen)
        data_at = pos + 8 + hlen
        if fields is None or data_at + dlen > span.size:
            raise _damaged(name, f"the record at chunk offset {pos} is malformed")
        if op is Op.CONNECTION:
            pos = data_at + dlen
            continue
        conn, time = field_uint(fields, "conn", 4), field_time(fields, "time")
        if op is not Op.MSG_DATA or conn is None or time is None:
            raise _damaged(name, f"the index points at chunk offset {pos}, not at a message")
        return conn, time, span.payload(data_at, dlen, head[8 + hlen :])


def _bounded(layout: ChunkLayout, name: str, pos: int) -> Callable[[bytes], bytes]:
    """A chunk decompressor that stops at the size the chunk declares."""

    def run(data: bytes) -> bytes:
        try:
            out, _, over = decompress_bounded(layout.compression, data, layout.declared)
        except (RuntimeError, OSError, EOFError) as err:  # lz4's and bz2's "corrupt data"
            raise _damaged(
                name, f"the {layout.compression} chunk at byte {pos} does not decompress ({err})"
            ) from err
        if over:
            raise _damaged(
                name, f"the chunk at byte {pos} decompresses past its declared {layout.declared}"
            )
        return out

    return run


# -- ROS1 ----------------------------------------------------------------------------------


class Ros1Reader(_Reader1):
    """rosbags' ROS1 reader, guarded, bounded, and reading one message at a time.

    Args:
        path: the bag (a ``.bag`` name; a symlink is fine).
        name: how errors name it (the path the user gave).

    Raises (``open``):
        SourceError: not a ROS1 2.0 bag, or a chunk over the size limit.
        BagDamagedError: unindexed, or the index or a length does not fit the file.
        DependencyError: another rosbags release.
    """

    def __init__(self, path: Path, name: str | None = None) -> None:
        super().__init__(path)
        self.name = name or str(path)
        self._path = Path(path)
        self.layout: dict[int, ChunkLayout] = {}
        self._file = BagFile(self._path, self.name)
        self._chunks_read: set[int] = set()

    def open(self) -> None:
        check_version()
        try:
            self.layout = check_ros1_layout(self._path, self.name)
            super().open()
        except _Reader1Error as err:
            raise _damaged(self.name, f"the bag's index does not read ({err})") from err
        except OSError as err:
            raise SourceError(f"{self.name}: cannot read ({err})") from err
        except _INDEX_ERRORS as err:
            raise _damaged(
                self.name, f"the bag's index is corrupt ({type(err).__name__}: {err})"
            ) from err
        if self._chunks_read != set(self.chunks):
            self.close()
            raise _changed("its ROS1 reader did not read each chunk through read_chunk")
        self._file.open()

    def close(self) -> None:
        self._file.close()
        super().close()

    def read_chunk(self) -> Chunk:
        """The chunk record at the current position, its decompression capped."""
        assert self.bio is not None
        pos = self.bio.tell()
        chunk = super().read_chunk()
        layout = self.layout.get(pos)
        if layout is None:
            raise _changed(f"a chunk read at byte {pos}, where the bag's index names none")
        self._chunks_read.add(pos)
        if layout.compression == "none":
            return chunk
        return chunk._replace(decompressor=_bounded(layout, self.name, pos))

    def entries(
        self, connections: Collection[Connection], start: int | None, stop: int | None
    ) -> Iterator[tuple[Connection, int, Payload]]:
        """``(connection, record time, payload)`` of ``connections``' messages in time order.

        ``start`` / ``stop`` select by record time ([start, stop)).

        Raises:
            BagDamagedError: a record disagrees with the index or does not fit its chunk.
        """
        connmap = {c.id: c for c in self.connections}
        indexes: list[list[IndexData]] = [self.indexes[c.id] for c in connections]
        cached: tuple[int, Span | None] = (-1, None)
        for entry in heapq.merge(*indexes):
            if start is not None and entry.time < start:
                continue
            if stop is not None and entry.time >= stop:
                return
            if cached[0] != entry.chunk_pos:
                cached = (entry.chunk_pos, self._span(entry.chunk_pos))
            span = cached[1]
            assert span is not None
            cid, time, payload = _message_at(span, entry.offset, self.name)
            conn = connmap.get(cid)
            if conn is None:
                raise _damaged(
                    self.name,
                    f"a message record disagrees with the bag's index (it names "
                    f"connection {cid}, which the index does not define)",
                )
            if time != entry.time:
                raise _damaged(
                    self.name,
                    "a message record disagrees with the bag's index (record time "
                    "differs from the index)",
                )
            yield conn, time, payload

    def _span(self, pos: int) -> Span:
        chunk = self.chunks[pos]
        if self.layout[pos].compression == "none" and chunk.datasize > _WHOLE_CHUNK:
            return Span(chunk.datasize, None, self._file, chunk.datapos)
        data = chunk.decompressor(self._file.read(chunk.datapos, chunk.datasize))
        return Span(len(data), data, self._file, chunk.datapos)


class _Ros2Reader(_Reader2):
    """rosbags' ROS2 reader, its failures at open told apart from rosbags' own."""

    def __init__(self, path: Path, name: str) -> None:
        super().__init__(path)
        self.name = name

    def open(self) -> None:
        try:
            super().open()
        except _ROS2_ERRORS as err:
            what = f"the bag does not read ({type(err).__name__}: {err})"
            raise _damaged(self.name, what) from err


# -- any bag -------------------------------------------------------------------------------


class BagReader(AnyReader):
    """``rosbags.highlevel.AnyReader`` over this module's readers.

    Args:
        paths: ROS1 bags (``.bag`` names), or one ROS2 folder or MCAP file.
        names: how errors name each path (the paths the user gave).

    Raises:
        SourceNotFoundError: a path does not exist.
        SourceError: a ROS2 path rosbags has no storage plugin for.
        DependencyError: another rosbags release.
    """

    def __init__(self, paths: Sequence[Path], names: Sequence[str]) -> None:
        check_version()
        self.name = names[0] if len(names) == 1 else f"{names[0]} (+parts)"
        try:
            super().__init__(list(paths))
        except FileNotFoundError as err:
            raise SourceNotFoundError(f"{self.name}: {err}") from err
        except AnyReaderError as err:  # only a ROS2 reader's constructor raises it
            raise SourceError(f"{self.name}: not a ROS bag or MCAP file ({err})") from err
        pairs = list(zip(paths, names, strict=True))
        if self.is2:
            self.readers = [_Ros2Reader(p, n) for p, n in pairs]
        else:
            self.readers = [Ros1Reader(p, n) for p, n in pairs]

    def _open(self) -> None:
        """Open the readers and build the typestore, as rosbags does, reusing a built one.

        A conversion opens one bag once per shard; parsing its message
        definitions and generating their types is most of an open. A typestore
        is only read from once built, so bags with the same definitions share one.
        """
        if self.is2:
            super()._open()
            return
        assert self.stack is not None
        for reader in self.readers:
            self.stack.enter_context(reader)
        connections = [c for r in self.readers for c in r.connections]
        defs = {
            (c.msgtype, c.msgdef.data, c.digest)
            for c in connections
            if c.msgdef.format == MessageDefinitionFormat.MSG
        }
        if connections and not defs:
            raise AnyReaderError("Bag contains no type definitions.")
        self.typestore = _ros1_typestore(tuple(sorted(defs)))
        self.connections = connections

    def open(self) -> None:
        """Open every reader, then the message definitions.

        Raises:
            SourceError, BagDamagedError: as the readers; or the bag's message
                definitions do not parse or do not match their digests.
        """
        try:
            super().open()
        except AnyReaderError as err:  # the readers raise ours: this is the typesystem's
            raise _damaged(self.name, f"its message definitions are unusable ({err})") from err

    def payloads(
        self, connections: Collection[Connection], start: int | None, stop: int | None
    ) -> Iterator[tuple[Connection, int, Payload]]:
        """``(connection, record time, payload)`` of ``connections`` in time order, all readers.

        Raises:
            BagDamagedError: the bag turns out to be damaged while reading.
        """
        if self.is2:
            yield from self._ros2(connections, start, stop)
            return
        gens = []
        for reader in self.readers:
            mine = [c for c in connections if c.owner is reader]
            if mine and isinstance(reader, Ros1Reader):
                gens.append(reader.entries(mine, start, stop))
        yield from heapq.merge(*gens, key=lambda x: x[1])

    def _ros2(
        self, connections: Collection[Connection], start: int | None, stop: int | None
    ) -> Iterator[tuple[Connection, int, Payload]]:
        it = self.messages(connections=connections, start=start, stop=stop)
        while True:
            try:
                conn, time, raw = next(it)
            except StopIteration:
                return
            except _ROS2_ERRORS as err:
                raise _damaged(
                    self.name, f"bag data is corrupt ({type(err).__name__}: {err})"
                ) from err
            yield conn, int(time), Payload.of(bytes(raw))


# -- types -----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _ros1_typestore(defs: tuple[tuple[str, str, str], ...]) -> Typestore:
    """The typestore of ROS1 ``(msgtype, definition, md5sum)`` triples, digests checked.

    Raises:
        AnyReaderError: a digest does not match its definition.
        TypesysError: a definition does not parse.
    """
    typs: dict[str, Any] = {}
    for msgtype, msgdef, _ in defs:
        typs.update(get_types_from_msg(msgdef, msgtype))
    ts = get_typestore(Stores.EMPTY)
    ts.register(typs)
    for msgtype, _, digest in defs:
        if digest and (have := ts.generate_msgdef(msgtype)[1]) != digest:
            raise AnyReaderError(f"Message type {msgtype!r} hash mismatch {have} != {digest}")
    return ts


def deserializer(reader: AnyReader, msgtype: str) -> Callable[[bytes], Any]:
    """Serialised bytes → ``msgtype``'s message, in the reader's format (ROS1 or CDR).

    The typestore is bound here: the reader swaps in an empty one on close, and a
    sample taken from an open source must still decode afterwards.
    """
    ts = reader.typestore
    deser = ts.deserialize_cdr if reader.is2 else ts.deserialize_ros1
    return lambda raw: deser(raw, msgtype)


def _fields(typestore: Typestore, msgtype: str) -> list[tuple[str, Any]]:
    try:
        return list(typestore.fielddefs[msgtype][1])
    except KeyError:
        return []


def numeric_fields(typestore: Typestore, msgtype: str) -> list[str]:
    """The names of ``msgtype``'s numeric fields (base types), in order."""
    return [
        name
        for name, (node, detail) in _fields(typestore, msgtype)
        if node == Nodetype.BASE and detail[0] in _NUMERIC
    ]


def has_header(typestore: Typestore, msgtype: str) -> bool:
    """True when ``msgtype``'s first field is a ``std_msgs/Header``."""
    fields = _fields(typestore, msgtype)
    return bool(fields) and fields[0][1] == (Nodetype.NAME, "std_msgs/msg/Header")


def definition_matches(msgtype: str, msgdef: str, md5sum: str) -> bool:
    """True when a ROS1 message definition parses and its md5sum is ``md5sum``.

    For salvage: a connection whose definition is damaged would make every
    reader refuse the rebuilt bag.
    """
    try:
        ts = get_typestore(Stores.EMPTY)
        ts.register(get_types_from_msg(msgdef, msgtype))
        return bool(ts.generate_msgdef(msgtype)[1] == md5sum)
    except Exception:  # any failure of rosbags' parser on damaged text means "not usable"
        return False


def recording_converters(
    reader: AnyReader, connections: Sequence[Connection], writer: Any
) -> tuple[dict[tuple[int, object], Any], dict[str, Any]]:
    """Output connections for ``connections`` on ``writer``, and a raw-message converter per type.

    rosbags' converter module (not re-exported by ``rosbags.convert``) does what
    ``rosbags-convert`` does: types and message definitions carried across,
    ROS1 ↔ CDR where the formats differ. What it prints goes nowhere.

    Raises:
        DependencyError: the installed rosbags has no such converter.
    """
    check_version()
    try:
        # imported here: only a recording writer needs it, and a release without it
        # is a DependencyError, not an import failure of the readers
        from rosbags.convert.converter import create_connections_converters
    except ImportError as err:  # pragma: no cover - another rosbags release
        raise _changed("it has no rosbags.convert.converter.create_connections_converters") from err
    dest: Typestore | None = None
    if reader.is2 == (not isinstance(writer, Writer)):
        # the same format: rosbags would write into the reader's typestore, which
        # this module shares between readers; give it a copy
        dest = get_typestore(Stores.EMPTY)
        dest.register(reader.typestore.fielddefs)
    with contextlib.redirect_stdout(io.StringIO()):
        connmap, convmap = create_connections_converters(list(connections), dest, reader, writer)
    return dict(connmap), dict(convmap)
