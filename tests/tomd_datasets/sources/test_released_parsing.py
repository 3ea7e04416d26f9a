from __future__ import annotations

import numpy as np
import pytest

from tomd_datasets.errors import DecodeError, SourceNotFoundError, StreamError
from tomd_datasets.sources import Stream
from tomd_datasets.sources.released import (
    ReleasedSource,
    load_cloud_npy,
    parse_timestamp,
    read_csv_table,
)


@pytest.mark.parametrize(
    ("text", "ns"),
    [
        ("1718359200123456789", 1718359200123456789),
        ("1718359200123456", 1718359200123456000),
        ("1718359200123", 1718359200123000000),
        ("1718359200", 1718359200000000000),
        ("1718359200.123456789", 1718359200123456789),
        ("1718359200.5", 1718359200500000000),
        ("1718359200_000000001", 1718359200000000001),
        (" 1718359200.25 ", 1718359200250000000),
    ],
)
def test_parse_timestamp_units(text, ns):
    assert parse_timestamp(text) == ns


@pytest.mark.parametrize("text", ["", "abc", "12:30", "-5", "nan", "1e30"])
def test_parse_timestamp_rejects(text):
    with pytest.raises(DecodeError):
        parse_timestamp(text)


def _seq(tmp_path):
    d = tmp_path / "TOMD_06_14_24_part1"
    (d / "Pointclouds").mkdir(parents=True)
    (d / "Images" / "left").mkdir(parents=True)
    np.save(d / "Pointclouds" / "1718359200000000000.npy", np.ones((4, 4), np.float32))
    import cv2

    cv2.imwrite(
        str(d / "Images" / "left" / "1718359200001000000.png"), np.zeros((4, 6, 3), np.uint8)
    )
    for sub in ("IMU", "Lux", "Control", "GPS"):
        (d / sub).mkdir()
    return d


def test_rostopic_style_imu_csv_uses_header_stamp(tmp_path):
    d = _seq(tmp_path)
    cols = [f"field.orientation.{a}" for a in "xyzw"]
    cols += [f"field.angular_velocity.{a}" for a in "xyz"]
    cols += [f"field.linear_acceleration.{a}" for a in "xyz"]
    header = "%time,field.header.seq,field.header.stamp,field.header.frame_id," + ",".join(cols)
    rows = [
        "1718359200002000000,0,1718359200000000000,imu,0,0,0,1,0.1,0.2,0.3,0,0,9.81",
        "1718359200004500000,1,1718359200002500000,imu,0,0,0.7071068,0.7071068,0,0,0,1,2,3",
    ]
    (d / "IMU" / "imu.csv").write_text("\n".join([header, *rows]) + "\n")
    with ReleasedSource(d) as src:
        imu = [s for s in src.samples([Stream.IMU])]
    assert [s.timestamp_ns for s in imu] == [1718359200000000000, 1718359200002500000]
    first = imu[0].value()
    assert first.orientation == (0.0, 0.0, 0.0, 1.0)
    assert first.angular_velocity == (0.1, 0.2, 0.3)
    assert first.linear_acceleration == (0.0, 0.0, 9.81)
    assert imu[1].value().linear_acceleration == (1.0, 2.0, 3.0)


def test_plain_lux_csv_semicolons_and_seconds(tmp_path):
    d = _seq(tmp_path)
    (d / "Lux" / "illuminance.csv").write_text(
        "Timestamp; Lux\n1718359200.100;55.5\n1718359200.0;12\n"
    )
    with ReleasedSource(d) as src:
        lux = [(s.timestamp_ns, s.value()) for s in src.samples([Stream.LUX])]
        notes = src.notes
    assert lux == [(1718359200000000000, 12.0), (1718359200100000000, 55.5)]
    assert any("not in time order" in n for n in notes)


def test_empty_csv_names_the_file(tmp_path):
    d = _seq(tmp_path)
    (d / "Lux" / "illuminance.csv").write_text("")
    with pytest.raises(DecodeError, match=r"illuminance.csv: empty CSV"):
        ReleasedSource(d).open()


def test_csv_without_timestamp_column(tmp_path):
    d = _seq(tmp_path)
    (d / "Lux" / "illuminance.csv").write_text("lux,variance\n1,0\n")
    with pytest.raises(
        DecodeError, match=r"illuminance.csv: no timestamp column.*columns are lux, variance"
    ):
        ReleasedSource(d).open()


def test_csv_bad_cell_names_row_and_column(tmp_path):
    d = _seq(tmp_path)
    (d / "Lux" / "illuminance.csv").write_text(
        "timestamp,lux\n1718359200.0,12\n1718359200.1,bright\n"
    )
    with pytest.raises(DecodeError, match=r"row 3, column lux: 'bright' is not a number"):
        ReleasedSource(d).open()


def test_gnss_csv_without_status_is_noted(tmp_path):
    d = _seq(tmp_path)
    (d / "GPS" / "navstafix.csv").write_text("time,lat,lon,alt\n1718359200.0,54.77,-1.57,60.5\n")
    with ReleasedSource(d) as src:
        fixes = [s.value() for s in src.samples([Stream.GNSS])]
        notes = src.notes
    assert fixes[0].latitude == 54.77
    assert fixes[0].longitude == -1.57
    assert fixes[0].altitude == 60.5
    assert any("no fix status column" in n for n in notes)


def test_missing_required_stream_lists_folder(tmp_path):
    d = tmp_path / "seq"
    (d / "Pointclouds").mkdir(parents=True)
    np.save(d / "Pointclouds" / "1718359200000000000.npy", np.ones((4, 4), np.float32))
    with ReleasedSource(d) as src:
        assert list(src.resolved) == [Stream.LIDAR]
        with pytest.raises(StreamError, match=r"no left data \(looked for Images/left\)"):
            src.check_required()


def test_missing_folder(tmp_path):
    with pytest.raises(SourceNotFoundError):
        ReleasedSource(tmp_path / "nope").open()


def test_bad_image_file_name(tmp_path):
    d = _seq(tmp_path)
    (d / "Images" / "left" / "frame_0001.png").write_bytes(b"")
    with pytest.raises(DecodeError, match=r"frame_0001.png: file name is not a timestamp"):
        ReleasedSource(d).open()


def test_image_that_does_not_decode(tmp_path):
    d = _seq(tmp_path)
    bad = d / "Images" / "left" / "1718359200101000000.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    with ReleasedSource(d) as src:
        left = [s for s in src.samples([Stream.LEFT])]
    assert left[0].value().shape == (4, 6, 3)
    with pytest.raises(DecodeError, match=r"1718359200101000000.png: image does not decode"):
        left[1].value()


@pytest.mark.parametrize("shape", [(7, 3), (7, 4), (7, 5), (2, 3, 4)])
def test_cloud_npy_shapes(tmp_path, shape):
    arr = np.arange(np.prod(shape), dtype=np.float32).reshape(shape)
    p = tmp_path / "c.npy"
    np.save(p, arr)
    cloud = load_cloud_npy(p)
    flat = arr.reshape(-1, shape[-1])
    np.testing.assert_array_equal(cloud.xyz(), flat[:, :3])
    if shape[-1] >= 4:
        np.testing.assert_array_equal(cloud.intensity(), flat[:, 3])
    else:
        assert not cloud.intensity().any()
    if len(shape) == 3:
        assert (cloud.height, cloud.width) == shape[:2]


def test_cloud_npy_refuses_pickles(tmp_path):
    p = tmp_path / "c.npy"
    np.save(p, np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(DecodeError, match=r"not a readable \.npy"):
        load_cloud_npy(p)


def test_csv_header_that_is_data(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("1718359200.0,12\n")
    with pytest.raises(DecodeError, match="looks like data"):
        read_csv_table(p)


def test_discover_and_unique_names(tmp_path):
    from tomd_datasets.errors import SourceError
    from tomd_datasets.sources import check_unique_names, discover_sources

    seq = _seq(tmp_path / "TOMD")
    (tmp_path / "bags").mkdir()
    (tmp_path / "bags" / f"{seq.name}.bag").write_bytes(b"#ROSBAG V2.0\n")
    specs = discover_sources([tmp_path / "TOMD", tmp_path / "bags"])
    assert [(s.kind, s.name) for s in specs] == [("released", seq.name), ("bag", seq.name)]
    with pytest.raises(SourceError, match="share the sequence name"):
        check_unique_names(specs)
    with pytest.raises(SourceNotFoundError, match="holds no bag"):
        discover_sources([tmp_path / "bags" / ".." / "TOMD" / seq.name / "Images"])


def test_csv_window_is_half_open_on_the_sorted_stamps(tmp_path):
    # rows out of order; the window [0.1 s, 0.3 s) takes the rows stamped 0.1
    # and 0.2 s with their own values, and neither 0.0 s nor 0.3 s
    d = _seq(tmp_path)
    (d / "Lux" / "illuminance.csv").write_text(
        "timestamp,lux\n1718359200.3,4\n1718359200.1,2\n1718359200.0,1\n1718359200.2,3\n"
    )
    t0 = 1718359200000000000
    with ReleasedSource(d) as src:
        got = [
            (s.timestamp_ns - t0, s.value())
            for s in src.samples([Stream.LUX], start_ns=t0 + 100_000_000, stop_ns=t0 + 300_000_000)
        ]
        everything = [s.value() for s in src.samples([Stream.LUX])]
    assert got == [(100_000_000, 2.0), (200_000_000, 3.0)]
    assert everything == [1.0, 2.0, 3.0, 4.0]
