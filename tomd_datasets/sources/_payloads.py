"""Message payloads of a bag: bytes in memory, or read from the file when asked.

Part of the rosbags adapter (:mod:`~tomd_datasets.sources._rosbags`), which is
the only module that builds these: :class:`BagFile` is a bag opened for
payload reads, :class:`Span` the data of one chunk (decompressed in memory,
or on disk), :class:`Payload` one message's serialised bytes. They know
nothing of rosbags itself; the adapter's reader places them.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import BinaryIO

from tomd_datasets.errors import BagDamagedError

__all__ = ["STAMP_BYTES", "BagFile", "Payload", "Span"]

#: Bytes of a message's data that are always at hand: a header stamp lies within them.
STAMP_BYTES = 16


class BagFile:
    """A bag file for payload reads: open while its reader is, reopened for a late read."""

    def __init__(self, path: Path, name: str) -> None:
        self.path, self.name = path.resolve(), name
        self._f: BinaryIO | None = None
        self._lock = threading.Lock()

    def open(self) -> None:
        self._f = self.path.open("rb", buffering=0)

    def close(self) -> None:
        with self._lock:
            f, self._f = self._f, None
        if f is not None:
            f.close()

    def read(self, offset: int, n: int) -> bytes:
        """``n`` bytes at ``offset``, or BagDamagedError when the file no longer holds them."""
        try:
            with self._lock:
                if self._f is not None:
                    return self._read(self._f, offset, n)
            with self.path.open("rb", buffering=0) as f:  # its reader closed: a late decode
                return self._read(f, offset, n)
        except OSError as err:
            raise BagDamagedError(f"{self.name}: cannot read byte {offset} ({err})") from err

    def _read(self, f: BinaryIO, offset: int, n: int) -> bytes:
        f.seek(offset)
        data = f.read(n)
        while len(data) < n:  # a short read: rare on a regular file
            more = f.read(n - len(data))
            if not more:
                raise BagDamagedError(
                    f"{self.name}: the file ends inside the message at byte {offset} "
                    "(changed since it was opened?)"
                )
            data += more
        return data


class Payload:
    """One message's serialised bytes: size and first bytes at hand, the rest read on demand.

    ``head`` holds at least ``min(size, 16)`` bytes (a header stamp is within
    them); :meth:`read` returns all ``size`` bytes, reading them from the bag
    if they are not held (a large message of an uncompressed chunk).
    """

    __slots__ = ("_data", "_file", "_offset", "head", "size")

    def __init__(
        self, size: int, head: bytes, data: bytes | None, file: BagFile | None, offset: int
    ) -> None:
        self.size, self.head = size, head
        self._data, self._file, self._offset = data, file, offset

    @staticmethod
    def of(data: bytes) -> Payload:
        """A payload held in memory."""
        return Payload(len(data), data[:STAMP_BYTES], data, None, 0)

    def read(self) -> bytes:
        if self._data is not None:
            return self._data
        assert self._file is not None
        return self._file.read(self._offset, self.size)


class Span:
    """The data of one chunk: bytes in memory (a decompressed chunk) or on disk."""

    def __init__(self, size: int, buf: bytes | None, file: BagFile, base: int) -> None:
        self.size, self.buf, self.file, self.base = size, buf, file, base

    def read(self, pos: int, n: int) -> bytes:
        n = min(n, self.size - pos)
        if self.buf is not None:
            return self.buf[pos : pos + n]
        return self.file.read(self.base + pos, n)

    def payload(self, pos: int, size: int, have: bytes) -> Payload:
        """The ``size`` data bytes at ``pos``, of which ``have`` are already read."""
        if len(have) >= size:
            return Payload.of(have[:size])
        if self.buf is not None:
            return Payload.of(self.buf[pos : pos + size])
        if len(have) < STAMP_BYTES:
            have = self.read(pos, STAMP_BYTES)
        return Payload(size, have[:STAMP_BYTES], None, self.file, self.base + pos)
