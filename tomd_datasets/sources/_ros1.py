"""The ROS1 bag 2.0 record format, as far as this package reads it itself.

A bag is the magic line, then records ``header_len (u32), header, data_len (u32),
data``; a header is fields ``field_len (u32), name=value``; every header has an
``op`` field (one byte) saying what the record is. The layout guard
(:mod:`~tomd_datasets.sources._ros1_guard`), the reader adapter
(:mod:`~tomd_datasets.sources._rosbags`) and salvage
(:mod:`~tomd_datasets.sources.salvage`) all parse records through here, and take
their size limits from here. See http://wiki.ros.org/Bags/Format/2.0.
"""

from __future__ import annotations

import bz2
import struct
from enum import IntEnum
from pathlib import Path
from typing import Any

import lz4.frame

__all__ = [
    "CHUNK_SLACK",
    "MAGIC",
    "MAX_MESSAGE_BYTES",
    "MAX_RECORD_HEADER",
    "Op",
    "chunk_limit",
    "decompress_bounded",
    "field_time",
    "field_uint",
    "is_ros1_bag",
    "parse_header",
    "record_op",
]

MAGIC = b"#ROSBAG V2.0\n"
#: A record header is a few hundred bytes (a connection record's data ~10 kB).
MAX_RECORD_HEADER = 1 << 20

#: Largest message accepted (a raw 1920×1200 bgra8 image is 9.2 MB, a 128×2048
#: cloud 12.6 MB). Larger ones are refused rather than decoded.
MAX_MESSAGE_BYTES = 256 << 20

#: Slack over :data:`MAX_MESSAGE_BYTES` for one chunk: a writer closes a chunk once
#: it passes its threshold (rosbag: 768 KiB, rosbags: 1 MiB), so a chunk holds at
#: most the threshold plus one message.
CHUNK_SLACK = 16 << 20


def chunk_limit() -> int:
    """The most bytes one chunk may hold (read at call time: tests lower the limits)."""
    return MAX_MESSAGE_BYTES + CHUNK_SLACK


class Op(IntEnum):
    """The ``op`` code of a record."""

    MSG_DATA = 2
    BAG_HEADER = 3
    INDEX_DATA = 4
    CHUNK = 5
    CHUNK_INFO = 6
    CONNECTION = 7


def parse_header(raw: bytes) -> dict[str, bytes] | None:
    """The ``name=value`` fields of a record header; None when its framing is malformed.

    A field cut off, one longer than the header, or one without ``=`` is malformed.
    Names are latin-1 (the format says ASCII); a repeated name keeps the last value.
    """
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(raw):
        if pos + 4 > len(raw):
            return None
        (n,) = struct.unpack_from("<I", raw, pos)
        pos += 4
        if n > len(raw) - pos:
            return None
        key, sep, value = raw[pos : pos + n].partition(b"=")
        if not sep:
            return None
        out[key.decode("latin-1")] = value
        pos += n
    return out


def record_op(fields: dict[str, bytes] | None) -> Op | None:
    """The record's op code; None when the header has none or one no record type has."""
    op = (fields or {}).get("op", b"")
    if len(op) != 1:
        return None
    try:
        return Op(op[0])
    except ValueError:
        return None


def field_uint(fields: dict[str, bytes], key: str, nbytes: int) -> int | None:
    """A little-endian unsigned field of ``nbytes`` bytes; None when absent or of another size."""
    value = fields.get(key)
    if value is None or len(value) != nbytes:
        return None
    return int.from_bytes(value, "little")


def field_time(fields: dict[str, bytes], key: str) -> int | None:
    """A ``time`` field (u32 seconds, u32 nanoseconds) in ns; None when absent or malformed."""
    value = fields.get(key)
    if value is None or len(value) != 8:
        return None
    sec, nsec = struct.unpack("<II", value)
    return int(sec) * 1_000_000_000 + int(nsec)


def is_ros1_bag(path: Path) -> bool:
    """True when ``path`` starts with the ROS1 bag 2.0 magic line."""
    try:
        with path.open("rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def decompress_bounded(kind: str, data: bytes, limit: int) -> tuple[bytes, bool, bool]:
    """Decompress an lz4 frame or bz2 stream, 1 MiB at a time, never past ``limit`` bytes.

    Both libraries allocate ``max_length`` up front, and an lz4 frame may declare
    any content size: asking for the whole output at once would let the input
    decide the allocation. Here it is the output actually produced, capped.

    Returns:
        (output, complete: the stream ended, over: it would exceed ``limit``).

    Raises:
        RuntimeError (lz4), OSError or EOFError (bz2): the data does not decompress.
    """
    step = 1 << 20
    d: Any = lz4.frame.LZ4FrameDecompressor() if kind == "lz4" else bz2.BZ2Decompressor()
    parts = [d.decompress(data, max_length=step)]
    size = len(parts[0])
    while not d.eof and not d.needs_input and size <= limit:
        part = d.decompress(b"", max_length=step)
        if not part:
            break
        parts.append(part)
        size += len(part)
    return b"".join(parts)[: limit + 1], bool(d.eof), size > limit
