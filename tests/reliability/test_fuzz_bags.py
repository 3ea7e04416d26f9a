"""Fuzzing the bag path: BagSource, frame assembly and salvage on damaged ROS1 bags.

Inputs: a small healthy bag (every stream, uncompressed and lz4), then
truncated at a random byte, with random bytes flipped, with an absurd value
written over a random 4 bytes, and, exhaustively, with every record length
field of the file set to 2^32-1 and 2^31-1.

Contract checked on each: opening, reading every sample and decoding every
value either works or raises a :class:`SourceError` (``BagDamagedError``,
``DecodeError``...) whose message names the bag; nothing else escapes (no
``struct.error``, ``AssertionError``, lz4 ``RuntimeError``, ``MemoryError``),
no input makes the reader grow its memory by more than 256 MiB (``bounded``) or take
longer than the deadline. Frame assembly on a readable damaged bag keeps its
books: kept + dropped == LiDAR messages read. ``salvage_bag`` on the same
inputs returns a report whose recovered messages are all readable from the
output bag, or refuses a non-bag with ``SourceError``.
"""

from __future__ import annotations

import struct
from datetime import timedelta
from pathlib import Path

import pytest
from bagkit import make_events, write_bag
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tomd_datasets.errors import DecodeError, SourceError
from tomd_datasets.frames import FrameReport, assemble_frames
from tomd_datasets.sources.rosbag import BagSource
from tomd_datasets.sources.salvage import salvage_bag

FUZZ = settings(
    max_examples=30,
    deadline=timedelta(seconds=10),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


class _Bags(dict[str, bytes]):
    """The healthy bags' bytes (a short repr: hypothesis prints fixtures on failure)."""

    def __repr__(self) -> str:
        return f"<bags {sorted(self)}>"


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> _Bags:
    d = tmp_path_factory.mktemp("bags")
    ev = make_events(3)
    return _Bags(
        plain=write_bag(d / "plain.bag", ev).read_bytes(),
        lz4=write_bag(d / "lz4.bag", ev, compression="lz4").read_bytes(),
    )


def read_all(path: Path) -> FrameReport | None:
    """Open, read and decode everything; assemble frames. Returns the report if readable."""
    name = str(path)
    try:
        with BagSource([path]) as src:
            for s in src.samples():
                try:
                    s.value()
                except DecodeError as err:
                    assert name in str(err), err  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        with BagSource([path]) as src:
            report = FrameReport(name)
            frames = list(assemble_frames(src, "seq", report=report))
    except SourceError as err:
        assert name in str(err), err  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        return None
    assert report.kept == len(frames)
    assert report.kept + report.dropped_total == report.read  # the books balance
    return report


def salvage_all(path: Path, out: Path) -> None:
    try:
        rep = salvage_bag(path, out, overwrite=True)
    except SourceError as err:
        assert str(path) in str(err)  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        return
    assert rep.lost_bytes >= 0
    assert rep.lost_messages >= 0
    if rep.recovered_total:
        with BagSource([out], streams=[]) as src:
            assert sum(t.messages for t in src.topics) == rep.recovered_total


def damage(raw: bytes, mode: str, data: st.DataObject) -> bytes:
    buf = bytearray(raw)
    if mode == "truncate":
        return bytes(buf[: data.draw(st.integers(0, len(buf) - 1), label="cut")])
    if mode == "flip":
        for _ in range(data.draw(st.integers(1, 6), label="n")):
            pos = data.draw(st.integers(0, len(buf) - 1), label="pos")
            buf[pos] ^= 1 << data.draw(st.integers(0, 7), label="bit")
        return bytes(buf)
    pos = data.draw(st.integers(13, len(buf) - 4), label="pos")
    value = data.draw(st.sampled_from([0xFFFFFFFF, 0x7FFFFFFF, 0x10000000, 0, 47]), label="v")
    buf[pos : pos + 4] = struct.pack("<I", value)
    return bytes(buf)


def _damaged(tmp_path: Path, bounded, bags, kind: str, mode: str, data) -> None:
    path = tmp_path / "damaged.bag"
    path.write_bytes(damage(bags[kind.removesuffix("-ondisk")], mode, data))
    with bounded():
        read_all(path)
        salvage_all(path, tmp_path / "fixed.bag")


@pytest.fixture
def ondisk(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every uncompressed chunk read message by message from the file (as large chunks are)."""
    from tomd_datasets.sources import _rosbags

    monkeypatch.setattr(_rosbags, "_WHOLE_CHUNK", 0)


@pytest.mark.parametrize("kind", ["plain", "lz4", "plain-ondisk"])
@pytest.mark.parametrize("mode", ["truncate", "flip", "absurd"])
@FUZZ
@given(data=st.data())
def test_damaged_bag(
    tmp_path: Path, bounded, bags, kind: str, mode: str, data, request: pytest.FixtureRequest
) -> None:
    """Random damage: read_all and salvage keep the contract (module docstring)."""
    if kind.endswith("-ondisk"):
        request.getfixturevalue("ondisk")
    _damaged(tmp_path, bounded, bags, kind, mode, data)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["plain", "lz4"])
@pytest.mark.parametrize("mode", ["truncate", "flip", "absurd"])
@settings(FUZZ, max_examples=250)
@given(data=st.data())
def test_damaged_bag_long(tmp_path: Path, bounded, bags, kind: str, mode: str, data) -> None:
    """The same, with 250 inputs per kind of damage (slow: about 5 minutes on 2 cores)."""
    _damaged(tmp_path, bounded, bags, kind, mode, data)


def _length_fields(raw: bytes) -> list[int]:
    """Offsets of every record's header-length and data-length field (chunks included)."""
    out: list[int] = []

    def walk(start: int, end: int, nested: bool) -> None:
        pos = start
        while pos + 4 <= end:
            (hlen,) = struct.unpack_from("<I", raw, pos)
            (dlen,) = struct.unpack_from("<I", raw, pos + 4 + hlen)
            out.extend([pos, pos + 4 + hlen])
            data = pos + 8 + hlen
            if not nested and b"op=\x05" in raw[pos + 4 : pos + 4 + hlen]:
                walk(data, data + dlen, True)  # an uncompressed chunk's own records
            pos = data + dlen

    walk(13, len(raw), False)
    return out


@pytest.mark.parametrize("where", ["memory", "ondisk"])
def test_every_length_field_absurd(
    tmp_path: Path, bounded, bags, where: str, request: pytest.FixtureRequest
) -> None:
    """Each record length of the bag set to 2^32-1 and 2^31-1 in turn (exhaustive)."""
    if where == "ondisk":
        request.getfixturevalue("ondisk")
    raw = bags["plain"]
    fields = _length_fields(raw)
    assert len(fields) > 50  # bag header, connections, chunks, messages, index, chunk infos
    path = tmp_path / "absurd.bag"
    for pos in fields:
        for value in (0xFFFFFFFF, 0x7FFFFFFF):
            buf = bytearray(raw)
            buf[pos : pos + 4] = struct.pack("<I", value)
            path.write_bytes(bytes(buf))
            with bounded():
                read_all(path)
                salvage_all(path, tmp_path / "fixed.bag")


def test_lz4_frame_declaring_huge_content(tmp_path: Path, bounded, bags) -> None:
    """An lz4 chunk whose frame header claims 2^40 bytes is not decompressed into memory."""
    import lz4.frame

    raw = bytearray(bags["lz4"])
    start = raw.find(b"\x04\x22\x4d\x18")  # the first lz4 frame (a chunk's data)
    assert start > 0
    chunk_end = start + struct.unpack_from("<I", raw, start - 4)[0]
    bomb = lz4.frame.compress(b"\0" * (1 << 20), store_size=True)
    bomb = bytearray(bomb)
    # FLG has the content-size bit; the 8 bytes after FLG/BD are the size: claim 1 TiB
    bomb[6:14] = struct.pack("<Q", 1 << 40)
    framed = bytes(raw[:start]) + bytes(bomb[: chunk_end - start].ljust(chunk_end - start, b"\0"))
    path = tmp_path / "bomb.bag"
    path.write_bytes(framed + bytes(raw[chunk_end:]))
    with bounded():
        read_all(path)


def test_chunk_over_message_limit_refused(tmp_path: Path, bounded, bags, monkeypatch) -> None:
    """A chunk declaring more than MAX_MESSAGE_BYTES (+ slack) is refused at open, unread."""
    from tomd_datasets.sources import _ros1

    monkeypatch.setattr(_ros1, "MAX_MESSAGE_BYTES", 1024)
    monkeypatch.setattr(_ros1, "CHUNK_SLACK", 1024)
    path = tmp_path / "big.bag"
    path.write_bytes(bags["plain"])
    with bounded(), pytest.raises(SourceError, match="over the 1024 byte message limit"):
        BagSource([path]).open()
