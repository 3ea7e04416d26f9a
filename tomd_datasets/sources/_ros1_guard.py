"""The ROS1 layout guard: every length and offset of a bag checked against its file.

rosbags trusts the file: an absurd header length or chunk size makes it
allocate that many bytes, and an index record of another layout trips an
``assert``. :func:`check_ros1_layout` walks what rosbags' ROS1 reader reads at
open (the bag header, the connection and chunk-info records at ``index_pos``,
each chunk's header and its index records: a few hundred bytes per chunk, no
message data) and refuses anything that points past the file, is not the
record it should be, or declares a chunk over :func:`~._ros1.chunk_limit`.
The reader adapter (:mod:`~tomd_datasets.sources._rosbags`) runs it before
rosbags reads a byte.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO, NamedTuple

from tomd_datasets.errors import BagDamagedError, SourceError
from tomd_datasets.sources import _ros1
from tomd_datasets.sources._ros1 import (
    MAGIC,
    MAX_RECORD_HEADER,
    Op,
    field_uint,
    parse_header,
    record_op,
)

__all__ = ["ChunkLayout", "check_ros1_layout"]

_COMPRESSIONS = ("none", "lz4", "bz2")
#: An index record's header: 47 bytes, four fields (rosbags reads them at fixed offsets).
_INDEX_HEADER = 47


class ChunkLayout(NamedTuple):
    """One chunk as its record declares it."""

    compression: str
    declared: int  # the uncompressed size the chunk record states


class _File:
    """Bounded reads of a ROS1 file: every length is checked against what is left."""

    def __init__(self, f: BinaryIO, size: int, name: str) -> None:
        self.f, self.size, self.name = f, size, name

    def fail(self, what: str) -> BagDamagedError:
        return BagDamagedError(
            f"{self.name}: {what} at byte {self.f.tell()} of {self.size}; "
            f"the bag is damaged (rebuild it with `tomd salvage {self.name} FIXED.bag`)"
        )

    def u32(self, what: str) -> int:
        raw = self.f.read(4)
        if len(raw) < 4:
            raise self.fail(f"{what} length is cut off")
        return int.from_bytes(raw, "little")

    def take(self, n: int, what: str, limit: int | None = None) -> bytes:
        left = self.size - self.f.tell()
        if n > left or (limit is not None and n > limit):
            raise self.fail(f"{what} claims {n} bytes, only {left} are left")
        return bytes(self.f.read(n))

    def header(self, what: str, op: Op) -> dict[str, bytes]:
        raw = self.take(self.u32(what), what, MAX_RECORD_HEADER)
        fields = parse_header(raw)
        if fields is None or record_op(fields) is not op:
            raise self.fail(f"{what} is not a valid record header")
        return fields

    def uint(self, fields: dict[str, bytes], key: str, nbytes: int, what: str) -> int:
        value = field_uint(fields, key, nbytes)
        if value is None:
            raise self.fail(f"{what} has no valid {key!r} field")
        return value


class _BagHeader(NamedTuple):
    index_pos: int
    conn_count: int
    chunk_count: int
    data_start: int


def _magic(f: BinaryIO, name: str) -> None:
    """Refuse a file that is not a ROS1 bag of format 2.0, saying what it is."""
    line = f.read(len(MAGIC))
    if line == MAGIC:
        return
    if line.startswith(b"#ROSBAG V"):
        version = line[len(b"#ROSBAG V") :].split(b"\n")[0].decode("latin-1", "replace")
        raise SourceError(f"{name}: ROS bag format {version} is not supported (only 2.0)")
    raise SourceError(f"{name}: not a ROS bag (no {MAGIC.strip().decode()} line)")


def _bag_header(rf: _File) -> _BagHeader:
    bag = rf.header("bag header", Op.BAG_HEADER)
    index_pos = rf.uint(bag, "index_pos", 8, "bag header")
    conn_count = rf.uint(bag, "conn_count", 4, "bag header")
    chunk_count = rf.uint(bag, "chunk_count", 4, "bag header")
    rf.take(rf.u32("bag header padding"), "bag header padding")
    return _BagHeader(index_pos, conn_count, chunk_count, rf.f.tell())


def _index(rf: _File, head: _BagHeader) -> tuple[set[int], list[tuple[int, int]]]:
    """The connection ids and, per chunk-info record, (chunk position, connections in it)."""
    if not head.data_start <= head.index_pos <= rf.size:
        raise rf.fail(f"index position {head.index_pos} lies outside the file")
    rf.f.seek(head.index_pos)
    conn_ids: set[int] = set()
    for _ in range(head.conn_count):  # each record takes >= 8 bytes: bounded by the file
        conn = rf.header("connection record", Op.CONNECTION)
        conn_ids.add(rf.uint(conn, "conn", 4, "connection record"))
        if parse_header(rf.take(rf.u32("connection"), "connection")) is None:
            raise rf.fail("connection record data is malformed")
    infos: list[tuple[int, int]] = []
    for _ in range(head.chunk_count):
        info = rf.header("chunk info record", Op.CHUNK_INFO)
        if rf.uint(info, "ver", 4, "chunk info") != 1:
            raise rf.fail("chunk info version is not 1")
        pos = rf.uint(info, "chunk_pos", 8, "chunk info")
        count = rf.uint(info, "count", 4, "chunk info")
        if count and ("start_time" not in info or "end_time" not in info):
            raise rf.fail("chunk info has no start/end time")
        data = rf.take(rf.u32("chunk info data"), "chunk info data")
        if len(data) != 8 * count:
            raise rf.fail(f"chunk info lists {count} connections in {len(data)} bytes")
        ids = {int.from_bytes(data[i : i + 4], "little") for i in range(0, len(data), 8)}
        if not ids <= conn_ids:
            raise rf.fail("chunk info names a connection the index does not define")
        infos.append((pos, len(ids)))
    return conn_ids, infos


def _chunk(rf: _File, pos: int, head: _BagHeader) -> ChunkLayout:
    """The chunk record at ``pos``; leaves the file at its first index record."""
    if not head.data_start <= pos < head.index_pos:
        raise rf.fail(f"chunk position {pos} lies outside the data section")
    rf.f.seek(pos)
    chunk = rf.header("chunk record", Op.CHUNK)
    declared = rf.uint(chunk, "size", 4, "chunk record")
    kind = chunk.get("compression", b"").decode("latin-1")
    datasize = rf.u32("chunk data")
    if datasize > head.index_pos - rf.f.tell():
        raise rf.fail(f"chunk data claims {datasize} bytes, past the index")
    if kind not in _COMPRESSIONS:
        raise rf.fail(f"chunk compression {kind!r} is unknown")
    if declared > _ros1.chunk_limit():
        raise SourceError(
            f"{rf.name}: chunk at byte {pos} holds {declared} bytes, over the "
            f"{_ros1.MAX_MESSAGE_BYTES} byte message limit (MAX_MESSAGE_BYTES); refused "
            "rather than read into memory"
        )
    if kind == "none" and declared != datasize:
        raise rf.fail(f"uncompressed chunk declares {declared} bytes, holds {datasize}")
    rf.f.seek(datasize, os.SEEK_CUR)
    return ChunkLayout(kind, declared)


def _index_records(
    rf: _File, n: int, conn_ids: set[int], layout: list[str] | None
) -> list[str] | None:
    """Check a chunk's ``n`` index records; returns their field order (all must share it)."""
    for _ in range(n):
        hlen = rf.u32("index record")
        fields = parse_header(rf.take(hlen, "index record", _INDEX_HEADER))
        keys = list(fields) if fields is not None else None
        if (
            hlen != _INDEX_HEADER
            or fields is None
            or record_op(fields) is not Op.INDEX_DATA
            or field_uint(fields, "ver", 4) != 1
            or sorted(keys or ()) != ["conn", "count", "op", "ver"]
            or (layout is not None and keys != layout)
        ):
            raise rf.fail("index record is malformed")
        layout = keys
        if rf.uint(fields, "conn", 4, "index record") not in conn_ids:
            raise rf.fail("index record names an unknown connection")
        count = rf.uint(fields, "count", 4, "index record")
        dlen = rf.u32("index data")
        if dlen != 12 * count:
            raise rf.fail(f"index record lists {count} entries in {dlen} bytes")
        rf.take(dlen, "index data")
    return layout


def check_ros1_layout(path: Path, name: str | None = None) -> dict[int, ChunkLayout]:
    """Check every length and offset of a ROS1 bag against its file, reading no message data.

    Args:
        path: the bag.
        name: how errors name it (default: ``path``).

    Returns:
        chunk offset → :class:`ChunkLayout`, used to cap decompression at the
        declared size. Empty for a bag without chunks.

    Raises:
        SourceError: not a ROS1 bag of format 2.0, or a chunk larger than the
            message size limit allows.
        BagDamagedError: unindexed (``index_pos`` 0), or a length or offset does
            not fit the file, naming it.
    """
    name = name or str(path)
    size = path.stat().st_size
    chunks: dict[int, ChunkLayout] = {}
    with path.open("rb") as f:
        _magic(f, name)
        rf = _File(f, size, name)
        head = _bag_header(rf)
        if head.index_pos == 0:
            raise BagDamagedError(
                f"{name}: bag is not indexed (the recorder was not closed cleanly); "
                f"rebuild it with `tomd salvage {name} FIXED.bag`"
            )
        if head.chunk_count == 0:
            return chunks
        conn_ids, infos = _index(rf, head)
        order: list[str] | None = None
        for pos, n_index in infos:
            chunks[pos] = _chunk(rf, pos, head)
            order = _index_records(rf, n_index, conn_ids, order)
    return chunks
