"""The public release's extracted layout: one folder per sequence.

::

    TOMD_mm_dd_yy_partx/
      Images/left/<timestamp>.png  Images/right/<timestamp>.png
      Pointclouds/<timestamp>.npy          (N, 3|4+) or (H, W, 3|4+) float, or structured x/y/z
      IMU/imu.csv  GPS/navstafix.csv  Lux/illuminance.csv  Control/cmd_vel.csv
      calibration.txt

Which file is which stream comes from the topic map's ``paths``.

Timestamps (file stems and CSV cells) are read by
:func:`~tomd_datasets.timestamps.parse_timestamp`; the CSV files by
:mod:`~tomd_datasets.sources._csv`.
"""

from __future__ import annotations

import heapq
import math
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from tokenize import TokenError
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt
from numpy.lib import format as npy

from tomd_datasets.errors import DecodeError, SourceNotFoundError, StreamError
from tomd_datasets.sources._csv import (
    CsvTable,
    RowValues,
    gnss_rows,
    imu_rows,
    lux_rows,
    read_csv_table,
    twist_rows,
    without_bad_rows,
)
from tomd_datasets.sources._image import check_encoded, decode_encoded
from tomd_datasets.sources.records import (
    BadRows,
    CameraImage,
    PointCloud,
    Sample,
    Stream,
)
from tomd_datasets.sources.topicmap import TopicInfo, TopicMap, default_topic_map
from tomd_datasets.timestamps import parse_timestamp

__all__ = [
    "ReleasedSource",
    "is_released_sequence",
    "load_cloud_npy",
    "parse_timestamp",
    "read_csv_table",
]

_NPY_MAGIC = b"\x93NUMPY"
_IMAGE_EXT = {".png", ".jpg", ".jpeg"}

_CLOUD_DTYPE = np.dtype(
    {"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12]}
)


def load_cloud_npy(path: Path) -> PointCloud:
    """A released ``.npy`` cloud as a :class:`PointCloud` (``allow_pickle=False``).

    Accepts (N, 3), (N, ≥4) and (H, W, ≥3) float arrays (x, y, z[, intensity]) and
    structured arrays with x, y, z fields.

    Raises:
        DecodeError: not a readable npy, pickled objects, an unknown shape, or a
            header whose shape and dtype disagree with the file's size (checked
            before anything is allocated).
    """
    _check_npy_size(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as err:
        raise DecodeError(f"{path}: not a readable .npy point cloud ({err})") from err
    if not isinstance(arr, np.ndarray):
        raise DecodeError(f"{path}: expected one array, got {type(arr).__name__}")
    if arr.dtype.names:
        if not {"x", "y", "z"} <= set(arr.dtype.names):
            raise DecodeError(f"{path}: structured cloud without x/y/z fields {arr.dtype.names}")
        h, w = (arr.shape[0], arr.shape[1]) if arr.ndim == 2 else (1, arr.size)
        return PointCloud(arr.reshape(-1), h, w)
    if arr.dtype.kind not in "fiu":
        raise DecodeError(f"{path}: cloud has non-numeric dtype {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] >= 3:
        h, w = arr.shape[0], arr.shape[1]
        flat = arr.reshape(-1, arr.shape[2])
    elif arr.ndim == 2 and arr.shape[1] >= 3:
        h, w = 1, arr.shape[0]
        flat = arr
    else:
        raise DecodeError(f"{path}: cloud shape {arr.shape}; expected (N, 3|4) or (H, W, 3|4)")
    pts = np.zeros(flat.shape[0], _CLOUD_DTYPE)
    pts["x"], pts["y"], pts["z"] = flat[:, 0], flat[:, 1], flat[:, 2]
    if flat.shape[1] >= 4:
        pts["intensity"] = flat[:, 3]
    return PointCloud(pts, h, w)


def _check_npy_size(path: Path) -> None:
    """Refuse an ``.npy`` whose header's shape × itemsize is not the payload's size.

    ``np.load`` allocates what the header declares before it reads: a 100-byte
    file claiming ``(10**12,)`` floats would ask for 4 TB.
    """

    try:
        with path.open("rb") as f:
            if f.read(len(_NPY_MAGIC)) != _NPY_MAGIC:
                return  # not an npy: np.load refuses it (pickle, zip) without allocating
            f.seek(0)
            version = npy.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = npy.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, _, dtype = npy.read_array_header_2_0(f)
            else:
                raise DecodeError(f"{path}: unsupported .npy format version {version}")
            payload = path.stat().st_size - f.tell()
    except (ValueError, OSError, EOFError, SyntaxError, TypeError, TokenError) as err:
        # numpy parses the header with ast/tokenize: a damaged one raises any of these
        raise DecodeError(f"{path}: not a readable .npy point cloud ({err})") from err
    if dtype.hasobject:
        raise DecodeError(f"{path}: not a readable .npy point cloud (it holds Python objects)")
    need = math.prod(int(n) for n in shape) * dtype.itemsize
    if need != payload:
        raise DecodeError(
            f"{path}: .npy header declares {shape} {dtype} ({need} bytes) but the file "
            f"holds {payload} bytes of data"
        )


def _load_image(path: Path) -> npt.NDArray[np.uint8]:
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DecodeError(f"{path}: image cannot be read ({err})") from err
    return decode_encoded(data, str(path)).rgb


def _load_image_encoded(path: Path) -> CameraImage:
    """The image, checked, with the file's own bytes when they can be stored as they are."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise DecodeError(f"{path}: image cannot be read ({err})") from err
    return check_encoded(data, str(path))


def is_released_sequence(path: Path, topic_map: TopicMap | None = None) -> bool:
    """True when ``path`` is a folder holding a released sequence's LiDAR or image folder."""
    tm = topic_map or default_topic_map()
    if not path.is_dir():
        return False
    rels = (*tm[Stream.LIDAR].paths, *tm[Stream.LEFT].paths)
    return any((path / r).is_dir() for r in rels)


_CSV_DECODERS: dict[Stream, Callable[[CsvTable, list[str]], RowValues]] = {
    Stream.IMU: lambda t, n: imu_rows(t),
    Stream.GNSS: gnss_rows,
    Stream.LUX: lambda t, n: lux_rows(t),
    Stream.CMD_VEL: lambda t, n: twist_rows(t),
}


class ReleasedSource:
    """One released sequence folder, with the same interface as :class:`BagSource`.

    ``topics`` lists, per stream found, the file or folder (relative path) as the
    "topic", a type description and the count. ``notes`` collects assumptions
    made while reading (e.g. a missing fix-status column).

    Opening asks for no stream; :meth:`check_required` refuses a folder without
    a stream the topic map marks ``required`` (LiDAR, left images).

    ``bad_rows="skip"`` leaves a CSV's unreadable rows out instead of refusing
    the folder: ``skipped_rows`` maps each CSV (relative path) to how many, and
    the first one's cause.

    Raises (on enter):
        SourceNotFoundError: the folder does not exist.
        DecodeError: a CSV is empty, lacks a timestamp column, or has a bad cell
            (with ``bad_rows="skip"``: a bad header); a file name is not a timestamp.
    """

    def __init__(
        self,
        path: str | Path,
        topic_map: TopicMap | None = None,
        *,
        streams: Sequence[Stream] | None = None,
        bad_rows: BadRows = "error",
    ) -> None:
        self.path = Path(path)
        self.bad_rows = bad_rows
        self.skipped_rows: dict[str, tuple[int, str]] = {}
        self.name = str(self.path)
        self.topic_map = topic_map or default_topic_map()
        self._wanted = list(streams) if streams is not None else list(Stream)
        self.topics: list[TopicInfo] = []
        self.resolved: dict[Stream, TopicInfo] = {}
        #: always empty: each stream has its own paths, so none is ambiguous
        self.ambiguous: dict[Stream, tuple[TopicInfo, ...]] = {}
        self.notes: list[str] = []
        self._files: dict[Stream, list[tuple[int, Path]]] = {}
        # per CSV stream: stamps in time order, the values, and each stamp's row
        self._rows: dict[Stream, tuple[npt.NDArray[np.int64], RowValues, npt.NDArray[np.intp]]] = {}

    def __enter__(self) -> ReleasedSource:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        self._files.clear()
        self._rows.clear()

    def open(self) -> None:
        if not self.path.is_dir():
            raise SourceNotFoundError(f"{self.path}: no such sequence folder")
        for stream in self._wanted:
            spec = self.topic_map[stream]
            found = next((r for r in spec.paths if (self.path / r).exists()), None)
            if found is None:
                continue
            p = self.path / found
            if p.is_dir():
                self._scan_dir(stream, p, found)
            else:
                self._read_csv(stream, p, found)

    def check_required(self) -> None:
        """Refuse a folder that lacks a stream the topic map marks ``required``.

        Raises:
            StreamError: naming the stream, the paths looked for, and what the folder holds.
        """
        for stream in self.topic_map.missing(self.resolved, self._wanted):
            spec = self.topic_map[stream]
            found = next((r for r in spec.paths if (self.path / r).exists()), None)
            if found is not None:
                raise StreamError(f"{self.path}: {stream} folder {found} holds no files")
            have = sorted(
                str(p.relative_to(self.path)) for p in self.path.glob("*/*") if p.is_dir()
            ) or sorted(p.name for p in self.path.iterdir())
            raise StreamError(
                f"{self.path}: no {stream} data (looked for {', '.join(spec.paths)}); "
                f"the folder contains: {', '.join(have) or 'nothing'}"
            )

    def _scan_dir(self, stream: Stream, folder: Path, rel: str) -> None:
        want_ext = {".npy"} if stream is Stream.LIDAR else _IMAGE_EXT
        files: list[tuple[int, Path]] = []
        with os.scandir(folder) as it:
            for entry in it:
                p = Path(entry.path)
                if p.suffix.lower() not in want_ext or not entry.is_file():
                    continue
                try:
                    t = parse_timestamp(p.stem)
                except DecodeError as err:
                    raise DecodeError(f"{p}: file name is not a timestamp ({err})") from err
                files.append((t, p))
        files.sort()
        if not files:
            return
        self._files[stream] = files
        kind = "npy point clouds" if stream is Stream.LIDAR else "image files"
        info = TopicInfo(rel, kind, len(files))
        self.topics.append(info)
        self.resolved[stream] = info

    def _read_csv(self, stream: Stream, path: Path, rel: str) -> None:
        decoder = _CSV_DECODERS.get(stream)
        if decoder is None:
            raise StreamError(f"{path}: {stream} cannot be read from a CSV file")
        skip = self.bad_rows == "skip"
        table = read_csv_table(path, skip_bad=skip)
        if skip:
            table = without_bad_rows(table, lambda t: (t.times(), decoder(t, [])))
            if table.skipped:
                self.skipped_rows[rel] = (table.skipped, table.first_skipped or "")
        times = table.times()
        values = decoder(table, self.notes)
        if len(table) == 0:
            self.notes.append(f"{path}: CSV has a header but no rows")
        order = np.argsort(times, kind="stable")
        if np.any(np.diff(times) < 0):
            self.notes.append(f"{path}: rows are not in time order; sorted")
        self._rows[stream] = (times[order], values, order)
        info = TopicInfo(rel, "csv rows", len(table))
        self.topics.append(info)
        self.resolved[stream] = info

    def time_span(self) -> tuple[int, int]:
        ts: list[int] = []
        for files in self._files.values():
            ts += [files[0][0], files[-1][0]]
        for times, _, _ in self._rows.values():
            if len(times):
                ts += [int(times[0]), int(times[-1])]
        return (min(ts), max(ts)) if ts else (0, 0)

    def samples(
        self,
        streams: Sequence[Stream] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[Sample]:
        """Yield samples of all streams merged in timestamp order ([start, stop) by stamp)."""
        wanted = [s for s in (streams or list(Stream)) if s in self.resolved]
        lo = start_ns if start_ns is not None else -(2**63)
        hi = stop_ns if stop_ns is not None else 2**63 - 1
        gens = [self._stream_samples(s, lo, hi) for s in wanted]
        yield from heapq.merge(*gens, key=lambda s: s.timestamp_ns)

    def scan(self) -> Iterator[tuple[str, int, Sample | None]]:
        """Every sample as ``(topic, stamp_ns, sample)``, the topic as in ``topics``.

        Every file or CSV the folder holds for a stream is one of its streams, so
        (unlike a bag's) no item comes without its sample.
        """
        for sample in self.samples():
            yield self.resolved[sample.stream].topic, sample.timestamp_ns, sample

    def _stream_samples(self, stream: Stream, lo: int, hi: int) -> Iterator[Sample]:
        if stream in self._files:
            loader: Callable[[Path], Any] = (
                load_cloud_npy if stream is Stream.LIDAR else _load_image
            )
            image = stream is not Stream.LIDAR
            for t, p in self._files[stream]:
                if lo <= t < hi:
                    yield Sample(
                        stream,
                        t,
                        str(p),
                        _bind(loader, p),
                        _bind(_load_image_encoded, p) if image else None,
                    )
            return
        times, values, order = self._rows[stream]
        topic = self.resolved[stream].topic
        a, b = np.searchsorted(times, [lo, hi])  # the window [lo, hi) of the sorted stamps
        for t, row in zip(times[a:b].tolist(), order[a:b].tolist(), strict=True):
            yield Sample(stream, int(t), topic, _const(values.at(row)))


def _bind(fn: Callable[[Path], Any], p: Path) -> Callable[[], Any]:
    return lambda: fn(p)


def _const(v: Any) -> Callable[[], Any]:
    return lambda: v
