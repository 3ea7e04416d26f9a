"""Sparse depth D_s: LiDAR points projected into the left camera image.

The paper (section IV) defines, for each LiDAR point ``p`` (metres, LiDAR frame)::

    p' = R p + t                                  (camera frame, metres)
    (u, v) = round(K p' / z') − offset            (pixel column, row)
    D_s(v, u) = z'   if 0 ≤ u < W, 0 ≤ v < H and z' > 0, else 0

and on duplicate pixels it keeps the *nearest* point (smallest ``z'``).

Conventions chosen here (state them when you report numbers):

- ``offset`` defaults to ``(1, 1)``: the published K is one-based
  (:data:`tomd_datasets.rig.PIXEL_ORIGIN`), and the paper subtracts (1, 1)
  after rounding. Pass ``(0, 0)`` for a zero-based K.
- Rounding defaults to ``"half_away"`` — halves go away from zero, like
  MATLAB's ``round`` (the one-based K says the authors' tool chain was
  MATLAB-flavoured). ``"half_even"`` (``numpy.rint``, banker's rounding) is
  available. The two differ only for coordinates exactly on a half pixel.
- The depth written is the camera-frame ``z'`` (not the Euclidean range), as
  float32 metres; 0 means "no point".
- Dropped points: ``z' ≤ 0`` (behind or on the camera plane), exact all-zero
  points (the OS1's "no return" marker; they would otherwise land at the
  projection of ``t``), points with NaN/inf coordinates, and points whose pixel
  falls outside the image.
- Arithmetic is float64 throughout, whatever the input dtype, in the same
  operation order in every code path here, so the fast and the reference
  implementation agree bit for bit.

Speed. :func:`project_to_depth` works through the cloud in chunks (small,
cache-resident scratch buffers, reused, every operation writing into them):
camera z and x and the column ``u`` for every point, then the row ``v``, the
rounding and the exact bounds only for the points in front of the camera whose
``u`` is within half a pixel of the image (about a quarter of a 360° scan).
Duplicates are resolved without sorting: the float32 depth's bit pattern is
monotone in the depth, so ``0x7F800000 − bits(z)`` is a positive key that a
``np.maximum.at`` z-buffer on a zeroed int32 image keeps for the nearest point;
the winners' bits are then written back in place, and the buffer, viewed as
float32, is the map. ``_project_reference`` (all points, lexsort by pixel then
depth) is the oracle and the benchmark baseline.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import GeometryError
from tomd_datasets.rig import PIXEL_ORIGIN, Calibration

__all__ = [
    "DEFAULT_OFFSET",
    "ProjectedPoints",
    "Rounding",
    "project_points",
    "project_to_depth",
]

#: How ``round`` treats exact halves: ``"half_away"`` (MATLAB) or ``"half_even"`` (numpy).
Rounding = Literal["half_away", "half_even"]

#: The paper's ``− (1, 1)``: the published K has the top-left pixel centre at (1, 1).
DEFAULT_OFFSET: tuple[int, int] = (int(PIXEL_ORIGIN), int(PIXEL_ORIGIN))

# Largest finite float32 bit pattern + 1. For a positive finite float32 z, the
# bit pattern read as int32 grows with z, so ``_INF_BITS − bits(z)`` is a
# positive key that *shrinks* with z: a max-reduction on a zero-initialised
# buffer then keeps the nearest point, and 0 stays "empty".
_INF_BITS = np.int32(0x7F800000)

Float64Array = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class ProjectedPoints(NamedTuple):
    """Per-point projection result, in the input's point order (all shape ``(N,)``).

    Attributes:
        u: pixel column after rounding and offset (int64; meaningful where ``valid``).
        v: pixel row after rounding and offset (int64; meaningful where ``valid``).
        z: camera-frame depth ``z'`` in metres (float64; NaN where not computable).
        valid: True where the point lands inside the image with ``z' > 0``.
    """

    u: IntArray
    v: IntArray
    z: Float64Array
    valid: BoolArray


# -- input checks ------------------------------------------------------------------


def _checked_points(xyz: npt.ArrayLike) -> npt.NDArray[np.floating]:
    """Validate a cloud and return it as an ``(N, 3)`` float array (its own dtype)."""
    arr = np.asarray(xyz)
    if arr.dtype.fields is not None:
        raise GeometryError(
            "points must be a plain (N, 3) float array, got a structured array with fields "
            f"{list(arr.dtype.fields)}; stack the x, y, z fields first"
        )
    if not np.issubdtype(arr.dtype, np.floating):
        raise GeometryError(f"points must be a float array (metres), got dtype {arr.dtype}")
    if arr.ndim < 2 or arr.shape[-1] != 3:
        hint = " (take xyz[:, :3] of an x, y, z, intensity cloud)" if arr.ndim == 2 else ""
        raise GeometryError(f"points must have shape (N, 3), got {arr.shape}{hint}")
    if arr.dtype not in (np.float32, np.float64):
        arr = arr.astype(np.float64)  # float16 exactly; wider floats as the reference does
    return arr.reshape(-1, 3)


def _as_points(xyz: npt.ArrayLike) -> Float64Array:
    """Validate a cloud and return it as a C-contiguous ``(N, 3)`` float64 array."""
    return np.ascontiguousarray(_checked_points(xyz), dtype=np.float64)


def _check_size(size: tuple[int, int], name: str) -> tuple[int, int]:
    try:
        a, b = size
    except (TypeError, ValueError) as err:
        raise GeometryError(f"{name} must be a pair of integers, got {size!r}") from err
    for val in (a, b):
        if isinstance(val, bool) or not isinstance(val, int | np.integer):
            raise GeometryError(f"{name} must be a pair of integers, got {size!r}")
    return int(a), int(b)


def _resolve(
    calib: Calibration,
    offset: tuple[int, int],
    image_size: tuple[int, int] | None,
    rounding: str,
) -> tuple[int, int, int, int]:
    if not isinstance(calib, Calibration):
        raise GeometryError(f"calib must be a Calibration, got {type(calib).__name__}")
    if rounding not in ("half_away", "half_even"):
        raise GeometryError(f"rounding must be 'half_away' or 'half_even', got {rounding!r}")
    ou, ov = _check_size(offset, "offset")
    width, height = _check_size(
        calib.image_size if image_size is None else image_size, "image_size"
    )
    if width <= 0 or height <= 0:
        raise GeometryError(f"image_size must be positive, got {width}x{height}")
    return ou, ov, width, height


# -- shared arithmetic (one definition, so both code paths round identically) --------


def _round(a: Float64Array, rounding: str) -> Float64Array:
    """Round to integers (as float64) with the chosen rule for exact halves.

    ``half_away`` is computed exactly as ``trunc(a) ± (|frac| ≥ 0.5)``: the
    subtraction ``a − trunc(a)`` is exact in binary floating point, unlike the
    common ``floor(a + 0.5)``, which rounds 0.49999999999999994 up to 1.
    """
    if rounding == "half_even":
        return np.rint(a)
    whole = np.trunc(a)
    frac = np.abs(a - whole)
    return whole + np.copysign((frac >= 0.5).astype(np.float64), a)


def _camera_z(p: npt.NDArray[np.floating], R: Float64Array, t: Float64Array) -> Float64Array:
    z: Float64Array = R[2, 0] * p[:, 0] + R[2, 1] * p[:, 1] + R[2, 2] * p[:, 2] + t[2]
    return z


def _pixels(
    p: npt.NDArray[np.floating], zc: Float64Array, calib: Calibration, rounding: str
) -> tuple[Float64Array, Float64Array]:
    """Rounded (u, v) before the offset, for points ``p`` whose camera z is ``zc``."""
    R, t, K = calib.R, calib.t, calib.K
    xc = R[0, 0] * p[:, 0] + R[0, 1] * p[:, 1] + R[0, 2] * p[:, 2] + t[0]
    yc = R[1, 0] * p[:, 0] + R[1, 1] * p[:, 1] + R[1, 2] * p[:, 2] + t[1]
    # Calibration guarantees K's last row is (0, 0, 1), so the homogeneous
    # divisor of K p' is z' itself.
    u = (K[0, 0] * xc + K[0, 1] * yc + K[0, 2] * zc) / zc
    v = (K[1, 1] * yc + K[1, 2] * zc) / zc
    return _round(u, rounding), _round(v, rounding)


# -- public API ----------------------------------------------------------------------


def project_points(
    xyz: npt.ArrayLike,
    calib: Calibration,
    *,
    offset: tuple[int, int] = DEFAULT_OFFSET,
    image_size: tuple[int, int] | None = None,
    rounding: Rounding = "half_away",
) -> ProjectedPoints:
    """Project every point and say where it lands (no z-buffer).

    Args:
        xyz: LiDAR-frame points in metres, shape ``(N, 3)`` (or ``(..., 3)``,
            flattened in C order), any float dtype.
        calib: the rig; ``calib.K`` must refer to ``image_size``.
        offset: subtracted from the rounded pixel (column, row); ``(1, 1)`` is
            the paper's, for the one-based published K.
        image_size: ``(width, height)`` of the target image; default
            ``calib.image_size``.
        rounding: ``"half_away"`` (default, MATLAB ``round``) or ``"half_even"``.

    Returns:
        :class:`ProjectedPoints` with one entry per input point.

    Raises:
        GeometryError: ``xyz`` is not a float ``(N, 3)`` array, or an argument
            has the wrong type or value.
    """
    ou, ov, width, height = _resolve(calib, offset, image_size, rounding)
    p = _as_points(xyz)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        zc = _camera_z(p, calib.R, calib.t)
        ur, vr = _pixels(p, zc, calib, rounding)
        ur -= ou
        vr -= ov
        no_return = (p[:, 0] == 0) & (p[:, 1] == 0) & (p[:, 2] == 0)
        # NaN fails every comparison, so non-finite points drop out here.
        valid = (
            (zc > 0)
            & np.isfinite(zc)
            & ~no_return
            & (ur >= 0)
            & (ur < width)
            & (vr >= 0)
            & (vr < height)
        )
    u = np.where(valid, ur, -1).astype(np.int64)
    v = np.where(valid, vr, -1).astype(np.int64)
    return ProjectedPoints(u=u, v=v, z=zc, valid=valid)


def project_to_depth(
    xyz: npt.ArrayLike,
    calib: Calibration,
    *,
    offset: tuple[int, int] = DEFAULT_OFFSET,
    image_size: tuple[int, int] | None = None,
    rounding: Rounding = "half_away",
) -> Float32Array:
    """The sparse depth map D_s of one cloud (see the module docstring).

    Args:
        xyz: LiDAR-frame points in metres, shape ``(N, 3)`` (or ``(..., 3)``,
            e.g. an organised ``(128, 2048, 3)`` scan), any float dtype. An
            empty cloud gives an all-zero map.
        calib: the rig; ``calib.K`` must refer to ``image_size`` (rescale with
            :meth:`Calibration.scaled` for another resolution).
        offset: subtracted from the rounded pixel (column, row); default (1, 1).
        image_size: ``(width, height)``; default ``calib.image_size``.
        rounding: ``"half_away"`` (default) or ``"half_even"``.

    Returns:
        ``(height, width)`` float32 array of camera-frame depth ``z'`` in metres,
        0 where no point landed; where several points share a pixel, the
        smallest ``z'``.

    Raises:
        GeometryError: bad shapes, dtypes or arguments.
    """
    ou, ov, width, height = _resolve(calib, offset, image_size, rounding)
    pts = _checked_points(xyz)
    frame = _Frame(calib, ou, ov, width, height, rounding)
    scratch = _Scratch(min(_CHUNK, pts.shape[0]))
    lins: list[IntArray] = []
    keys: list[npt.NDArray[np.int32]] = []
    # Chunks keep every temporary small and cache-resident; the scratch
    # buffers are reused from chunk to chunk instead of being allocated afresh.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for s in range(0, pts.shape[0], _CHUNK):
            found = _project_chunk(pts[s : s + _CHUNK], frame, scratch)
            if found is not None:
                lins.append(found[0])
                keys.append(found[1])
    # One int32 buffer serves as z-buffer and, reinterpreted, as the result.
    buf = np.zeros(height * width, dtype=np.int32)
    if not lins:
        return buf.view(np.float32).reshape(height, width)
    lin = np.concatenate(lins)
    key = np.concatenate(keys)
    # Unbuffered max-reduction: the result is independent of point order.
    np.maximum.at(buf, lin, key)
    # Every point of a pixel now reads the same winner, so this scatter writes
    # one value per pixel whatever the order of duplicates.
    buf[lin] = _INF_BITS - buf[lin]
    return buf.view(np.float32).reshape(height, width)


#: Points per chunk in :func:`project_to_depth` (its float64 temporaries: 128 kB each).
_CHUNK = 16384


class _Frame(NamedTuple):
    """What :func:`_project_chunk` needs of the rig and the image."""

    calib: Calibration
    ou: int
    ov: int
    width: int
    height: int
    rounding: str


class _Scratch:
    """Reused per-chunk buffers: the chunk's coordinates as contiguous float64 columns,
    camera z and x, the column ``u`` and a temporary, and two boolean masks."""

    def __init__(self, n: int) -> None:
        n = max(n, 1)
        self.cols = np.empty((3, n))
        self.work = np.empty((4, n))
        self.masks = np.empty((2, n), dtype=bool)


def _affine_into(
    cols: Float64Array, r: Float64Array, t: float, out: Float64Array, tmp: Float64Array
) -> None:
    """``out = r[0] * x + r[1] * y + r[2] * z + t``: the operations and their order of
    :func:`_camera_z` and :func:`_pixels`, so the float64 results are the same bits."""
    x, y, z = cols
    np.multiply(x, r[0], out=out)
    np.multiply(y, r[1], out=tmp)
    out += tmp
    np.multiply(z, r[2], out=tmp)
    out += tmp
    out += t


def _round_fast(a: Float64Array, rounding: str) -> Float64Array:
    """:func:`_round`'s integers in fewer passes (``np.rint``, then the exact halves fixed).

    ``a − rint(a)`` is exact (the two are within 0.5 of each other), so a tie is
    found exactly, and ``a ± 0.5`` is an integer, exactly, for those. ``±0`` and
    ``0`` may differ from :func:`_round`'s in sign only, which no pixel index sees.
    """
    r = np.rint(a)
    if rounding == "half_even":
        return r
    d = np.subtract(a, r)
    np.abs(d, out=d)
    ties = np.flatnonzero(d == 0.5)
    if ties.size:
        at = a[ties]
        r[ties] = at + np.copysign(0.5, at)
    return r


def _project_chunk(
    p: npt.NDArray[np.floating], frame: _Frame, scratch: _Scratch
) -> tuple[IntArray, npt.NDArray[np.int32]] | None:
    """Linear pixel index and z-buffer key of the points of ``p`` that land in the image.

    Arithmetic is float64 even for float32 ``p`` (the conversion is exact), with
    the operations of :func:`project_points` in their order, so the results
    match it bit for bit. Work on every point: camera z and x, and the column
    ``u``; a point behind the camera or whose ``u`` is more than half a pixel
    outside the image cannot land in it whatever the rounding, so the row
    ``v``, the rounding and the exact bounds are computed for the others only.
    """
    calib, ou, width = frame.calib, frame.ou, frame.width
    R, t, K = calib.R, calib.t, calib.K
    m = p.shape[0]
    cols = scratch.cols[:, :m]
    np.copyto(cols, p.T)
    zc, xc, u, tmp = scratch.work[:, :m]
    _affine_into(cols, R[2], t[2], zc, tmp)
    _affine_into(cols, R[0], t[0], xc, tmp)
    if K[0, 1] != 0:
        # a skewed K: u needs y' too (an unskewed K's 0 · y' adds ±0 or, for a
        # non-finite y', a NaN that the bounds on v reject anyway)
        _affine_into(cols, R[1], t[1], tmp, u)
        tmp *= K[0, 1]
        np.multiply(xc, K[0, 0], out=u)
        u += tmp
    else:
        np.multiply(xc, K[0, 0], out=u)
    np.multiply(zc, K[0, 2], out=tmp)
    u += tmp
    u /= zc
    near, cut = scratch.masks[:, :m]
    np.greater(zc, 0, out=near)  # False for NaN
    np.greater(u, ou - 1, out=cut)
    near &= cut
    np.less(u, width + ou, out=cut)
    near &= cut
    cand = np.flatnonzero(near)
    if cand.size == 0:
        return None
    return _finish_chunk(p, cols[:, cand], zc[cand], u[cand], cand, frame)


def _finish_chunk(
    p: npt.NDArray[np.floating],
    cols: Float64Array,
    zq: Float64Array,
    uq: Float64Array,
    cand: IntArray,
    frame: _Frame,
) -> tuple[IntArray, npt.NDArray[np.int32]] | None:
    """:func:`_project_chunk` for its candidates ``cand`` (coordinates ``cols``, camera z
    ``zq``, column ``uq``): the row, the rounding, the exact bounds, the keys."""
    calib, ou, ov, width, height = frame.calib, frame.ou, frame.ov, frame.width, frame.height
    R, t, K = calib.R, calib.t, calib.K
    yc = np.empty_like(zq)
    tmp = np.empty_like(zq)
    _affine_into(cols, R[1], t[1], yc, tmp)
    v = np.multiply(yc, K[1, 1], out=yc)
    np.multiply(zq, K[1, 2], out=tmp)
    v += tmp
    v /= zq
    ur = _round_fast(uq, frame.rounding)
    vr = _round_fast(v, frame.rounding)
    ur -= ou
    vr -= ov
    # Bounds tested on the float values (before any cast) so that huge or
    # NaN coordinates cannot overflow an integer conversion.
    keep = (ur >= 0) & (ur < width) & (vr >= 0) & (vr < height) & (zq < np.inf)
    # An all-zero ("no return") point has z' == t_z exactly; test only those.
    suspects = np.flatnonzero(zq == t[2])
    if suspects.size:
        keep[suspects[~np.any(p[cand[suspects]] != 0, axis=1)]] = False
    sel = np.flatnonzero(keep)
    if sel.size == 0:
        return None
    vr *= width
    vr += ur  # an integer below 2**31: exact in float64
    lin = vr[sel].astype(np.int64)
    key = _INF_BITS - zq[sel].astype(np.float32).view(np.int32)
    return lin, key


def _project_reference(
    xyz: npt.ArrayLike,
    calib: Calibration,
    *,
    offset: tuple[int, int] = DEFAULT_OFFSET,
    image_size: tuple[int, int] | None = None,
    rounding: Rounding = "half_away",
) -> Float32Array:
    """Straightforward D_s: project all points, then a sort-based z-buffer.

    The test oracle and benchmark baseline for :func:`project_to_depth`. Sorts
    the valid points by (pixel, depth) and keeps the first of each pixel, which
    is the nearest by construction (no reliance on the order of duplicate
    writes in a numpy scatter).
    """
    _, _, width, height = _resolve(calib, offset, image_size, rounding)
    proj = project_points(xyz, calib, offset=offset, image_size=image_size, rounding=rounding)
    out = np.zeros((height, width), dtype=np.float32)
    lin = proj.v[proj.valid] * width + proj.u[proj.valid]
    z = proj.z[proj.valid]
    if lin.size == 0:
        return out
    order = np.lexsort((z, lin))
    lin_s = lin[order]
    first = np.ones(lin_s.size, dtype=bool)
    first[1:] = lin_s[1:] != lin_s[:-1]
    out.reshape(-1)[lin_s[first]] = z[order][first].astype(np.float32)
    return out
