from __future__ import annotations

import numpy as np
import pytest
from bagkit import MS, T0, make_cloud, make_events, make_image, write_bag

from tomd_datasets.errors import BagDamagedError, DecodeError, SourceError, StreamError
from tomd_datasets.sources import Stream, open_source
from tomd_datasets.sources.rosbag import BagSource
from tomd_datasets.sources.salvage import salvage_bag


def _by_stream(src):
    out = {}
    for s in src.samples():
        out.setdefault(s.stream, []).append(s)
    return out


def _check_values(got, events, exact_images=True):
    want = {}
    for t, s, v in events:
        want.setdefault(s, []).append((t, v))
    for stream, items in want.items():
        assert [s.timestamp_ns for s in got[stream]] == [t for t, _ in items], stream
    for s, (_, cloud) in zip(got[Stream.LIDAR], want[Stream.LIDAR], strict=True):
        pc = s.value()
        assert (pc.height, pc.width) == cloud.shape
        np.testing.assert_array_equal(
            pc.xyz(), np.stack([cloud["x"], cloud["y"], cloud["z"]], -1).reshape(-1, 3)
        )
        np.testing.assert_array_equal(pc.intensity(), cloud["intensity"].reshape(-1))
        np.testing.assert_array_equal(pc.points["ring"], cloud["ring"].reshape(-1))
        np.testing.assert_array_equal(pc.points["range"], cloud["range"].reshape(-1))
        assert pc.points.dtype.itemsize == 48
    for stream in (Stream.LEFT, Stream.RIGHT):
        for s, (_, img) in zip(got[stream], want[stream], strict=True):
            v = s.value()
            assert v.shape == img.shape
            assert v.dtype == np.uint8
            if exact_images:
                np.testing.assert_array_equal(v, img)
            else:
                assert np.abs(v.astype(int) - img).mean() < 6
    for s, (_, imu) in zip(got[Stream.IMU], want[Stream.IMU], strict=True):
        assert s.value() == imu
    for s, (_, fix) in zip(got[Stream.GNSS], want[Stream.GNSS], strict=True):
        assert s.value() == fix
    for s, (_, lux) in zip(got[Stream.LUX], want[Stream.LUX], strict=True):
        assert s.value() == pytest.approx(lux, rel=1e-6)
    for s, (_, tw) in zip(got[Stream.CMD_VEL], want[Stream.CMD_VEL], strict=True):
        assert s.value() == tw


def test_bag_round_trip_every_stream(bag, events):
    with BagSource([bag]) as src:
        assert {s: i.topic for s, i in src.resolved.items()}[Stream.LIDAR] == "/ouster/points"
        got = _by_stream(src)
    _check_values(got, events)


@pytest.mark.parametrize(
    ("kw", "exact"),
    [
        ({"image_encoding": "bgr8"}, True),
        ({"image_encoding": "rgb8"}, True),
        ({"image_encoding": "png"}, True),
        ({"image_encoding": "jpeg"}, False),
        ({"compression": "lz4"}, True),
        ({"lux_type": "illuminance"}, True),
        ({"lux_type": "custom"}, True),
    ],
)
def test_bag_variants(tmp_path, events, kw, exact):
    bag = write_bag(tmp_path / "v.bag", events, **kw)
    with BagSource([bag]) as src:
        got = _by_stream(src)
        if kw.get("lux_type") == "custom":
            assert src.resolved[Stream.LUX].msgtype == "yoctopuce_msgs/msg/LightSensor"
    _check_values(got, events, exact_images=exact)


def _big_events(n: int = 3):
    """Messages larger than the adapter's first read (4 KiB): their data is read on demand."""
    out = []
    for t, s, v in make_events(n):
        k = (t - T0) // (100 * MS)
        if s is Stream.LIDAR:
            v = make_cloud(k, beams=16, cols=64)  # 49 kB
        elif s in (Stream.LEFT, Stream.RIGHT):
            v = make_image(k, w=64, h=48)  # 12 kB as bgra8
        out.append((t, s, v))
    return out


@pytest.mark.parametrize(
    ("compression", "whole_chunk"), [("none", 0), ("none", 2 << 20), ("lz4", 2 << 20)]
)
def test_large_messages_read_at_their_offset_decode_after_close(
    tmp_path, monkeypatch, compression, whole_chunk
):
    """Single-message reads: the samples of a closed source still decode to the written values.

    ``whole_chunk`` 0 reads every chunk message by message from the file, with
    the data of each message over 4 KiB read only when it is decoded.
    """
    from tomd_datasets.sources import _rosbags

    monkeypatch.setattr(_rosbags, "_WHOLE_CHUNK", whole_chunk)
    events = _big_events()
    kw = {} if compression == "none" else {"compression": "lz4"}
    bag = write_bag(tmp_path / "big.bag", events, **kw)
    with BagSource([bag]) as src:
        got = _by_stream(src)
        first = got[Stream.LIDAR][0].value()  # while open
    _check_values(got, events)  # after close: read from the file again
    np.testing.assert_array_equal(first.xyz(), got[Stream.LIDAR][0].value().xyz())


def test_a_bag_cut_after_open_is_damage_when_a_message_is_read(tmp_path, monkeypatch):
    from tomd_datasets.sources import _rosbags

    monkeypatch.setattr(_rosbags, "_WHOLE_CHUNK", 0)
    bag = write_bag(tmp_path / "big.bag", _big_events())
    with BagSource([bag]) as src:
        clouds = list(src.samples([Stream.LIDAR]))
    with bag.open("r+b") as f:
        f.truncate(bag.stat().st_size // 2)
    with pytest.raises(BagDamagedError, match=r"big\.bag: the file ends inside the message"):
        clouds[-1].value()


def test_cmd_vel_without_header_uses_bag_time(bag, events):
    with BagSource([bag]) as src:
        ts = [s.timestamp_ns for s in src.samples([Stream.CMD_VEL])]
    assert ts == [t for t, s, _ in events if s is Stream.CMD_VEL]


def test_time_window_selects_by_bag_time(bag):
    with BagSource([bag]) as src:
        got = [
            s.timestamp_ns
            for s in src.samples([Stream.LIDAR], start_ns=T0 + 50 * MS, stop_ns=T0 + 150 * MS)
        ]
    assert got == [T0 + 100 * MS]


def test_mcap_and_ros2_folder(tmp_path, bag, events):
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    dst = tmp_path / "ros2"
    ts2 = get_typestore(Stores.ROS2_HUMBLE)
    with (
        AnyReader([bag]) as reader,
        Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        conns = {}
        for conn, t, raw in reader.messages():
            if conn.topic not in conns:
                conns[conn.topic] = writer.add_connection(conn.topic, conn.msgtype, typestore=ts2)
            msg = reader.deserialize(raw, conn.msgtype)
            writer.write(conns[conn.topic], t, ts2.serialize_cdr(msg, conn.msgtype))
    mcap_files = list(dst.glob("*.mcap"))
    assert mcap_files
    for path in (dst, mcap_files[0]):
        with open_source(path) as src:
            got = _by_stream(src)
        _check_values(got, events)


def test_truncated_bag_is_refused_then_salvaged(tmp_path, bag):
    data = bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(BagDamagedError, match=r"cut.bag: .*tomd salvage"):
        BagSource([cut]).open()
    fixed = tmp_path / "fixed.bag"
    report = salvage_bag(cut, fixed)
    assert report.was_indexed  # the header said indexed, but the index is gone
    assert report.lost_bytes > 0
    with BagSource([fixed]) as src:
        n = sum(1 for _ in src.samples())
        lidar = [s.value() for s in src.samples([Stream.LIDAR])]
    assert n == report.recovered_total
    assert 0 < n < 33
    np.testing.assert_array_equal(lidar[0].xyz()[:, 0], make_cloud(0)["x"].reshape(-1))


def test_unindexed_bag_is_salvaged_completely(tmp_path, events):
    from tomd_datasets.synth.writers import BagSink

    sink = BagSink(tmp_path / "crash.bag")
    sink.writer.open()
    for t, s, v in events:
        sink.write(t, s, v)
    sink.writer.write_chunk(sink.writer.chunks[-1])  # flush as a recorder would, then die
    sink.writer.abort()
    crashed = sink.partial
    with pytest.raises(BagDamagedError, match="not indexed"):
        BagSource([crashed]).open()
    fixed = tmp_path / "fixed.bag"
    report = salvage_bag(crashed, fixed)
    assert not report.was_indexed
    assert report.recovered_total == len(events)
    assert report.lost_messages == 0
    with BagSource([fixed]) as src:
        got = _by_stream(src)
    _check_values(got, events)


def test_salvage_refuses_to_overwrite(tmp_path, bag):
    from tomd_datasets.errors import ConfigError

    with pytest.raises(ConfigError, match="already exists"):
        salvage_bag(bag, bag)


def test_missing_required_topic_lists_contents(tmp_path, events):
    only_lidar = [e for e in events if e[1] is not Stream.LEFT and e[1] is not Stream.RIGHT]
    bag = write_bag(tmp_path / "nolidar.bag", only_lidar)
    with BagSource([bag]) as src:  # opening asks for no stream
        assert Stream.LEFT not in src.resolved
        assert src.resolved[Stream.LIDAR].topic == "/ouster/points"
        with pytest.raises(StreamError, match=r"nolidar.bag: no left stream found.*/ouster/points"):
            src.check_required()


def test_wrong_type_on_mapped_topic(tmp_path, events):
    from tomd_datasets.sources.records import Stream as S

    bag = write_bag(
        tmp_path / "wrong.bag",
        events,
        topics={S.LUX: "/ouster/points", S.LIDAR: "/lidar/other"},
    )
    with pytest.raises(
        StreamError, match=r"/ouster/points is mapped to lidar but has type std_msgs/msg/Float32"
    ):
        BagSource([bag]).open()


def test_corrupt_image_payload_is_a_decode_error(tmp_path):
    from tomd_datasets.synth.writers import BagSink

    path = tmp_path / "corrupt.bag"
    with BagSink(path) as sink:
        sink.write(T0, Stream.LIDAR, make_cloud(0))
        T = sink.ts.types
        hdr = sink._header(Stream.LEFT, T0)
        msg = T["sensor_msgs/msg/Image"](
            header=hdr,
            height=4,
            width=6,
            encoding="bgra8",
            is_bigendian=0,
            step=24,
            data=np.zeros(10, np.uint8),
        )
        sink.writer.write(
            sink._conn(Stream.LEFT), T0, sink.ts.serialize_ros1(msg, "sensor_msgs/msg/Image")
        )
    with BagSource([path]) as src:
        left = next(iter(src.samples([Stream.LEFT])))
        with pytest.raises(
            DecodeError,
            match=r"corrupt.bag: /zedx/zed_node/left/image_rect_color at \d+ ns: image 6x4 bgra8",
        ):
            left.value()


def test_not_a_bag(tmp_path):
    p = tmp_path / "notes.bag"
    p.write_text("hello\n")
    with pytest.raises(SourceError, match=r"notes\.bag: not a ROS bag"):
        BagSource([p]).open()


def test_image_helper_encodings():
    from types import SimpleNamespace

    from tomd_datasets.sources.rosbag import decode_image_msg

    img = make_image(3)
    mono = SimpleNamespace(
        encoding="mono8",
        height=4,
        width=6,
        step=8,
        is_bigendian=0,
        data=np.pad(img[..., 0], ((0, 0), (0, 2))).ravel(),
    )
    out = decode_image_msg(mono)
    np.testing.assert_array_equal(out[..., 1], img[..., 0])  # padded rows handled
    with pytest.raises(DecodeError, match="unsupported image encoding"):
        decode_image_msg(
            SimpleNamespace(
                encoding="yuv422", height=1, width=1, step=2, data=np.zeros(2, np.uint8)
            )
        )


def test_cloud_dtype_from_fields_not_hardcoded():
    from types import SimpleNamespace

    from tomd_datasets.sources._decoders import _decode_cloud

    # an older driver: ring as uint8, a 16-byte point with x, y, z only + ring
    pts = np.zeros(
        3,
        dtype={
            "names": ["x", "y", "z", "ring"],
            "formats": ["<f4", "<f4", "<f4", "u1"],
            "offsets": [0, 4, 8, 12],
            "itemsize": 16,
        },
    )
    pts["x"] = [1, 2, 3]
    pts["ring"] = [7, 8, 9]
    F = SimpleNamespace
    msg = SimpleNamespace(
        height=1,
        width=3,
        point_step=16,
        row_step=48,
        is_bigendian=False,
        fields=[
            F(name="x", offset=0, datatype=7, count=1),
            F(name="y", offset=4, datatype=7, count=1),
            F(name="z", offset=8, datatype=7, count=1),
            F(name="ring", offset=12, datatype=2, count=1),
        ],
        data=np.frombuffer(pts.tobytes(), np.uint8),
    )
    pc = _decode_cloud(msg)
    assert pc.points["ring"].tolist() == [7, 8, 9]
    assert pc.xyz()[:, 0].tolist() == [1, 2, 3]
    assert not pc.intensity().any()
    msg.data = msg.data[:20]
    with pytest.raises(DecodeError, match="data has 20 bytes"):
        _decode_cloud(msg)


def test_image_sizes_in_helpers():
    assert make_image(0).shape == (4, 6, 3)
