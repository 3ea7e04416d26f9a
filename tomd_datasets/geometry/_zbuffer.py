"""The compiled D_s kernel of :func:`tomd_datasets.geometry.projection.project_to_depth`.

One pass over the cloud (numba, compiled on first use and cached on disk): per
point the camera z, x and y, the pixel, the rounding, the bounds and the
z-buffer, with the float64 operations of
:func:`~tomd_datasets.geometry.projection.project_points` in their order, so
the map equals ``_project_reference``'s bit for bit. numba's default (no
``fastmath``) keeps every ``*`` and ``+`` a separately rounded IEEE operation:
nothing is fused into an FMA (``tests/tomd_datasets/geometry/test_projection.py``
checks the machine code).

The z-buffer: ``bits(z) − 0x7F800001`` (the float32 depth's bit pattern, which
grows with a positive depth, minus one more than that of +inf) is negative for
every depth, +inf included (a finite z' beyond float32's range), and smallest
for the nearest point, so a min-reduction on a zeroed int32 image keeps the
nearest point and 0 stays "empty"; adding ``0x7F800001`` back to each written
pixel, once, leaves the float32 depth's bits in place.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numba import njit

__all__ = ["round_half", "zbuffer"]

#: One above the bit pattern of float32 +inf (the farthest depth a pixel can hold).
KEY_OFFSET = np.int32(0x7F800001)


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def round_half(a: float, half_away: bool) -> float:
    """``a`` rounded to an integer; exact halves away from zero or (else) to even.

    ``a − rint(a)`` is exact (the two are within 0.5 of each other), so a tie is
    found exactly, and ``a ± 0.5`` is exactly the integer away from zero.
    """
    r = np.rint(a)
    if half_away and abs(a - r) == 0.5:
        r = a + np.copysign(0.5, a)
    return float(r)


@njit(cache=True, nogil=True)  # type: ignore[untyped-decorator]
def zbuffer(
    p: npt.NDArray[np.floating],
    R: npt.NDArray[np.float64],
    t: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    ou: int,
    ov: int,
    width: int,
    height: int,
    half_away: bool,
    buf: npt.NDArray[np.int32],
    landed: npt.NDArray[np.int64],
) -> int:
    """Write the D_s bits of points ``p`` (``(N, 3)``) into the zeroed ``buf`` (``H·W``).

    ``landed`` (at least ``N`` long) is scratch for the written pixels' indices.
    Returns how many points landed (duplicates included).
    """
    zf = np.empty(1, np.float32)
    zi = zf.view(np.int32)
    skew = K[0, 1] != 0
    lo_u = float(ou - 1)
    hi_u = float(width + ou)
    n = 0
    for i in range(p.shape[0]):
        x = np.float64(p[i, 0])
        y = np.float64(p[i, 1])
        z = np.float64(p[i, 2])
        zc = x * R[2, 0] + y * R[2, 1] + z * R[2, 2] + t[2]
        if not zc > 0:  # also NaN
            continue
        xc = x * R[0, 0] + y * R[0, 1] + z * R[0, 2] + t[0]
        yc = x * R[1, 0] + y * R[1, 1] + z * R[1, 2] + t[1]
        # an unskewed K's 0 · y' would add ±0, or a NaN that v's bounds reject anyway
        u = (xc * K[0, 0] + yc * K[0, 1] if skew else xc * K[0, 0]) + zc * K[0, 2]
        u /= zc
        # more than half a pixel outside: out whatever the rounding
        if not (u > lo_u and u < hi_u):
            continue
        v = (yc * K[1, 1] + zc * K[1, 2]) / zc
        ur = round_half(u, half_away) - ou
        vr = round_half(v, half_away) - ov
        if not (ur >= 0 and ur < width and vr >= 0 and vr < height and zc < np.inf):
            continue
        if x == 0 and y == 0 and z == 0:  # the OS1's "no return"
            continue
        lin = int(vr) * width + int(ur)
        zf[0] = np.float32(zc)
        key = zi[0] - KEY_OFFSET
        if key < buf[lin]:
            buf[lin] = key
        landed[n] = lin
        n += 1
    for j in range(n):
        if buf[landed[j]] < 0:
            buf[landed[j]] += KEY_OFFSET
    return n
