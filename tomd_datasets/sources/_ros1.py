"""The ROS1 bag 2.0 record format, as far as this package reads it itself.

A bag is the magic line, then records ``header_len (u32), header, data_len (u32),
data``; a header is fields ``field_len (u32), name=value``; every header has an
``op`` field (one byte) saying what the record is. The reader's layout check
(:mod:`~tomd_datasets.sources.rosbag`) and salvage
(:mod:`~tomd_datasets.sources.salvage`) both parse records through here.
See http://wiki.ros.org/Bags/Format/2.0.
"""

from __future__ import annotations

import struct
from enum import IntEnum
from pathlib import Path

__all__ = [
    "MAGIC",
    "MAX_RECORD_HEADER",
    "Op",
    "field_time",
    "field_uint",
    "is_ros1_bag",
    "parse_header",
    "record_op",
]

MAGIC = b"#ROSBAG V2.0\n"
#: A record header is a few hundred bytes (a connection record's data ~10 kB).
MAX_RECORD_HEADER = 1 << 20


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
