"""Rows → Arrow from buffers: the table and the Parquet bytes ``from_pylist`` gives."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._arrow import table_from_rows
from tomd_datasets.dataset.shard import writer_options

_RANGES = {
    pa.int8(): (-128, 127),
    pa.uint8(): (0, 255),
    pa.int32(): (-(2**31), 2**31 - 1),
    pa.int64(): (-(2**63), 2**63 - 1),
}


def _values(t: pa.DataType) -> st.SearchStrategy:
    """Values of an Arrow type of the stored schema, null or not (nulls at every level)."""
    if pa.types.is_struct(t):
        fields = {f.name: _values(f.type) for f in t}
        return st.none() | st.fixed_dictionaries(fields)
    if pa.types.is_string(t):
        return st.none() | st.text(max_size=8)
    if pa.types.is_binary(t):
        return st.none() | st.binary(max_size=40)
    if pa.types.is_floating(t):
        return st.none() | st.floats(allow_nan=False, width=32 if t == pa.float32() else 64)
    lo, hi = _RANGES[t]
    return st.none() | st.integers(lo, hi)


_SCHEMA = schema.arrow_schema()
_ROW = st.fixed_dictionaries({f.name: _values(f.type) for f in _SCHEMA})


def _parquet(table: pa.Table) -> bytes:
    buf = io.BytesIO()
    with pq.ParquetWriter(buf, table.schema, **writer_options(table.schema)) as w:
        w.write_table(table, row_group_size=max(1, len(table)))
    return buf.getvalue()


@settings(max_examples=60, deadline=None)
@given(st.lists(_ROW, max_size=6))
def test_equals_from_pylist_and_writes_the_same_parquet(rows):
    ours = table_from_rows(rows, _SCHEMA)
    ref = pa.Table.from_pylist(rows, schema=_SCHEMA)
    assert ours.equals(ref, check_metadata=True)
    assert ours.to_pylist() == rows
    assert _parquet(ours) == _parquet(ref)


def test_a_real_row_round_trips(tmp_path):
    img = {"bytes": b"\x89PNG-ish", "path": None}
    row = {f.name: None for f in _SCHEMA}
    row.update(
        {
            schema.SEQUENCE: "TOMD_06_14_24_part1",
            schema.FRAME_INDEX: np.int64(7),  # numpy scalars are taken as their values
            schema.TIMESTAMP: 1718359200100000000,
            schema.LEFT: img,
            schema.SPARSE_DEPTH: img,
            schema.LUX: np.float32(12.5),
            schema.ILLUMINATION: 0,
            schema.CALIBRATION: '{"K": "é"}',
        }
    )
    table = table_from_rows([row, row], _SCHEMA)
    back = table.to_pylist()
    assert back[1][schema.FRAME_INDEX] == 7
    assert back[1][schema.LUX] == 12.5
    assert back[0][schema.CALIBRATION] == '{"K": "é"}'
    assert back[0][schema.LEFT] == img
    assert back[0][schema.MASK] is None
    assert _parquet(table) == _parquet(pa.Table.from_pylist([row, row], schema=_SCHEMA))


def _one(value, t, name="x"):
    return table_from_rows([{name: value}], pa.schema([pa.field(name, t)]))


@pytest.mark.parametrize(
    ("value", "t", "error", "match"),
    [
        (1.5, pa.int32(), TypeError, r"column x: float value 1.5 in a int32 column"),
        (True, pa.int64(), TypeError, r"column x: bool value True"),
        ("3", pa.float64(), TypeError, r"column x: str value '3'"),
        (300, pa.int8(), ValueError, r"column x:.*300"),
        (-1, pa.uint8(), ValueError, r"column x:"),
        (np.int64(300), pa.int8(), ValueError, r"column x:.*300"),
        (np.int64(-1), pa.uint8(), ValueError, r"column x: a value is out of range for uint8"),
        (b"a", pa.string(), TypeError, r"column x: bytes value in a string column"),
        ("a", pa.binary(), TypeError, r"column x: str value in a binary column"),
        ({"a": 1}, pa.struct({"a": pa.int8(), "b": pa.int8()}), KeyError, r"b"),
    ],
)
def test_a_value_of_the_wrong_type_is_an_error_naming_the_column(value, t, error, match):
    with pytest.raises(error, match=match):
        _one(value, t)


def test_a_row_missing_a_column_is_an_error():
    with pytest.raises(KeyError, match="y"):
        table_from_rows([{"x": 1}], pa.schema([("x", pa.int8()), ("y", pa.int8())]))


def test_a_buffer_is_taken_as_its_bytes():
    t = _one(memoryview(np.arange(4, dtype=np.uint16)), pa.binary())
    assert t.column("x")[0].as_py() == np.arange(4, dtype=np.uint16).tobytes()


def test_building_a_table_does_not_import_pandas():
    code = (
        "import sys\n"
        "from tomd_datasets.dataset import schema\n"
        "from tomd_datasets.dataset._arrow import table_from_rows\n"
        "s = schema.arrow_schema()\n"
        "t = table_from_rows([{f.name: None for f in s}], s)\n"
        "assert t.num_rows == 1\n"
        "print('pandas' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
