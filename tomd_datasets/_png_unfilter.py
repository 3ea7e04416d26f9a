"""The compiled PNG row unfilter of :func:`tomd_datasets._png.decode_png`.

Undoing PNG's row filters (specification §9: None, Sub, Up, Average, Paeth)
is a byte-by-byte recurrence, which numpy cannot vectorise for Sub, Average
and Paeth; one numba pass (compiled on first use and cached on disk, like
:mod:`tomd_datasets.geometry._zbuffer`) does every filter at memory speed.
Every operation is on integers, so the result is exactly libpng's.

Written for the compiler: one 1-D view per row, unsigned arithmetic, and the
running pixel of Sub in registers for the common RGB and grey rows (a
dependency through memory, ``row[x - bpp]``, runs about five times slower).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit, uint32

__all__ = ["unfilter"]

_BYTE = uint32(0xFF)


@njit(cache=True, nogil=True, inline="always")  # type: ignore[untyped-decorator]
def _unsub(f: npt.NDArray[np.uint8], bpp: int, row: npt.NDArray[np.uint8]) -> None:
    """Sub: each byte plus the one ``bpp`` before it (``f[1:]`` is the filtered row)."""
    n = row.shape[0]
    if bpp == 3 and n % 3 == 0:
        r = g = b = uint32(0)
        for p in range(n // 3):
            x = 3 * p
            r = (r + f[x + 1]) & _BYTE
            g = (g + f[x + 2]) & _BYTE
            b = (b + f[x + 3]) & _BYTE
            row[x] = r
            row[x + 1] = g
            row[x + 2] = b
    elif bpp == 1:
        v = uint32(0)
        for x in range(n):
            v = (v + f[x + 1]) & _BYTE
            row[x] = v
    else:
        for x in range(min(bpp, n)):
            row[x] = f[x + 1]
        for x in range(bpp, n):
            row[x] = (uint32(f[x + 1]) + row[x - bpp]) & _BYTE


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def unfilter(raw: npt.NDArray[np.uint8], bpp: int, out: npt.NDArray[np.uint8]) -> int:
    """Unfilter the inflated scanlines ``raw`` (``H·(1 + row bytes)``) into ``out`` (H × row bytes).

    ``bpp`` is the bytes per complete pixel (PNG's filter unit, at least 1).
    Returns -1, or the first row whose filter type is not 0-4 (the image is corrupt).
    """
    height, n = out.shape
    lines = raw.reshape(height, n + 1)
    zero = np.zeros(n, np.uint8)  # the row "above" the first
    for y in range(height):
        f = lines[y]
        row = out[y]
        up = out[y - 1] if y > 0 else zero
        kind = f[0]
        if kind == 0:
            for x in range(n):
                row[x] = f[x + 1]
        elif kind == 1:
            _unsub(f, bpp, row)
        elif kind == 2:
            for x in range(n):
                row[x] = (uint32(f[x + 1]) + up[x]) & _BYTE
        elif kind == 3:
            for x in range(min(bpp, n)):
                row[x] = (uint32(f[x + 1]) + (uint32(up[x]) >> 1)) & _BYTE
            for x in range(bpp, n):
                row[x] = (uint32(f[x + 1]) + ((uint32(row[x - bpp]) + up[x]) >> 1)) & _BYTE
        elif kind == 4:
            for x in range(min(bpp, n)):
                row[x] = (uint32(f[x + 1]) + up[x]) & _BYTE  # Paeth(0, b, 0) is b
            for x in range(bpp, n):
                a = np.int32(row[x - bpp])
                b = np.int32(up[x])
                c = np.int32(up[x - bpp])
                pa = abs(b - c)  # |p - a| with p = a + b - c
                pb = abs(a - c)
                pc = abs(a + b - 2 * c)
                if pa <= pb and pa <= pc:
                    pred = a
                elif pb <= pc:
                    pred = b
                else:
                    pred = c
                row[x] = (np.int32(f[x + 1]) + pred) & 0xFF
        else:
            return y
    return -1
