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

Speed. :func:`project_to_depth` is one compiled pass over the cloud
(:mod:`tomd_datasets.geometry._zbuffer`, numba): the same float64 operations
in the same order, and a z-buffer on the float32 depth's bit pattern, which is
monotone in the depth, so no sort is needed. ``_project_reference`` (all
points with numpy, lexsort by pixel then depth) is the oracle and the
benchmark baseline.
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
    # numba (compiled on first use, cached on disk) only where a map is made
    from tomd_datasets.geometry._zbuffer import zbuffer

    ou, ov, width, height = _resolve(calib, offset, image_size, rounding)
    pts = np.ascontiguousarray(_checked_points(xyz))
    buf = np.zeros(height * width, dtype=np.int32)
    if pts.shape[0]:
        zbuffer(
            pts,
            np.ascontiguousarray(calib.R, dtype=np.float64),
            np.ascontiguousarray(calib.t, dtype=np.float64),
            np.ascontiguousarray(calib.K, dtype=np.float64),
            ou,
            ov,
            width,
            height,
            rounding == "half_away",
            buf,
            np.empty(pts.shape[0], dtype=np.int64),
        )
    return buf.view(np.float32).reshape(height, width)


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
