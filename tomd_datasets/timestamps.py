"""Timestamps as the release writes them (file stems and CSV cells), in epoch nanoseconds.

An integer is epoch time whose unit is told by its magnitude (s, ms, µs or ns);
a decimal is seconds, read exactly to the nanosecond. Used by the released
folder's reader and by the dataset layer (annotation files named by time), so
it lives apart from both and imports nothing heavy.
"""

from __future__ import annotations

import math
import re

from tomd_datasets.errors import DecodeError

__all__ = ["parse_timestamp"]

_INT = re.compile(r"^\d{1,20}$")
_DEC = re.compile(r"^(\d{1,12})[._](\d{1,9})$")
_INT64_MAX = 2**63 - 1


def parse_timestamp(text: str) -> int:
    """Epoch nanoseconds from a file stem or CSV cell.

    Integers: ≥ 1e17 ns, ≥ 1e14 µs, ≥ 1e11 ms, else seconds. Decimals
    (``1718359200.123456789``, also ``_`` as separator): seconds, exact.
    Exponent forms (``1.7e+09``) are accepted at float precision.

    Raises:
        DecodeError: the text is not a timestamp, or lies past 2262 (int64 ns).
    """
    t = _parse_timestamp(text)
    if t > _INT64_MAX:
        raise DecodeError(f"{text!r} is past the int64 nanosecond range (year 2262)")
    return t


def _parse_timestamp(text: str) -> int:
    s = text.strip()
    if _INT.match(s):
        v = int(s)
        if v >= 10**17:
            return v
        if v >= 10**14:
            return v * 1_000
        if v >= 10**11:
            return v * 1_000_000
        return v * 1_000_000_000
    m = _DEC.match(s)
    if m:
        frac = m.group(2)
        return int(m.group(1)) * 1_000_000_000 + int(frac.ljust(9, "0"))
    try:
        f = float(s)
    except ValueError:
        raise DecodeError(f"{text!r} is not a timestamp") from None
    if not math.isfinite(f) or f < 0 or f > 1e19:
        raise DecodeError(f"{text!r} is not a timestamp")
    return _parse_timestamp(str(int(f))) if f >= 1e11 else round(f * 1e9)
