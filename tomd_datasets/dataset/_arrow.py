"""Rows (dicts of Python values) into an Arrow table of the stored schema, from buffers.

``pa.Table.from_pylist`` makes the same table, but pyarrow's conversion of
Python lists first asks whether they are pandas objects, which imports pandas
(0.35–0.5 CPU-s per process; a conversion needs nothing else of it). Here
every column is built from numpy buffers with ``pa.Array.from_buffers``, for
the types :func:`~.schema.arrow_schema` uses: integers, floats, ``string``,
``binary`` and (nested) structs, any of them null. The result equals
``from_pylist``'s and writes the same Parquet bytes
(``tests/tomd_datasets/dataset/test_arrow_rows.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = ["table_from_rows"]

_MAX_OFFSET = 2**31 - 1  # string / binary arrays have int32 offsets


def table_from_rows(rows: Sequence[Mapping[str, Any]], schema: pa.Schema) -> pa.Table:
    """The table of ``rows`` (one mapping per row, a key per field of ``schema``).

    ``None`` is a null, at any level. Every field must be a key of every row
    (and of every non-null struct value): a missing key is a bug of the caller,
    not a null.

    Raises:
        KeyError: a row or a struct value lacks one of the schema's fields.
        TypeError: a value is not of its column's type (an int column given a
            float, a string column given bytes, ...).
        ValueError: a value does not fit its column (out of range; a string or
            binary column over 2 GiB in one table).
    """
    import pyarrow as pa

    columns = [_array([row[f.name] for row in rows], f.type, f.name) for f in schema]
    table = pa.Table.from_arrays(columns, schema=schema)
    table.validate(full=True)
    return table


def _array(values: list[Any], t: pa.DataType, name: str) -> pa.Array:
    import pyarrow as pa

    n = len(values)
    present = [v is not None for v in values]
    nulls = n - sum(present)
    validity = (
        None if nulls == 0 else pa.py_buffer(np.packbits(np.asarray(present), bitorder="little"))
    )
    if pa.types.is_struct(t):
        children = [
            _array([None if v is None else v[f.name] for v in values], f.type, f"{name}.{f.name}")
            for f in t
        ]
        return pa.Array.from_buffers(t, n, [validity], null_count=nulls, children=children)
    if pa.types.is_string(t) or pa.types.is_binary(t):
        text = pa.types.is_string(t)
        data = [_bytes(v, text, name) for v in values]
        offsets = np.zeros(n + 1, np.int64)
        np.cumsum(np.fromiter(map(len, data), np.int64, n), out=offsets[1:])
        if offsets[-1] > _MAX_OFFSET:
            raise ValueError(f"column {name}: {offsets[-1]} bytes in one table (2 GiB at most)")
        buffers = [validity, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(b"".join(data))]
        return pa.Array.from_buffers(t, n, buffers, null_count=nulls)
    if not (pa.types.is_integer(t) or pa.types.is_floating(t)):
        raise TypeError(f"column {name}: no buffer builder for {t}")  # pragma: no cover
    dtype = np.dtype(t.to_pandas_dtype())
    filled = [0 if v is None else v for v in values]
    integer = dtype.kind in "iu"
    for v in filled:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer) if integer else _REAL):
            raise TypeError(f"column {name}: {type(v).__name__} value {v!r} in a {t} column")
    try:
        arr = np.array(filled, dtype=dtype) if n else np.zeros(0, dtype)
    except OverflowError as err:
        raise ValueError(f"column {name}: {err}") from err
    if integer and any(int(a) != int(v) for a, v in zip(arr.tolist(), filled, strict=True)):
        raise ValueError(f"column {name}: a value is out of range for {t}")
    return pa.Array.from_buffers(t, n, [validity, pa.py_buffer(arr)], null_count=nulls)


_REAL = (int, float, np.integer, np.floating)


def _bytes(v: Any, text: bool, name: str) -> bytes | memoryview:
    """A string (``text``) or binary cell as bytes (``b""`` for a null, which its bit marks)."""
    if v is None:
        return b""
    if text and isinstance(v, str):
        return v.encode()
    if not text and isinstance(v, (bytes, bytearray, memoryview)):
        return v if isinstance(v, bytes) else memoryview(v).cast("B")
    raise TypeError(
        f"column {name}: {type(v).__name__} value in a {'string' if text else 'binary'} column"
    )
