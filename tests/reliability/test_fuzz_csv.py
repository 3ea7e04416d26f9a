"""Fuzzing the released layout's readers: CSVs, timestamps and ``.npy`` clouds.

Each CSV stream (IMU, GNSS, lux, cmd_vel) is fuzzed through the public
boundary, :class:`ReleasedSource`, on a minimal sequence folder: opening it
either succeeds with rows whose values are finite where they must be, or raises
:class:`DecodeError` naming the CSV file. ``parse_timestamp`` returns an int64
nanosecond count or raises ``DecodeError``. ``load_cloud_npy`` on damaged files
(random bytes, flipped header bytes, a header declaring 10^12 floats) raises
``DecodeError`` naming the file, without allocating what the header declares.
"""

from __future__ import annotations

import io
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tomd_datasets.errors import DecodeError, TomdError
from tomd_datasets.sources import Stream
from tomd_datasets.sources.records import BadRows
from tomd_datasets.sources.released import ReleasedSource, load_cloud_npy, parse_timestamp

FUZZ = settings(
    max_examples=200,
    deadline=timedelta(seconds=5),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
T0 = 1_718_359_200_000_000_000
CSV_PATHS = {
    Stream.IMU: "IMU/imu.csv",
    Stream.GNSS: "GPS/navstafix.csv",
    Stream.LUX: "Lux/illuminance.csv",
    Stream.CMD_VEL: "Control/cmd_vel.csv",
}
HEADERS = {
    Stream.IMU: "timestamp,orientation.x,orientation.y,orientation.z,orientation.w,"
    "angular_velocity.x,angular_velocity.y,angular_velocity.z,"
    "linear_acceleration.x,linear_acceleration.y,linear_acceleration.z",
    Stream.GNSS: "%time,field.header.stamp,field.status.status,field.latitude,"
    "field.longitude,field.altitude,field.position_covariance_type",
    Stream.LUX: "timestamp,lux",
    Stream.CMD_VEL: "secs,nsecs,linear.x,linear.y,linear.z,angular.x,angular.y,angular.z",
}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A released sequence with one cloud and one left image (the required streams)."""
    root = tmp_path_factory.mktemp("released") / "TOMD_06_14_24_part1"
    (root / "Pointclouds").mkdir(parents=True)
    (root / "Images" / "left").mkdir(parents=True)
    np.save(root / "Pointclouds" / f"{T0}.npy", np.ones((8, 4), np.float32))
    cv2.imwrite(str(root / "Images" / "left" / f"{T0}.png"), np.zeros((4, 6, 3), np.uint8))
    return root


_CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**22), 10**22).map(str),
    st.sampled_from(["", " ", '"', '""', "nan", "-inf", "1e400", "1718359200.5", "\x00", "é"]),
    st.text(max_size=6),
)


@st.composite
def csv_text(draw: st.DrawFn, stream: Stream) -> str:
    header = HEADERS[stream]
    if draw(st.booleans()):  # damage the header too, sometimes
        cols = header.split(",")
        cols = draw(st.permutations(cols))[: draw(st.integers(0, len(cols)))]
        header = ",".join(cols)
    sep = draw(st.sampled_from([",", ";", "\t", " "]))
    header = header.replace(",", sep)
    n_cols = header.count(sep) + 1
    rows = draw(st.lists(st.lists(_CELL, min_size=0, max_size=n_cols + 1), max_size=6))
    end = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return end.join([header, *(sep.join(r) for r in rows)])


def _open(sequence: Path, stream: Stream, payload: bytes, bad_rows: BadRows = "error") -> None:
    path = sequence / CSV_PATHS[stream]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(payload)
    streams = [Stream.LIDAR, Stream.LEFT, stream]
    try:
        with ReleasedSource(sequence, streams=streams, bad_rows=bad_rows) as src:
            samples = [s for s in src.samples([stream])]
            for rel, (n, cause) in src.skipped_rows.items():
                assert rel == CSV_PATHS[stream]
                assert n > 0
                assert str(path) in cause, cause
            for s in samples:
                assert -(2**63) <= s.timestamp_ns < 2**63
                value = s.value()
                if stream is Stream.LUX:
                    assert np.isfinite(value)
                    assert value >= 0
    except DecodeError as err:
        assert str(path) in str(err), err  # noqa: PT017 - the outcome, not a raises block: success is allowed too
    finally:
        path.unlink()


@pytest.mark.parametrize("stream", list(CSV_PATHS), ids=str)
@FUZZ
@given(data=st.data())
def test_csv_text(sequence: Path, bounded, stream: Stream, data: st.DataObject) -> None:
    """Plausible CSVs with bad cells, missing columns and odd separators."""
    text = data.draw(csv_text(stream))
    with bounded():
        _open(sequence, stream, text.encode("utf-8"))


@pytest.mark.parametrize("stream", list(CSV_PATHS), ids=str)
@settings(FUZZ, max_examples=50)
@given(data=st.data())
def test_csv_text_skipping_bad_rows(
    sequence: Path, bounded, stream: Stream, data: st.DataObject
) -> None:
    """The same CSVs with ``bad_rows="skip"``: the rows kept are sound (finite, in range),
    those left out are counted with a cause naming the file; a bad header still refuses."""
    text = data.draw(csv_text(stream))
    with bounded():
        _open(sequence, stream, text.encode("utf-8"), "skip")


@FUZZ
@given(raw=st.binary(max_size=400), stream=st.sampled_from(list(CSV_PATHS)))
def test_csv_bytes(sequence: Path, raw: bytes, stream: Stream) -> None:
    """Arbitrary bytes (NULs, invalid UTF-8) in any CSV slot."""
    _open(sequence, stream, raw)


@pytest.mark.parametrize(
    ("stream", "text"),
    [
        (Stream.LUX, '" "\n'),  # a header row that csv reads as blank: was IndexError
        (Stream.LUX, "timestamp,lux\n\x00,1\n"),  # NUL: was csv.Error
        (Stream.LUX, "timestamp,lux\n99999999999999999999,1\n"),  # past int64: OverflowError
        (Stream.LUX, "timestamp,lux\n1718359200,-5\n"),  # negative lux: crashed convert later
        (Stream.GNSS, "timestamp,status,latitude,longitude,altitude\n1718359200,nan,1,2,3\n"),
        (Stream.GNSS, "timestamp,status,latitude,longitude,altitude\n1718359200,300,1,2,3\n"),
        (Stream.CMD_VEL, HEADERS[Stream.CMD_VEL] + "\ninf,0,0,0,0,0,0,0\n"),
    ],
    ids=[
        "blank-header",
        "nul",
        "int64-overflow",
        "negative-lux",
        "nan-status",
        "int8-status",
        "inf-secs",
    ],
)
def test_csv_regressions(sequence: Path, stream: Stream, text: str) -> None:
    """Inputs that escaped as IndexError, csv.Error, OverflowError or ValueError."""
    path = sequence / CSV_PATHS[stream]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    try:
        src = ReleasedSource(sequence, streams=[Stream.LIDAR, Stream.LEFT, stream])
        with pytest.raises(DecodeError, match=str(path)):
            src.open()
    finally:
        path.unlink()


@settings(max_examples=300, deadline=timedelta(seconds=2), derandomize=True, database=None)
@given(st.one_of(st.text(max_size=30), st.integers(0, 10**21).map(str)))
def test_parse_timestamp(text: str) -> None:
    """An int64 ns count or DecodeError, for any text; integers keep their unit rule."""
    try:
        t = parse_timestamp(text)
    except DecodeError:
        return
    assert isinstance(t, int)
    assert 0 <= t < 2**63


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.integers(10**17, 2**63 - 1))
def test_parse_timestamp_ns_exact(t: int) -> None:
    """Nanosecond integers read back exactly, as do their exact decimal-seconds forms."""
    assert parse_timestamp(str(t)) == t
    assert parse_timestamp(f"{t // 10**9}.{t % 10**9:09d}") == t


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


_GOOD_NPY = _npy_bytes(np.arange(32, dtype=np.float32).reshape(8, 4))


@FUZZ
@given(
    cut=st.integers(0, len(_GOOD_NPY)),
    flips=st.lists(st.tuples(st.integers(0, len(_GOOD_NPY) - 1), st.integers(1, 255)), max_size=4),
)
def test_npy_damaged(tmp_path: Path, bounded, cut: int, flips: list[tuple[int, int]]) -> None:
    """Truncated or byte-flipped ``.npy``: a PointCloud or DecodeError naming the file."""
    raw = bytearray(_GOOD_NPY[:cut])
    for pos, x in flips:
        if pos < len(raw):
            raw[pos] ^= x
    p = tmp_path / f"{T0}.npy"
    p.write_bytes(bytes(raw))
    with bounded():
        try:
            cloud = load_cloud_npy(p)
        except DecodeError as err:
            assert str(p) in str(err)  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        else:
            assert len(cloud) == cloud.height * cloud.width
            cloud.xyz()


@pytest.mark.parametrize(
    "header",
    [
        "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000000, 4), }",
        "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296), }",
        "{'descr': '<f4', 'fortran_order': False, 'shape': (-1, 4), }",
    ],
    ids=["4TB", "overflow", "negative"],
)
def test_npy_absurd_header(tmp_path: Path, bounded, header: str) -> None:
    """A 200-byte file whose header declares terabytes is refused before any allocation."""
    import ast

    from numpy.lib import format as npy

    buf = io.BytesIO()
    npy.write_array_header_1_0(buf, ast.literal_eval(header))
    p = tmp_path / "huge.npy"
    p.write_bytes(buf.getvalue() + b"\0" * 64)
    with bounded(), pytest.raises(DecodeError, match=str(p)):
        load_cloud_npy(p)


def test_npy_pickle_refused(tmp_path: Path) -> None:
    """An object array (pickle inside) is refused and its payload never runs."""
    marker = tmp_path / "pwned"
    p = tmp_path / "evil.npy"
    arr = np.empty(1, dtype=object)
    arr[0] = _Evil(str(marker))
    np.save(p, arr, allow_pickle=True)
    with pytest.raises(TomdError, match=str(p)):
        load_cloud_npy(p)
    assert not marker.exists()


class _Evil:
    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):  # unpickling would create the marker file
        return (Path(self.path).touch, ())
