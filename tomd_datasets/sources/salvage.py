"""Rebuild a readable ROS1 bag from a truncated or unindexed one.

A recorder that crashes (power loss on the robot, a full disk, SIGKILL) leaves a
bag whose header says ``index_pos = 0`` or whose index is cut off; rosbags
refuses both and has no reindex. This module walks the file's records in order
(ROS bag format 2.0: ``header_len, header, data_len, data``), keeps every
complete message record, inside chunks (uncompressed, lz4 or bz2, decompressing
as far as a cut-off chunk allows) and outside them, and writes them into a new,
indexed bag. It streams: one chunk in memory at a time.

What cannot be recovered is counted, never dropped silently: the partial record
at the cut, messages whose connection record was lost, undecodable chunks, and
the bytes past the last complete record.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from tomd_datasets.errors import BagDamagedError, ConfigError, SourceError, SourceNotFoundError
from tomd_datasets.sources._ros1 import (
    MAGIC,
    MAX_RECORD_HEADER,
    Op,
    chunk_limit,
    decompress_bounded,
    field_time,
    field_uint,
    parse_header,
    record_op,
)
from tomd_datasets.sources._rosbags import Writer, WriterError, definition_matches
from tomd_datasets.sources.topicmap import normalize_msgtype

__all__ = ["SalvageReport", "salvage_bag"]

_MAX_DATA = 1 << 30  # no chunk or message of a real bag is a GiB
# Malformed fields of one record (a flipped byte, a cut value): that record is lost
# and counted, the walk goes on with the next one.
_RECORD_ERRORS = (KeyError, IndexError, ValueError, struct.error, BagDamagedError)


@dataclass
class SalvageReport:
    """What ``salvage_bag`` kept and lost.

    Attributes:
        source: the damaged bag.
        output: the rebuilt bag.
        was_indexed: the source's header pointed at an index.
        recovered: messages written, per topic.
        lost_messages: message records that were cut off or whose connection is unknown.
        lost_chunks: chunks that could not be decompressed at all.
        lost_bytes: bytes after the last complete record (the cut-off tail).
        size: the source's size in bytes.
    """

    source: str
    output: str
    was_indexed: bool = False
    recovered: dict[str, int] = field(default_factory=dict)
    lost_messages: int = 0
    lost_chunks: int = 0
    lost_bytes: int = 0
    size: int = 0

    @property
    def recovered_total(self) -> int:
        return sum(self.recovered.values())

    def summary(self) -> str:
        topics = ", ".join(f"{t}: {n}" for t, n in sorted(self.recovered.items()))
        return (
            f"{self.source}: recovered {self.recovered_total} messages ({topics or 'none'}); "
            f"lost {self.lost_messages} partial or orphaned messages, {self.lost_chunks} "
            f"unreadable chunks, {self.lost_bytes} trailing bytes; wrote {self.output}"
        )


class _Cut(Exception):
    """The data ended inside a record."""


def _fields(buf: bytes, where: str) -> dict[str, bytes]:
    out = parse_header(buf)
    if out is None:
        raise BagDamagedError(f"{where}: record header fields are malformed")
    return out


def _records(data: bytes, where: str) -> Iterator[tuple[dict[str, bytes] | None, bytes]]:
    """Records of an in-memory buffer (a chunk); raises _Cut at a partial record.

    A record whose header fields are malformed but whose lengths fit is yielded
    with ``None`` as its header, so that it is counted as lost and skipped.
    """
    pos = 0
    n = len(data)
    while pos < n:
        if pos + 4 > n:
            raise _Cut
        (hlen,) = struct.unpack_from("<I", data, pos)
        if hlen > MAX_RECORD_HEADER:
            raise BagDamagedError(f"{where}: absurd record header length {hlen}")
        if pos + 4 + hlen + 4 > n:
            raise _Cut
        hdr: dict[str, bytes] | None
        try:
            hdr = _fields(data[pos + 4 : pos + 4 + hlen], where)
        except BagDamagedError:
            hdr = None
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        start = pos + 8 + hlen
        if dlen > _MAX_DATA or start + dlen > n:
            raise _Cut
        yield hdr, data[start : start + dlen]
        pos = start + dlen


def _read_exact(f: BinaryIO, n: int, size: int) -> bytes:
    """``n`` bytes, or _Cut; never asks for more than the ``size``-byte file has left."""
    if n > size - f.tell():
        raise _Cut
    b = f.read(n)
    if len(b) < n:
        raise _Cut
    return b


def _decompress_partial(kind: str, data: bytes, where: str, limit: int) -> tuple[bytes, bool]:
    """(decompressed bytes, complete?) — as much as the data allows, at most ``limit`` bytes."""
    if kind == "none":
        return data, True
    if kind not in ("lz4", "bz2"):
        raise BagDamagedError(f"{where}: unknown chunk compression {kind!r}")
    try:
        out, complete, over = decompress_bounded(kind, data, limit)
    except (RuntimeError, OSError, EOFError):
        return b"", False
    return out[:limit], complete and not over


def _definition_ok(info: dict[str, bytes]) -> bool:
    """True when a connection's message definition parses and matches its md5sum.

    A flipped byte in a definition copied as is would make every reader refuse
    the rebuilt bag ("could not parse", "hash mismatch"); such a connection is
    dropped and its messages are counted as orphaned.
    """
    try:
        msgtype = normalize_msgtype(info["type"].decode())
        msgdef, md5sum = info["message_definition"].decode(), info["md5sum"].decode()
    except (KeyError, UnicodeDecodeError):
        return False
    return definition_matches(msgtype, msgdef, md5sum)


def _conn_id(hdr: dict[str, bytes]) -> int:
    cid = field_uint(hdr, "conn", 4)
    if cid is None:
        raise KeyError("conn")
    return cid


class _Rebuild:
    """The output bag and the books of one salvage: connections seen, messages copied."""

    def __init__(self, src: Path, writer: Writer, report: SalvageReport) -> None:
        self.src, self.writer, self.report = src, writer, report
        self.conns: dict[int, dict[str, bytes]] = {}
        self.out_conns: dict[int, object] = {}
        self.by_key: dict[tuple[object, ...], object] = {}

    def dispatch(self, hdr: dict[str, bytes] | None, data: bytes) -> None:
        """One record outside the bag header: a connection, a message, or ignored."""
        op = record_op(hdr)
        try:
            if hdr is None:
                raise KeyError("op")
            if op is Op.CONNECTION:
                self._connection(hdr, data)
            elif op is Op.MSG_DATA:
                self._message(hdr, data)
        except (*_RECORD_ERRORS, WriterError):
            if op is not Op.CONNECTION:
                self.report.lost_messages += 1  # a lost connection shows as orphaned messages

    def _connection(self, hdr: dict[str, bytes], data: bytes) -> None:
        cid = _conn_id(hdr)
        if cid in self.conns:
            return
        info = _fields(data, str(self.src))
        info.setdefault("topic", hdr.get("topic", b""))
        if not _definition_ok(info):
            return  # a damaged definition would make the rebuilt bag unreadable
        self.conns[cid] = info

    def _message(self, hdr: dict[str, bytes], data: bytes) -> None:
        cid = _conn_id(hdr)
        info = self.conns.get(cid)
        if info is None:
            self.report.lost_messages += 1
            return
        conn = self.out_conns.get(cid)
        if conn is None:
            conn = self.out_conns[cid] = self._out_connection(info)
        stamp = field_time(hdr, "time")
        if stamp is None:
            raise KeyError("time")
        self.writer.write(conn, stamp, data)  # type: ignore[arg-type]
        topic = info["topic"].decode()
        self.report.recovered[topic] = self.report.recovered.get(topic, 0) + 1

    def _out_connection(self, info: dict[str, bytes]) -> object:
        latching = info.get("latching")
        key = (
            info["topic"].decode(),
            normalize_msgtype(info["type"].decode()),
            info.get("message_definition", b"").decode(),
            info["md5sum"].decode(),
            info["callerid"].decode() if "callerid" in info else None,
            int(latching.decode() or 0) if latching is not None else None,
        )
        if "/msg/" not in str(key[1]):  # a damaged type name the writer cannot store
            raise ValueError(f"message type {key[1]!r} is not PACKAGE/NAME")
        # two damaged connection records may describe one connection: the writer
        # takes each only once
        conn = self.by_key.get(key)
        if conn is None:
            conn = self.writer.add_connection(
                key[0], key[1], msgdef=key[2], md5sum=key[3], callerid=key[4], latching=key[5]
            )
            self.by_key[key] = conn
        return conn

    def chunk(self, f: BinaryIO, hdr: dict[str, bytes], dlen: int) -> None:
        """The records of a chunk, as far as its data and decompression reach; _Cut if cut off."""
        size = self.report.size
        data = f.read(min(dlen, _MAX_DATA, size - f.tell()))
        kind = hdr.get("compression", b"none").decode("latin-1")
        plain, complete = _decompress_partial(kind, data, str(self.src), chunk_limit())
        if not plain and not complete:
            self.report.lost_chunks += 1
        try:
            for rh, rd in _records(plain, str(self.src)):
                self.dispatch(rh, rd)
        except _Cut:
            self.report.lost_messages += 1
        if len(data) < dlen:
            raise _Cut

    def walk(self, f: BinaryIO, progress: Callable[[int], None] | None) -> int:
        """Every record after the magic line; returns the offset after the last complete one."""
        size = self.report.size
        pos = len(MAGIC)
        while True:
            if progress is not None:
                progress(pos)
            try:
                raw = f.read(4)
                if not raw:
                    break
                if len(raw) < 4:
                    raise _Cut
                (hlen,) = struct.unpack("<I", raw)
                if hlen > MAX_RECORD_HEADER:
                    break  # garbage: everything from here is counted as lost
                hdr = _fields(_read_exact(f, hlen, size), str(self.src))
                (dlen,) = struct.unpack("<I", _read_exact(f, 4, size))
                op = record_op(hdr)
                if op is Op.BAG_HEADER:
                    index_pos = hdr.get("index_pos", b"")
                    self.report.was_indexed = len(index_pos) == 8 and any(index_pos)
                    _read_exact(f, dlen, size)
                elif op is Op.CHUNK:
                    self.chunk(f, hdr, dlen)
                elif dlen > _MAX_DATA:
                    break
                else:
                    self.dispatch(hdr, _read_exact(f, dlen, size))
                pos = f.tell()
            except (_Cut, BagDamagedError):
                break
        return pos


def _check_paths(src: Path, dst: Path, overwrite: bool) -> None:
    if not src.is_file():
        raise SourceNotFoundError(f"{src}: no such bag")
    if dst.exists() and not overwrite:
        raise ConfigError(f"{dst} already exists; pass --overwrite to replace it")
    if dst.resolve() == src.resolve():
        raise ConfigError(f"{dst}: output must differ from the damaged input")


def salvage_bag(
    src: str | Path,
    dst: str | Path,
    *,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> SalvageReport:
    """Copy every complete message of ``src`` into a new indexed bag at ``dst``.

    Args:
        src: a ROS1 bag, typically truncated or unindexed (a healthy bag works too).
        dst: the bag to write; refused if it exists unless ``overwrite``.
        progress: called with the source byte offset reached, for a progress bar.

    Raises:
        SourceNotFoundError: ``src`` does not exist.
        SourceError: ``src`` is not a ROS1 bag (bad magic).
        ConfigError: ``dst`` exists and ``overwrite`` is off, or equals ``src``.
    """
    src, dst = Path(src), Path(dst)
    _check_paths(src, dst, overwrite)
    report = SalvageReport(str(src), str(dst), size=src.stat().st_size)
    partial = dst.with_name(dst.name + ".partial")
    partial.unlink(missing_ok=True)
    writer = Writer(partial)
    writer.open()
    ok = False
    try:
        with src.open("rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise SourceError(f"{src}: not a ROS1 bag (format 2.0 magic missing)")
            report.lost_bytes = report.size - _Rebuild(src, writer, report).walk(f, progress)
        writer.close()
        ok = True
    finally:
        if not ok:
            writer.abort()
            partial.unlink(missing_ok=True)
    os.replace(partial, dst)
    return report
