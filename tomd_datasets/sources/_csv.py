"""The released folder's CSV files: tables with a header row, and the rows of each stream.

Columns are found by header name after normalising it (lower case, ``%`` and
``field.`` dropped, ``.`` → ``_``), so both plain named headers and
``rostopic echo -p`` output read. The time column is ``header.stamp`` when
present (the sensor's clock), else ``timestamp`` / ``time`` / ``stamp`` / ``t``, or
split ``secs`` + ``nsecs`` columns.

A bad row (a cell that is not a number or a timestamp, a row cut short, a line of
garbage bytes) refuses the file, naming the row and the cause; with
``skip_bad`` (``tomd convert --bad-rows skip``) such rows are left out instead,
and :attr:`CsvTable.skipped` counts them with the first one's cause
(:func:`without_bad_rows`). A bad header refuses the file either way.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import DecodeError
from tomd_datasets.sources.records import GnssFix, ImuReading, Twist
from tomd_datasets.timestamps import parse_timestamp

__all__ = [
    "CsvTable",
    "RowValues",
    "gnss_rows",
    "imu_rows",
    "lux_rows",
    "read_csv_table",
    "twist_rows",
    "without_bad_rows",
]

_MAX_CSV_BYTES = 2 << 30


def _norm(name: str) -> str:
    n = name.strip().strip('"').lower().lstrip("%")
    if n.startswith("field."):
        n = n[6:]
    return re.sub(r"[.\s\-/]+", "_", n)


class CsvTable:
    """A CSV read into columns: normalised header → list of cell strings."""

    def __init__(self, path: Path, header: list[str], rows: list[list[str]]) -> None:
        self.path = path
        self.header = header
        self.columns = {h: i for i, h in enumerate(header)}
        self.rows = rows
        #: rows left out as unreadable (``skip_bad``), and the first one's cause
        self.skipped = 0
        self.first_skipped: str | None = None

    def left_out(self, n: int, cause: str) -> None:
        """Count ``n`` unreadable rows left out; ``cause``: the first one's, if none yet."""
        if n:
            self.skipped += n
            self.first_skipped = self.first_skipped or cause

    def with_rows(self, rows: list[list[str]]) -> CsvTable:
        """The same table (header, counts) with other rows."""
        out = CsvTable(self.path, self.header, rows)
        out.left_out(self.skipped, self.first_skipped or "")
        return out

    def __len__(self) -> int:
        return len(self.rows)

    def find(self, *aliases: str) -> int | None:
        for a in aliases:
            if a in self.columns:
                return self.columns[a]
        return None

    def need(self, what: str, *aliases: str) -> int:
        i = self.find(*aliases)
        if i is None:
            raise DecodeError(
                f"{self.path}: no {what} column (tried {', '.join(aliases)}); "
                f"columns are {', '.join(self.header)}"
            )
        return i

    def floats(self, col: int) -> npt.NDArray[np.float64]:
        out = np.empty(len(self.rows), np.float64)
        for r, row in enumerate(self.rows):
            try:
                out[r] = float(row[col])
            except (ValueError, IndexError):
                cell = row[col] if col < len(row) else "<missing>"
                raise DecodeError(
                    f"{self.path}: row {r + 2}, column {self.header[col]}: {cell!r} is not a number"
                ) from None
        return out

    def times(self) -> npt.NDArray[np.int64]:
        """Per-row timestamps in ns (see the module docstring for the column order)."""
        i = self.find("header_stamp", "timestamp", "time", "stamp", "t", "time_ns", "timestamp_ns")
        if i is not None:
            col = i
            out = np.empty(len(self.rows), np.int64)
            for r, row in enumerate(self.rows):
                try:
                    out[r] = parse_timestamp(row[col])
                except (DecodeError, IndexError):
                    cell = row[col] if col < len(row) else "<missing>"
                    raise DecodeError(
                        f"{self.path}: row {r + 2}: {cell!r} in column {self.header[col]} "
                        "is not a timestamp"
                    ) from None
            return out
        si = self.find("header_stamp_secs", "header_stamp_sec", "secs", "sec")
        ni = self.find("header_stamp_nsecs", "header_stamp_nanosec", "nsecs", "nanosec")
        if si is not None and ni is not None:
            s, n = self.floats(si), self.floats(ni)
            # the cast below is undefined for NaN, inf or values past int64: refuse them
            bad = ~(np.isfinite(s) & np.isfinite(n) & (s >= 0) & (s < 2**32) & (n >= 0))
            bad |= n >= 1e9
            if bad.any():
                r = int(np.argmax(bad))
                raise DecodeError(
                    f"{self.path}: row {r + 2}: secs {s[r]!r} / nsecs {n[r]!r} is not a timestamp"
                )
            return s.astype(np.int64) * 1_000_000_000 + n.astype(np.int64)
        raise DecodeError(
            f"{self.path}: no timestamp column (expected header.stamp, timestamp, time, stamp "
            f"or secs+nsecs); columns are {', '.join(self.header) or 'none'}"
        )


def _sniff(first: str) -> str | None:
    for d in (",", ";", "\t"):
        if d in first:
            return d
    return None


def _read_text(path: Path, skip_bad: bool) -> str:
    try:
        size = path.stat().st_size
        if size > _MAX_CSV_BYTES:
            raise DecodeError(f"{path}: {size} bytes is too large for a CSV")
        data = path.read_bytes()
    except OSError as err:
        raise DecodeError(f"{path}: cannot read ({err.strerror})") from err
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        if not skip_bad:
            raise DecodeError(f"{path}: not a UTF-8 text CSV") from err
        return data.decode("utf-8-sig", errors="replace")  # the bad lines are left out below


def _garbage(line: str) -> bool:
    """A line no CSV row can be: bytes that are not UTF-8, or a NUL."""
    return "\ufffd" in line or "\x00" in line


def read_csv_table(path: Path, *, skip_bad: bool = False) -> CsvTable:
    """Read a CSV (comma, semicolon, tab or whitespace separated) with a header row.

    ``skip_bad``: lines of garbage (bytes that are not UTF-8, NULs) after the
    header are left out and counted (:attr:`CsvTable.skipped`).

    Raises:
        DecodeError: missing, unreadable, empty, over 2 GiB, or not text.
    """
    lines = _read_text(path, skip_bad).splitlines()
    while lines and not lines[0].strip():
        lines.pop(0)
    if not lines:
        raise DecodeError(f"{path}: empty CSV (no header row)")
    garbage = 0
    if skip_bad and not _garbage(lines[0]):
        kept = [lines[0], *(ln for ln in lines[1:] if not _garbage(ln))]
        garbage, lines = len(lines) - len(kept), kept
    elif "\ufffd" in lines[0]:
        raise DecodeError(f"{path}: not a UTF-8 text CSV (its header row)")
    table = _parse(path, lines)
    table.left_out(garbage, f"{path}: {garbage} lines of bytes that are not UTF-8 text")
    return table


def _parse(path: Path, lines: list[str]) -> CsvTable:
    delim = _sniff(lines[0])
    if delim is None:
        header = lines[0].split()
        rows = [ln.split() for ln in lines[1:] if ln.strip()]
    else:
        reader = csv.reader(io.StringIO("\n".join(lines)), delimiter=delim)
        try:
            all_rows = [r for r in reader if r and any(c.strip() for c in r)]
        except csv.Error as err:  # a NUL byte, a field over the csv module's size limit
            where = f"line {reader.line_num}"
            raise DecodeError(f"{path}: not a readable CSV ({where}: {err})") from err
        if not all_rows:
            raise DecodeError(f"{path}: empty CSV (no header row)")
        header, rows = all_rows[0], all_rows[1:]
    norm = [_norm(h) for h in header]
    if any(h[:1].isdigit() or h[:1] == "-" for h in norm if h):
        raise DecodeError(f"{path}: first row {header[:4]} looks like data, not a header row")
    return CsvTable(path, norm, rows)


def without_bad_rows(table: CsvTable, check: Callable[[CsvTable], object]) -> CsvTable:
    """``table`` without the rows that ``check`` (a stream's decoding) refuses on their own,
    counted in :attr:`CsvTable.skipped` with the first one's cause.

    Nothing is read twice for a sound file: the rows are tried one by one only after
    the whole table failed.

    Raises:
        DecodeError: the header fails ``check`` (a column missing: not a bad row).
    """
    try:
        check(table)
        return table
    except DecodeError:
        check(table.with_rows([]))  # the header's own faults are not a row's
    kept: list[list[str]] = []
    first: str | None = None
    for i, row in enumerate(table.rows):
        try:
            check(table.with_rows([row]))
        except DecodeError as err:
            first = first or str(err).replace("row 2", f"row {i + 2}", 1)
            continue
        kept.append(row)
    out = table.with_rows(kept)
    out.left_out(len(table.rows) - len(kept), first or "")
    return out


class RowValues:
    """A CSV stream's decoded values, each built when asked for.

    The columns are parsed and checked at once (a bad cell is an error when
    the file is opened); the record of row ``i`` (an :class:`ImuReading`, a
    :class:`GnssFix`, ...) is made by ``at(i)``, so a shard that reads one
    time window builds only that window's records, not the whole sequence's.
    """

    def __init__(self, n: int, make: Callable[[int], Any]) -> None:
        self._n, self._make = n, make

    def __len__(self) -> int:
        return self._n

    def at(self, i: int) -> Any:
        """Row ``i``'s value (``0 <= i < len``)."""
        return self._make(i)


def _axes(prefixes: Sequence[str], axes: str) -> list[tuple[str, ...]]:
    return [tuple(f"{p}{a}" for p in prefixes) for a in axes]


_IMU_ORI = _axes(("orientation_", "quat_", "q", "q_", "o"), "xyzw")
_IMU_GYR = _axes(("angular_velocity_", "gyro_", "w", "angular_", "ang_vel_"), "xyz")
# The release's description calls the third group "linear velocity"; it is the
# IMU's linear acceleration, so those names are accepted as aliases.
_IMU_ACC = _axes(
    ("linear_acceleration_", "acc_", "accel_", "a", "linear_acc_", "linear_velocity_"), "xyz"
)
_TW_LIN = _axes(("linear_", "twist_linear_", "lin_", "v"), "xyz")
_TW_ANG = _axes(("angular_", "twist_angular_", "ang_", "w"), "xyz")


def imu_rows(t: CsvTable) -> RowValues:
    cols = [t.need(g[0], *g) for g in (*_IMU_ORI, *_IMU_GYR, *_IMU_ACC)]
    data = np.stack([t.floats(c) for c in cols], axis=1) if len(t) else np.zeros((0, 10))

    def make(i: int) -> ImuReading:
        r = data[i].tolist()
        return ImuReading((r[0], r[1], r[2], r[3]), (r[4], r[5], r[6]), (r[7], r[8], r[9]))

    return RowValues(len(data), make)


def gnss_rows(t: CsvTable, notes: list[str]) -> RowValues:
    lat = t.floats(t.need("latitude", "latitude", "lat"))
    lon = t.floats(t.need("longitude", "longitude", "lon", "lng"))
    alt = t.floats(t.need("altitude", "altitude", "alt", "height"))
    si = t.find("status_status", "status", "fix_status", "rtk_status", "fix", "fix_type")
    if si is None:
        notes.append(f"{t.path}: no fix status column; status 0 (fix) assumed")
        status = np.zeros(len(t))
    else:
        status = _small_ints(t, si, -128, 127)  # NavSatStatus.status is int8
    cov_cols = [
        t.find(f"position_covariance{i}", f"position_covariance_{i}", f"covariance_{i}")
        for i in range(9)
    ]
    if all(c is not None for c in cov_cols):
        cov = np.stack([t.floats(c) for c in cov_cols if c is not None], axis=1)
    else:
        cov = np.zeros((len(t), 9))
    ci = t.find("position_covariance_type", "covariance_type")
    ctype = _small_ints(t, ci, 0, 255) if ci is not None else np.zeros(len(t))

    def make(i: int) -> GnssFix:
        return GnssFix(
            float(lat[i]),
            float(lon[i]),
            float(alt[i]),
            int(status[i]),
            tuple(cov[i].tolist()),
            int(ctype[i]),
        )

    return RowValues(len(t), make)


def _small_ints(t: CsvTable, col: int, lo: int, hi: int) -> npt.NDArray[np.float64]:
    """A column of small integer codes (fix status, covariance type), range-checked."""
    vals = t.floats(col)
    bad = ~(np.isfinite(vals) & (vals == np.round(vals)) & (vals >= lo) & (vals <= hi))
    if bad.any():
        r = int(np.argmax(bad))
        raise DecodeError(
            f"{t.path}: row {r + 2}, column {t.header[col]}: {vals[r]!r} is not an integer "
            f"in {lo}..{hi}"
        )
    return vals


def lux_rows(t: CsvTable) -> RowValues:
    col = t.need("lux", "lux", "illuminance", "data", "value", "light")
    vals = t.floats(col)
    bad = ~(np.isfinite(vals) & (vals >= 0))
    if bad.any():  # illuminance is finite and >= 0; anything else is a corrupt cell
        r = int(np.argmax(bad))
        raise DecodeError(
            f"{t.path}: row {r + 2}, column {t.header[col]}: {vals[r]!r} is not a lux reading"
        )
    return RowValues(len(vals), lambda i: float(vals[i]))


def twist_rows(t: CsvTable) -> RowValues:
    cols = [t.need(g[0], *g) for g in (*_TW_LIN, *_TW_ANG)]
    data = np.stack([t.floats(c) for c in cols], axis=1) if len(t) else np.zeros((0, 6))

    def make(i: int) -> Twist:
        r = data[i].tolist()
        return Twist((r[0], r[1], r[2]), (r[3], r[4], r[5]))

    return RowValues(len(data), make)
