"""rg chromaticity and the early-fusion rgD stacks (paper section IV, eq. chromaticity).

``r = R / (R + G + B)``, ``g = G / (R + G + B)``, and 0 for both where
``R + G + B = 0`` (black pixels, where chromaticity is undefined). ``b`` is
dropped because ``r + g + b = 1``. The stacks ``rgD_s`` / ``rgD_d`` are
``[r, g, D]`` with D the sparse or dense depth **in metres, unnormalised**:
scaling depth for a network is the model's input transform, not the
dataset's, so the stored value keeps its physical meaning.

Channel order matters: the input is **RGB**. Images decoded with OpenCV are
BGR; convert them first (``img[..., ::-1]``) or pass ``order="bgr"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import GeometryError

__all__ = ["rg_chromaticity", "rg_chromaticity_into", "rg_planes_into", "rgd_stack"]

Float32Array = npt.NDArray[np.float32]


def _as_colour(rgb: npt.ArrayLike) -> npt.NDArray[np.generic]:
    arr = np.asarray(rgb)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise GeometryError(f"image must be (H, W, 3) colour (or RGBA), got shape {arr.shape}")
    if arr.dtype.kind not in "uif" or arr.dtype == np.bool_:
        raise GeometryError(f"image must be a numeric array, got dtype {arr.dtype}")
    if arr.dtype.kind == "i" and arr.size and int(arr.min()) < 0:
        raise GeometryError("image has negative intensities")
    if arr.dtype.kind == "f" and arr.size and not (np.all(np.isfinite(arr)) and arr.min() >= 0):
        raise GeometryError("float image must be finite and non-negative")
    return arr[:, :, :3]


def rg_chromaticity(rgb: npt.ArrayLike, *, order: Literal["rgb", "bgr"] = "rgb") -> Float32Array:
    """rg chromaticity of a colour image.

    Args:
        rgb: ``(H, W, 3)`` image (an alpha channel, if present, is ignored),
            uint8 or any non-negative numeric dtype; the result does not depend
            on the intensity scale.
        order: channel order of ``rgb``: ``"rgb"`` (default) or ``"bgr"``
            (OpenCV's).

    Returns:
        ``(H, W, 2)`` float32 ``[r, g]``, each in [0, 1]; 0 where R + G + B = 0.

    Raises:
        GeometryError: not an ``(H, W, 3|4)`` numeric image, or negative /
            non-finite values.
    """
    if order not in ("rgb", "bgr"):
        raise GeometryError(f"order must be 'rgb' or 'bgr', got {order!r}")
    arr = _as_colour(rgb)
    ri, bi = (0, 2) if order == "rgb" else (2, 0)
    # float64 sums: exact for uint8/uint16, so r and g are correctly rounded
    # quotients of the integer values.
    red = arr[:, :, ri].astype(np.float64)
    green = arr[:, :, 1].astype(np.float64)
    total = red + green + arr[:, :, bi].astype(np.float64)
    # Where the sum is 0 every channel is 0 (values are non-negative), so
    # skipping those pixels leaves r = g = 0 there.
    lit = total > 0
    np.divide(red, total, out=red, where=lit)
    np.divide(green, total, out=green, where=lit)
    out = np.empty((*arr.shape[:2], 2), dtype=np.float32)
    out[:, :, 0] = red
    out[:, :, 1] = green
    return out


def rg_chromaticity_into(rgb: npt.NDArray[np.uint8], out: Float32Array) -> None:
    """rg chromaticity of an RGB uint8 image, written as planes ``out[0]`` (r), ``out[1]`` (g).

    The fast form for loaders, which want channel-first tensors: the values
    equal :func:`rg_chromaticity`'s (float64 quotients rounded to float32),
    since the channel sums are exact integers in float32 and a float32 quotient
    of exact operands is the correctly rounded one, which rounding a float64
    quotient also gives (53 ≥ 2·24 + 2 bits). No checks beyond the shapes.

    Args:
        rgb: ``(H, W, 3)`` uint8, RGB order.
        out: float32 array of shape ``(C, H, W)``, ``C ≥ 2``; planes 0 and 1 are written.

    Raises:
        GeometryError: ``rgb`` is not ``(H, W, 3)`` uint8 or ``out`` does not fit it.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise GeometryError(f"image must be (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
    if (
        out.dtype != np.float32
        or out.ndim != 3
        or out.shape[0] < 2
        or out.shape[1:] != rgb.shape[:2]
    ):
        raise GeometryError(
            f"out must be float32 (C>=2, {rgb.shape[0]}, {rgb.shape[1]}), "
            f"got {out.dtype} {out.shape}"
        )
    red, green, blue = (np.asarray(p, np.uint8) for p in cv2.split(rgb))
    rg_planes_into(red, green, blue, [out])


def rg_planes_into(
    red: npt.NDArray[np.uint8],
    green: npt.NDArray[np.uint8],
    blue: npt.NDArray[np.uint8],
    outs: Sequence[Float32Array],
    *,
    total: Float32Array | None = None,
) -> None:
    """:func:`rg_chromaticity_into` from an image's colour planes (each ``(H, W)`` uint8),
    into planes 0 and 1 of each array of ``outs``.

    For a loader that has the planes already (the channel-first ``rgb``
    tensor): the same values, without splitting the image again; several
    outputs (both rgD stacks) are each divided into, faster than copying
    the planes over. The planes must be C-contiguous;
    :func:`rg_chromaticity_into` checks ``out``, this does not. ``total``: a
    C-contiguous ``(H, W)`` float32 array to hold ``R + G + B`` (overwritten),
    instead of fresh memory each time.
    """
    # OpenCV's float32 add and divide are IEEE operations on the exact integer
    # operands (all 2^24 colours checked against rg_chromaticity), ~3.7x
    # faster on one core than numpy's, which converts each plane first.
    if total is None:
        total = np.empty(red.shape, np.float32)
    cv2.add(red, green, dst=total, dtype=cv2.CV_32F)
    cv2.add(total, blue, dst=total, dtype=cv2.CV_32F)
    # where R + G + B = 0 every channel is 0: dividing by 1 there gives r = g = 0
    # (OpenCV's max against a scalar: a fifth of the time of numpy's)
    cv2.max(total, 1.0, dst=total)
    for plane, channel in ((o[c], p) for o in outs for c, p in ((0, red), (1, green))):
        if plane.flags.c_contiguous:
            cv2.divide(channel, total, dst=plane, dtype=cv2.CV_32F)
        else:  # OpenCV would write a new array, not into a strided view
            np.divide(channel, total, out=plane)


def rgd_stack(
    rgb: npt.ArrayLike,
    depth: npt.ArrayLike,
    *,
    order: Literal["rgb", "bgr"] = "rgb",
) -> Float32Array:
    """The early-fusion input ``[r, g, D]`` (rgD_s or rgD_d).

    Args:
        rgb: ``(H, W, 3)`` colour image (see :func:`rg_chromaticity`).
        depth: ``(H, W)`` (or ``(H, W, 1)``) depth in metres, 0 = no depth;
            NaN is not allowed (0 is the "no depth" marker throughout).
        order: channel order of ``rgb``.

    Returns:
        ``(H, W, 3)`` float32: r, g in [0, 1] and depth in metres, as given.

    Raises:
        GeometryError: bad shapes or dtypes, image and depth of different
            sizes, or non-finite / negative depth.
    """
    chroma = rg_chromaticity(rgb, order=order)
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise GeometryError(f"depth must be (H, W), got shape {d.shape}")
    if d.dtype.kind not in "uif" or d.dtype == np.bool_:
        raise GeometryError(f"depth must be numeric (metres), got dtype {d.dtype}")
    if d.shape != chroma.shape[:2]:
        raise GeometryError(
            f"depth is {d.shape[1]}x{d.shape[0]} but the image is "
            f"{chroma.shape[1]}x{chroma.shape[0]}"
        )
    d32 = d.astype(np.float32, copy=False)
    if d32.size and not (np.all(np.isfinite(d32)) and d32.min() >= 0):
        raise GeometryError("depth must be finite and non-negative (0 = no depth)")
    out = np.empty((*chroma.shape[:2], 3), dtype=np.float32)
    out[:, :, :2] = chroma
    out[:, :, 2] = d32
    return out
