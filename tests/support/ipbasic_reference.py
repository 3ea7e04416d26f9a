"""IP_Basic as published, whole image and step by step: the oracle for
``tomd_datasets.geometry.completion`` (bit-identical) and the baseline of
``benchmarks/bench_geometry.py``.

Ku, Harakeh and Waslander, "In Defense of Classical Image Processing: Fast
Depth Completion on the CPU", CRV 2018 (MIT licence). The library's banded
versions must equal these on every input.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.geometry.completion import (
    _CROSS_3,
    _CROSS_5,
    _CROSS_7,
    _DIAMOND_5,
    _EPS32,
    _FULL_5,
    _FULL_7,
    _FULL_9,
    _FULL_31,
    _MED_MAX,
    _MULTI_FILL_ITERATIONS,
    _NEAR_MAX,
    DEFAULT_MAX_DEPTH,
    BlurType,
    _as_depth,
    _check_options,
)

__all__ = ["fill_in_fast_reference", "fill_in_multiscale_reference"]

_cv: Any = cv2
Float32Array = npt.NDArray[np.float32]


# -- shared steps ---------------------------------------------------------------------


def _invert_reference(depth: Float32Array, max_depth: float) -> Float32Array:
    """``max_depth − min(d, max_depth)`` where ``d > 0.1``, else 0 (float32)."""
    md = np.float32(max_depth)
    out = np.zeros_like(depth)
    valid = depth > _EPS32
    out[valid] = md - np.minimum(depth[valid], md)
    return out


def _uninvert_reference(inv: Float32Array, max_depth: float) -> Float32Array:
    md = np.float32(max_depth)
    out = np.zeros_like(inv)
    valid = inv > _EPS32
    out[valid] = md - inv[valid]
    return out


# -- reference implementations (whole image, steps as described) ------------------------


def _fill_empty_reference(img: Float32Array, source: Float32Array) -> None:
    empty = img < _EPS32
    img[empty] = source[empty]


def _extend_columns_up_reference(img: Float32Array) -> None:
    top = np.argmax(img > _EPS32, axis=0)
    values = img[top, np.arange(img.shape[1])]
    for col in range(img.shape[1]):
        img[: top[col], col] = values[col]


def fill_in_fast_reference(
    depth: npt.ArrayLike,
    *,
    max_depth: float = DEFAULT_MAX_DEPTH,
    extrapolate: bool = False,
    blur_type: BlurType = "bilateral",
) -> Float32Array:
    """Whole-image ``fill_in_fast``, step by step: the oracle for :func:`fill_in_fast`."""
    md = _check_options(max_depth, blur_type)
    inv = _invert_reference(_as_depth(depth), md)
    inv = _cv.dilate(inv, _DIAMOND_5)
    inv = _cv.morphologyEx(inv, _cv.MORPH_CLOSE, _FULL_5)
    _fill_empty_reference(inv, _cv.dilate(inv, _FULL_7))
    if extrapolate:
        _extend_columns_up_reference(inv)
        _fill_empty_reference(inv, _cv.dilate(inv, _FULL_31))
    inv = _cv.medianBlur(inv, 5)
    if blur_type == "bilateral":
        inv = _cv.bilateralFilter(inv, 5, 1.5, 2.0)
    else:
        valid = inv > _EPS32
        blurred = _cv.GaussianBlur(inv, (5, 5), 0)
        inv[valid] = blurred[valid]
    return _uninvert_reference(inv, md)


def fill_in_multiscale_reference(
    depth: npt.ArrayLike,
    *,
    max_depth: float = DEFAULT_MAX_DEPTH,
    extrapolate: bool = False,
    blur_type: BlurType = "bilateral",
) -> Float32Array:
    """Whole-image ``fill_in_multiscale``, step by step: oracle for :func:`fill_in_multiscale`."""
    md = _check_options(max_depth, blur_type)
    d = _as_depth(depth)
    near = (d > _EPS32) & (d <= _NEAR_MAX)
    med = (d > _NEAR_MAX) & (d <= _MED_MAX)
    far = d > _MED_MAX
    s1 = _invert_reference(d, md)

    dil_far = _cv.dilate(s1 * far, _CROSS_3)
    dil_med = _cv.dilate(s1 * med, _CROSS_5)
    dil_near = _cv.dilate(s1 * near, _CROSS_7)
    s2 = s1.copy()
    for dil in (dil_far, dil_med, dil_near):  # far first, so nearer bins overwrite
        hit = dil > _EPS32
        s2[hit] = dil[hit]

    s3 = _cv.morphologyEx(s2, _cv.MORPH_CLOSE, _FULL_5)

    s4 = s3.copy()
    blurred = _cv.medianBlur(s3, 5)
    valid = s3 > _EPS32
    s4[valid] = blurred[valid]

    top = np.argmax(s4 > _EPS32, axis=0)
    top_mask = np.arange(d.shape[0])[:, None] >= top[None, :]
    empty = (s4 <= _EPS32) & top_mask
    dilated = _cv.dilate(s4, _FULL_9)
    s5 = s4.copy()
    s5[empty] = dilated[empty]

    s6 = s5.copy()
    if extrapolate:
        _extend_columns_up_reference(s6)
        top_mask = np.ones(d.shape, dtype=bool)
    else:
        top = np.argmax(s5 > _EPS32, axis=0)
        top_mask = np.arange(d.shape[0])[:, None] >= top[None, :]

    s7 = s6
    for _ in range(_MULTI_FILL_ITERATIONS):
        empty = (s7 < _EPS32) & top_mask
        dilated = _cv.dilate(s7, _FULL_5)
        s7[empty] = dilated[empty]

    blurred = _cv.medianBlur(s7, 5)
    valid = (s7 > _EPS32) & top_mask
    s7[valid] = blurred[valid]

    if blur_type == "gaussian":
        blurred = _cv.GaussianBlur(s7, (5, 5), 0)
        valid = (s7 > _EPS32) & top_mask
        s7[valid] = blurred[valid]
    else:
        # As published: the bilateral result is written where pixels were
        # valid *before* the median (the Gaussian branch re-tests after it).
        blurred = _cv.bilateralFilter(s7, 5, 0.5, 2.0)
        s7[valid] = blurred[valid]
    return _uninvert_reference(s7, md)
