"""Only faults in the data become drops or BagDamagedError; bugs keep their own type."""

from __future__ import annotations

import numpy as np
import pytest
from bagkit import MS, T0, make_cloud, make_events, write_bag

from tomd_datasets.cli import main
from tomd_datasets.errors import BagDamagedError, DecodeError, DependencyError
from tomd_datasets.frames import assemble_frames
from tomd_datasets.sources import Stream, _decoders, _rosbags
from tomd_datasets.sources.rosbag import BagSource

LEFT_TOPIC = "/zedx/zed_node/left/image_rect_color"


@pytest.mark.parametrize("exc", [TypeError, AttributeError])
def test_a_decoder_bug_is_not_a_decode_error(bag, monkeypatch, exc):
    def broken(msg):
        raise exc("decoder bug")

    monkeypatch.setattr(_decoders, "_decode_cloud", broken)
    with BagSource([bag]) as src:
        cloud = next(iter(src.samples([Stream.LIDAR])))
        with pytest.raises(exc, match="decoder bug"):
            cloud.value()
        with pytest.raises(exc, match="decoder bug"):  # and frame assembly does not count it
            list(assemble_frames(src, "seq"))


@pytest.mark.parametrize("exc", [AssertionError, RuntimeError, KeyError])
def test_a_reader_bug_is_not_a_damaged_bag(bag, monkeypatch, exc):
    def broken(self, *args, **kwargs):
        raise exc("reader bug")
        yield  # a generator, as the real one

    monkeypatch.setattr(_rosbags.Ros1Reader, "entries", broken)
    with BagSource([bag]) as src, pytest.raises(exc, match="reader bug"):
        list(src.samples())


def test_a_record_that_disagrees_with_the_index_is_damage(tmp_path):
    raw = bytearray(write_bag(tmp_path / "ok.bag", make_events(3)).read_bytes())
    field = b"\x0d\x00\x00\x00time="  # a message record's time (13 bytes: name, u32, u32)
    pos = raw.index(field) + len(field)
    raw[pos : pos + 4] = (int.from_bytes(raw[pos : pos + 4], "little") + 7).to_bytes(4, "little")
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(raw))
    with (
        BagSource([bad]) as src,
        pytest.raises(
            BagDamagedError,
            match=r"bad.bag: a message record disagrees with the bag's index \(record time differs",
        ),
    ):
        list(src.samples())


def _garbage_image_bag(path):
    from tomd_datasets.synth.writers import BagSink

    with BagSink(path) as sink:
        T = sink.ts.types
        for k in range(40):
            t = T0 + k * 100 * MS
            sink.write(t, Stream.LIDAR, make_cloud(k))
            msg = T["sensor_msgs/msg/Image"](
                header=sink._header(Stream.LEFT, t + MS),
                height=4,
                width=6,
                encoding="bgra8",
                is_bigendian=0,
                step=24,
                data=np.zeros(10, np.uint8),  # 10 bytes where 96 belong
            )
            sink.writer.write(
                sink._conn(Stream.LEFT),
                t + MS,
                sink.ts.serialize_ros1(msg, "sensor_msgs/msg/Image"),
            )
    return path


def test_a_stream_of_garbage_is_one_error_naming_the_topic(tmp_path):
    bag = _garbage_image_bag(tmp_path / "garbage.bag")
    pattern = (
        rf"garbage.bag: no left message decodes \(40 tried, none worked\); the first: "
        rf".*garbage.bag: {LEFT_TOPIC} at {T0 + MS} ns: image 6x4 bgra8 with step 24 does not "
        r"fit 10 bytes"
    )
    with BagSource([bag]) as src, pytest.raises(DecodeError, match=pattern):
        list(assemble_frames(src, "seq"))


def test_convert_reports_a_garbage_stream_once(tmp_path, capsys):
    """Convert reads the first image for its size: one line naming the topic and the cause."""
    bag = _garbage_image_bag(tmp_path / "garbage.bag")
    code = main(["convert", str(bag), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert f"garbage.bag: {LEFT_TOPIC} at {T0 + MS} ns: image 6x4 bgra8" in err


def test_lz4_chunks_are_read_with_a_bounded_decompressor(tmp_path):
    bag = write_bag(tmp_path / "lz4.bag", make_events(3), compression="lz4")
    reader = _rosbags.Ros1Reader(bag)
    reader.open()
    try:
        assert reader.chunks
        assert all(
            c.decompressor.__qualname__.startswith("_bounded.") for c in reader.chunks.values()
        )
        assert {lay.compression for lay in reader.layout.values()} == {"lz4"}
    finally:
        reader.close()


def test_a_release_that_bypasses_read_chunk_is_a_dependency_error(tmp_path, monkeypatch):
    """Chunks read without the override would be decompressed unbounded: refused."""
    bag = write_bag(tmp_path / "lz4.bag", make_events(3), compression="lz4")
    monkeypatch.setattr(_rosbags.Ros1Reader, "read_chunk", _rosbags._Reader1.read_chunk)
    with pytest.raises(DependencyError, match="did not read each chunk through read_chunk"):
        BagSource([bag]).open()


def test_an_unsupported_rosbags_release_is_a_dependency_error(bag, monkeypatch):
    _rosbags.check_version.cache_clear()
    monkeypatch.setattr(_rosbags, "SUPPORTED", ((0, 12, 0), (0, 13, 0)))
    try:
        with pytest.raises(DependencyError, match=r"rosbags 0\.11\.\d+ is not a release"):
            BagSource([bag]).open()
    finally:
        _rosbags.check_version.cache_clear()
