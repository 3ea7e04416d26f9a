"""Dense depth D_d: IP_Basic depth completion (Ku, Harakeh & Waslander, CRV 2018).

Written from the paper's and CONTEXT's description of the two IP_Basic
variants; the step list is in each function's docstring. Shared conventions:

- Input: an ``(H, W)`` float depth map in metres (D_s), 0 = empty. A pixel is
  *valid* when its depth is > 0.1 m; NaN and values ≤ 0.1 count as empty.
- Depths are clipped to ``max_depth`` (default 100 m) and inverted as
  ``max_depth − d`` before the morphology, so that a max-filter (dilation)
  prefers *near* points, and inverted back afterwards. A depth at or beyond
  ``max_depth`` inverts to 0 and is therefore treated as empty; the largest
  depth that can come out is ``max_depth − 0.1``.
- Every threshold is IP_Basic's 0.1 compared in float32 (the dtype of the
  whole computation).
- Output: ``(H, W)`` float32 metres, 0 where nothing was filled. Unlike the
  published code, pixels whose inverted value ends at or below 0.1 are written
  as 0, not left as a meaningless "depth" of ≤ 0.1 m; input values in
  (0, 0.1] are ignored rather than carried along; and the input is never
  modified in place. Everything else follows the published steps, including
  their quirks: fill_in_fast's bilateral filter runs over the whole image
  (empty pixels included), the masked Gaussian averages empty neighbours into
  the rim of the filled region, and fill_in_multiscale's bilateral result is
  written where pixels were valid before its last median.

Speed. The LiDAR covers only a band of the image rows (its 45° vertical field
of view against the camera's ~72°; more near the left and right edges, where
lines of constant elevation curve up and down). Every step is a local filter
of known radius, or a column-wise "top-most valid pixel" rule, and maps an
all-zero neighbourhood to zero, so the result outside the band plus the sum
of the radii is exactly zero and the band can be processed alone. With
extrapolation the region above the data is constant down each column, so the
selection filters (dilations, medians) run only from just above the data and
are replicated upward. Masked steps use OpenCV's masked copies on uint8 masks
instead of numpy boolean indexing; the repeated hole-filling dilations run
only on the rows that still hold fillable holes; and large temporaries live
in per-thread scratch buffers reused across calls (:func:`clear_scratch`
frees them), because first-touch page faults on fresh multi-megabyte arrays
cost as much as a filter pass on a virtual machine.

Results are bit-identical to the straightforward whole-image versions kept
with the tests (``tests/support/ipbasic_reference.py``), the test oracle and
the benchmark baseline. (OpenCV's bilateral filter depends on the
image's global min/max, which the band preserves, and rounds the first two
rows' corner pixels differently, which is why the blurs always run at the
rows where the whole-image computation has them.)
"""

from __future__ import annotations

import threading
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import GeometryError

# OpenCV's stubs reject scalar operands (``compare(img, 0.1, ...)``,
# ``subtract(100.0, img)``) that the library accepts; an untyped alias keeps
# mypy out of that disagreement. Results are typed where they are used.
_cv: Any = cv2

__all__ = [
    "DEFAULT_MAX_DEPTH",
    "BlurType",
    "clear_scratch",
    "fill_in_fast",
    "fill_in_multiscale",
]

BlurType = Literal["bilateral", "gaussian"]
Float32Array = npt.NDArray[np.float32]
UInt8Array = npt.NDArray[np.uint8]
IntArray = npt.NDArray[np.intp]

#: IP_Basic's inversion depth (metres).
DEFAULT_MAX_DEPTH: float = 100.0

# IP_Basic's validity threshold, as the float32 value every comparison uses.
_EPS32 = np.float32(0.1)
_EPS = float(_EPS32)

# Multiscale depth bins (metres): near ≤ 15 < medium ≤ 30 < far.
_NEAR_MAX = 15.0
_MED_MAX = 30.0


def _full(n: int) -> UInt8Array:
    return np.ones((n, n), dtype=np.uint8)


def _cross(n: int) -> UInt8Array:
    k = np.zeros((n, n), dtype=np.uint8)
    k[n // 2, :] = 1
    k[:, n // 2] = 1
    return k


def _diamond(n: int) -> UInt8Array:
    r = n // 2
    yy, xx = np.mgrid[0:n, 0:n]
    k: UInt8Array = (np.abs(yy - r) + np.abs(xx - r) <= r).astype(np.uint8)
    return k


_FULL_5 = _full(5)
_FULL_7 = _full(7)
_FULL_9 = _full(9)
_FULL_31 = _full(31)
_CROSS_3 = _cross(3)
_CROSS_5 = _cross(5)
_CROSS_7 = _cross(7)
_DIAMOND_5 = _diamond(5)

# Row radius of influence of each pipeline section (sum of its kernels' radii).
# fill_in_fast: diamond 2 + close (2 + 2) + 7x7 fill 3 ...
_FAST_PRE = 2 + 4 + 3
# ... then [31x31 fill 15] + median 2 + bilateral/Gaussian 2.
_FAST_POST = 2 + 2
_FAST_EXTRA = 15
# fill_in_multiscale: near cross 3 + close 4 + median 2 + 9x9 fill 4 ...
_MULTI_PRE = 3 + 4 + 2 + 4
# ... then six 5x5 fills 12 + median 2 + blur 2.
_MULTI_POST = 12 + 2 + 2

_MULTI_FILL_ITERATIONS = 6

# Largest accepted max_depth (metres); float32 spacing there is < 0.001 m.
_MAX_MAX_DEPTH = 10_000.0

# Rows per block when searching the rows that hold data.
_SCAN_BLOCK = 64


# -- input checks ---------------------------------------------------------------------


def _as_depth(depth: npt.ArrayLike) -> Float32Array:
    """Validate a depth map; return it as C-contiguous float32 (no copy if already so)."""
    arr = np.asarray(depth)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise GeometryError(f"depth must be a 2-D (H, W) map, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise GeometryError(
            f"depth must be a float map in metres, got dtype {arr.dtype} "
            "(a KITTI-style uint16 PNG stores metres x 256: divide by 256 first)"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise GeometryError(f"depth map is empty (shape {arr.shape})")
    return np.ascontiguousarray(arr, dtype=np.float32)


def _check_options(max_depth: float, blur_type: str) -> float:
    try:
        md = float(max_depth)
    except (TypeError, ValueError) as err:
        raise GeometryError(f"max_depth must be a number, got {max_depth!r}") from err
    # The upper bound keeps float32 resolution at max_depth far finer than the
    # 0.1 validity threshold (the inversion must not round a valid depth away).
    if not (np.isfinite(md) and 1.0 < md <= _MAX_MAX_DEPTH):
        raise GeometryError(
            f"max_depth must be a depth in (1, {_MAX_MAX_DEPTH:g}] metres, got {max_depth!r}"
        )
    if blur_type not in ("bilateral", "gaussian"):
        raise GeometryError(f"blur_type must be 'bilateral' or 'gaussian', got {blur_type!r}")
    return md


# -- fast implementations ------------------------------------------------------------------


class _Scratch(threading.local):
    """Per-thread scratch buffers, kept between calls.

    A fresh multi-megabyte array costs one page fault per 4 KiB page on first
    touch, which on a virtual machine can cost as much as the filtering
    itself; reusing a few buffers avoids that. Each buffer grows to the
    largest request seen and is handed out as a contiguous ``(rows, width)``
    view of its leading part.
    """

    def __init__(self) -> None:
        self.buffers: dict[tuple[str, int], npt.NDArray[np.generic]] = {}

    def get(self, kind: str, slot: int, rows: int, width: int) -> npt.NDArray[np.generic]:
        dtype = np.float32 if kind == "f" else np.uint8
        need = rows * width
        buf = self.buffers.get((kind, slot))
        if buf is None or buf.size < need:
            buf = np.empty(need, dtype=dtype)
            self.buffers[(kind, slot)] = buf
        return buf[:need].reshape(rows, width)

    def f(self, slot: int, rows: int, width: int) -> Float32Array:
        return self.get("f", slot, rows, width)  # type: ignore[return-value]

    def m(self, slot: int, rows: int, width: int) -> UInt8Array:
        return self.get("m", slot, rows, width)  # type: ignore[return-value]


_SCRATCH = _Scratch()


def clear_scratch() -> None:
    """Free the calling thread's scratch buffers (a few frames' worth of memory).

    :func:`fill_in_fast` and :func:`fill_in_multiscale` keep them between calls
    for speed; call this in a long-lived process that is done completing depth.
    """
    _SCRATCH.buffers.clear()


def _data_rows(d: Float32Array, max_depth: float) -> tuple[int, int] | None:
    """Rows [first, end) holding a depth that inverts to a nonzero value (0.1 < d < max).

    Scans blocks of rows inwards from the top and from the bottom and stops at
    the first block with data, so the empty rows are the only ones read twice.
    """
    lo = float(np.nextafter(_EPS32, np.float32(np.inf)))
    hi = float(np.nextafter(np.float32(max_depth), np.float32(0)))
    height, width = d.shape
    step = _SCAN_BLOCK
    mask = _SCRATCH.m(0, min(step, height), width)

    def rows_with_data(r0: int, r1: int) -> npt.NDArray[np.intp]:
        m = mask[: r1 - r0]
        _cv.inRange(d[r0:r1], lo, hi, dst=m)  # inclusive bounds, float32-exact
        return np.flatnonzero(m.any(axis=1))

    first = -1
    for r0 in range(0, height, step):
        hits = rows_with_data(r0, min(height, r0 + step))
        if hits.size:
            first = r0 + int(hits[0])
            break
    if first < 0:
        return None
    for r1 in range(height, first, -step):
        r0 = max(first, r1 - step)
        hits = rows_with_data(r0, r1)
        if hits.size:
            return first, r0 + int(hits[-1]) + 1
    raise AssertionError("unreachable: the first data row was found")  # pragma: no cover


def _invert_into(d: Float32Array, max_depth: float, out: Float32Array, tmp: Float32Array) -> None:
    """``out = max_depth − min(d, max_depth)`` where ``d > 0.1``, else 0 (as the reference).

    Five unmasked passes beat a mask plus a masked subtraction: zero what is
    not valid (NaN survives ``threshold``, hence ``patchNaNs``), clip,
    subtract (empty pixels become exactly ``max_depth``, which no valid pixel
    can reach), and zero the values above the largest float32 below it.
    """
    _cv.threshold(d, _EPS, 0, _cv.THRESH_TOZERO, dst=tmp)
    _cv.patchNaNs(tmp, 0)
    _cv.min(tmp, max_depth, dst=tmp)
    _cv.subtract(max_depth, tmp, dst=out)
    below = float(np.nextafter(np.float32(max_depth), np.float32(0)))
    _cv.threshold(out, below, 0, _cv.THRESH_TOZERO_INV, dst=out)


def _uninvert_into(inv: Float32Array, max_depth: float, out: Float32Array) -> None:
    """Write ``max_depth − inv`` where ``inv > 0.1`` into ``out`` (already zero)."""
    mask = _SCRATCH.m(1, inv.shape[0], inv.shape[1])
    _cv.compare(inv, _EPS, _cv.CMP_GT, dst=mask)
    _cv.subtract(max_depth, inv, out, mask=mask)


def _nonzero_span(flags: npt.ArrayLike) -> tuple[int, int] | None:
    """First and one-past-last index where a 1-D array is nonzero, or None."""
    idx = np.flatnonzero(flags)
    if idx.size == 0:
        return None
    return int(idx[0]), int(idx[-1]) + 1


def _below_top(img: Float32Array, out: UInt8Array) -> UInt8Array:
    """0/1 mask of the pixels at or below each column's top-most valid (> 0.1) pixel.

    A column without a valid pixel is all ones (``argmax`` of all-False is 0),
    as in the reference.
    """
    valid = _SCRATCH.m(1, img.shape[0], img.shape[1])
    _cv.compare(img, _EPS, _cv.CMP_GT, dst=valid)
    top = np.argmax(valid, axis=0)
    np.greater_equal(np.arange(img.shape[0])[:, None], top[None, :], out=out.view(np.bool_))
    return out


def _fill_from_dilation(
    img: Float32Array, kernel: UInt8Array, eligible: UInt8Array | None = None
) -> None:
    """In place: pixels below 0.1 (and ``eligible``) take the dilation's value.

    Only the rows holding such pixels, plus the kernel radius, are dilated: a
    dilation is local, so its values there equal the whole-image dilation's.
    """
    rows, width = img.shape
    empty = _SCRATCH.m(2, rows, width)
    _cv.compare(img, _EPS, _cv.CMP_LT, dst=empty)
    if eligible is not None:
        _cv.bitwise_and(empty, eligible, dst=empty)
    span = _nonzero_span(empty.any(axis=1))
    if span is None:
        return
    r = kernel.shape[0] // 2
    a, b = max(0, span[0] - r), min(rows, span[1] + r)
    dilated = _cv.dilate(img[a:b], kernel, dst=_SCRATCH.f(3, b - a, width))
    lo, hi = span[0] - a, span[1] - a
    _cv.copyTo(dilated[lo:hi], empty[span[0] : span[1]], img[span[0] : span[1]])


def _extend_columns_up(img: Float32Array) -> None:
    """In place: the rows above each column's top valid pixel take that pixel's value.

    Columns without a valid pixel are left as they are.
    """
    valid = _SCRATCH.m(1, img.shape[0], img.shape[1])
    _cv.compare(img, _EPS, _cv.CMP_GT, dst=valid)
    top = np.argmax(valid, axis=0)
    reach = int(top.max())
    if reach == 0:
        return
    values = img[top, np.arange(img.shape[1])]
    head = img[:reach]
    above = np.less(np.arange(reach)[:, None], top[None, :])
    np.copyto(head, np.broadcast_to(values, head.shape), where=above)


def _fast_local(inv: Float32Array, work: Float32Array) -> None:
    """fill_in_fast's local part, in place on ``inv``: diamond dilation, closing, 7×7 fill."""
    _cv.dilate(inv, _DIAMOND_5, dst=work)
    _cv.morphologyEx(work, _cv.MORPH_CLOSE, _FULL_5, dst=inv)
    empty = _SCRATCH.m(2, inv.shape[0], inv.shape[1])
    _cv.compare(inv, _EPS, _cv.CMP_LT, dst=empty)
    _cv.dilate(inv, _FULL_7, dst=work)
    _cv.copyTo(work, empty, inv)


def _fast_blur(img: Float32Array, work: Float32Array, blur_type: str) -> Float32Array:
    """fill_in_fast's final blur of ``img``; returns the buffer holding the result."""
    if blur_type == "bilateral":
        _cv.bilateralFilter(img, 5, 1.5, 2.0, dst=work)
        return work
    valid = _SCRATCH.m(2, img.shape[0], img.shape[1])
    _cv.compare(img, _EPS, _cv.CMP_GT, dst=valid)
    _cv.GaussianBlur(img, (5, 5), 0, dst=work)
    _cv.copyTo(work, valid, img)
    return img


def _tail_rows(
    stage: Float32Array, offset: int, height: int, radius: int
) -> tuple[int, int] | None:
    """Rows [start, end) that the post-extrapolation filters (total ``radius``) must see.

    ``stage`` holds image rows ``[offset, offset + len(stage))`` of a map that
    is zero elsewhere (None if it is zero everywhere). Above ``start`` the
    extended map is constant down each column, and so is everything a
    selection filter (dilation, median) makes of it, so those rows are
    replicated from row ``start`` instead of computed. The arithmetic blurs
    still run on the replicated rows: OpenCV's bilateral filter rounds
    differently in the first rows of an image, so every row must sit where it
    sits in the whole-image computation.
    """
    span = _nonzero_span(stage.any(axis=1))
    if span is None:
        return None
    start = max(0, offset + span[0] - radius - 1)
    end = min(height, offset + span[1] + radius + 1)
    return start, end


def _place(stage: Float32Array, offset: int, dst: Float32Array, dst_offset: int) -> None:
    """Copy image rows held by ``stage`` (from ``offset``) into ``dst`` (from ``dst_offset``).

    Rows of ``dst`` not covered are zeroed; rows of ``stage`` outside ``dst``
    are all zero by the choice of ``dst``'s rows, and are dropped.
    """
    lo = offset - dst_offset
    hi = lo + stage.shape[0]
    src_lo, src_hi = max(0, -lo), stage.shape[0] - max(0, hi - dst.shape[0])
    lo, hi = max(lo, 0), min(hi, dst.shape[0])
    dst[:lo] = 0
    dst[lo:hi] = stage[src_lo:src_hi]
    dst[hi:] = 0


def fill_in_fast(
    depth: npt.ArrayLike,
    *,
    max_depth: float = DEFAULT_MAX_DEPTH,
    extrapolate: bool = False,
    blur_type: BlurType = "bilateral",
) -> Float32Array:
    """IP_Basic ``fill_in_fast``: dense depth from a sparse map by a few dilations.

    Steps (on inverted depth ``max_depth − d``): dilate with a 5×5 diamond;
    close with a 5×5 full kernel; fill empty pixels (< 0.1) from a 7×7 full
    dilation; if ``extrapolate``, extend each column's top valid value to the
    top of the image and fill the remaining empty pixels from a 31×31 full
    dilation; median blur 5×5; then either a bilateral filter over the whole
    image (d = 5, sigmaColor = 1.5, sigmaSpace = 2.0) or a 5×5 Gaussian
    written only to valid pixels; invert back.

    Args:
        depth: ``(H, W)`` (or ``(H, W, 1)``) float depth in metres, 0 = empty.
            Not modified.
        max_depth: inversion depth in metres, in (1, 10 000]; larger depths
            are clipped to it (and so become empty).
        extrapolate: extend depths to the top of the image (see above).
        blur_type: ``"bilateral"`` (keeps edges) or ``"gaussian"``. The
            Gaussian, as published, averages empty neighbours into the rim of
            the filled region, which pulls rim depths farther.

    Returns:
        ``(H, W)`` float32 dense depth in metres; 0 where nothing was filled.
        Bit-identical to the straightforward whole-image computation.

    Raises:
        GeometryError: ``depth`` is not a non-empty 2-D float map, or an
            option is invalid.
    """
    md = _check_options(max_depth, blur_type)
    d = _as_depth(depth)
    if d.size == 1:
        # OpenCV's bindings read a 1x1 array as a scalar; 1x2 of that pixel is the
        # same constant image to every filter (morphology, median, blurs alike)
        return fill_in_fast(
            np.repeat(d, 2, axis=1), max_depth=md, extrapolate=extrapolate, blur_type=blur_type
        )[:, :1].copy()
    height, width = d.shape
    out = np.zeros((height, width), dtype=np.float32)
    span = _data_rows(d, md)
    if span is None:
        return out

    pre = _FAST_PRE if extrapolate else _FAST_PRE + _FAST_POST
    a, b = max(0, span[0] - pre), min(height, span[1] + pre)
    inv, work = _SCRATCH.f(0, b - a, width), _SCRATCH.f(1, b - a, width)
    _invert_into(d[a:b], md, inv, work)
    _fast_local(inv, work)
    if not extrapolate:
        _cv.medianBlur(inv, 5, dst=work)
        _uninvert_into(_fast_blur(work, inv, blur_type), md, out[a:b])
        return out

    rows = _tail_rows(inv, a, height, _FAST_EXTRA + _FAST_POST)
    if rows is None:  # pragma: no cover - fill_in_fast never erases a valid pixel
        return out
    start, end = rows
    tail = _SCRATCH.f(2, end, width)  # image rows [0, end)
    _place(inv, a, tail[start:], start)
    _extend_columns_up(tail[start:])
    _fill_from_dilation(tail[start:], _FULL_31)
    smooth = _SCRATCH.f(4, end, width)
    _cv.medianBlur(tail[start:], 5, dst=smooth[start:])
    smooth[:start] = smooth[start]
    _uninvert_into(_fast_blur(smooth, tail, blur_type), md, out[:end])
    return out


def _multiscale_pre(
    d: Float32Array, max_depth: float, s: Float32Array, bufs: tuple[Float32Array, ...]
) -> None:
    """fill_in_multiscale up to s5 (binned dilations, closing, median, 9×9 fill), into ``s``."""
    rows, width = d.shape
    far_src, med_src, near_src = bufs
    _invert_into(d, max_depth, s, far_src)
    le_near = _SCRATCH.m(3, rows, width)
    gt_med = _SCRATCH.m(4, rows, width)
    med = _SCRATCH.m(5, rows, width)
    _cv.compare(d, _NEAR_MAX, _cv.CMP_LE, dst=le_near)
    _cv.compare(d, _MED_MAX, _cv.CMP_GT, dst=gt_med)
    _cv.bitwise_or(le_near, gt_med, dst=med)
    _cv.bitwise_not(med, dst=med)
    # s is already 0 wherever d ≤ 0.1 (or NaN), so the bins need no lower bound.
    bins = ((far_src, gt_med, _CROSS_3), (med_src, med, _CROSS_5), (near_src, le_near, _CROSS_7))
    for src, mask, _ in bins:
        src.fill(0)
        _cv.copyTo(s, mask, src)
    hit = _SCRATCH.m(2, rows, width)
    for src, _, kernel in bins:  # far, medium, near: nearer bins overwrite
        _cv.dilate(src, kernel, dst=src)
        _cv.compare(src, _EPS, _cv.CMP_GT, dst=hit)
        _cv.copyTo(src, hit, s)

    _cv.morphologyEx(s, _cv.MORPH_CLOSE, _FULL_5, dst=s)
    _cv.compare(s, _EPS, _cv.CMP_GT, dst=hit)
    _cv.medianBlur(s, 5, dst=far_src)
    _cv.copyTo(far_src, hit, s)

    below = _below_top(s, le_near)
    _cv.compare(s, _EPS, _cv.CMP_LE, dst=hit)
    _cv.bitwise_and(hit, below, dst=hit)
    _cv.dilate(s, _FULL_9, dst=far_src)
    _cv.copyTo(far_src, hit, s)


def _multiscale_fill(s: Float32Array, below: UInt8Array | None) -> None:
    """In place: the six masked 5×5 hole fills (``below`` = top mask, None = everywhere)."""
    for _ in range(_MULTI_FILL_ITERATIONS):
        _fill_from_dilation(s, _FULL_5, below)


def _multiscale_smooth(
    s: Float32Array, below: UInt8Array | None, work: Float32Array, blur_type: str
) -> None:
    """In place: masked median 5×5, then the masked Gaussian or bilateral."""
    rows, width = s.shape
    valid = _SCRATCH.m(5, rows, width)
    _cv.compare(s, _EPS, _cv.CMP_GT, dst=valid)
    if below is not None:
        _cv.bitwise_and(valid, below, dst=valid)
    _cv.medianBlur(s, 5, dst=work)
    _cv.copyTo(work, valid, s)
    if blur_type == "gaussian":
        _cv.compare(s, _EPS, _cv.CMP_GT, dst=valid)
        if below is not None:
            _cv.bitwise_and(valid, below, dst=valid)
        _cv.GaussianBlur(s, (5, 5), 0, dst=work)
    else:
        # As published: written where pixels were valid before the median.
        _cv.bilateralFilter(s, 5, 0.5, 2.0, dst=work)
    _cv.copyTo(work, valid, s)


def fill_in_multiscale(
    depth: npt.ArrayLike,
    *,
    max_depth: float = DEFAULT_MAX_DEPTH,
    extrapolate: bool = False,
    blur_type: BlurType = "bilateral",
) -> Float32Array:
    """IP_Basic ``fill_in_multiscale``: slower, with more noise removal.

    Steps (dilations act on inverted depth ``max_depth − d``):

    1. bin the valid pixels by depth: near ≤ 15 m < medium ≤ 30 m < far;
       dilate far with a 3×3 cross, medium with a 5×5 cross, near with a
       7×7 cross; merge far → medium → near (nearer overwrites);
    2. close with a 5×5 full kernel; median 5×5 written to valid pixels only;
    3. fill empty pixels at or below each column's top-most valid pixel from
       a 9×9 full dilation;
    4. ``extrapolate``: extend each column's top valid value to the top of the
       image; otherwise restrict all later steps to the pixels at or below
       each column's (new) top-most valid pixel (the "top mask");
    5. six times: fill empty pixels (within the top mask) from a 5×5 full
       dilation;
    6. median 5×5 on valid pixels (within the top mask);
    7. a Gaussian 5×5 on the still-valid pixels, or a bilateral filter
       (d = 5, sigmaColor = 0.5, sigmaSpace = 2.0) written to the pixels that
       were valid before step 6 (as published); invert back.

    Args, returns and errors as :func:`fill_in_fast`.
    """
    md = _check_options(max_depth, blur_type)
    d = _as_depth(depth)
    if d.size == 1:  # as in fill_in_fast: the same constant image, as 1x2
        return fill_in_multiscale(
            np.repeat(d, 2, axis=1), max_depth=md, extrapolate=extrapolate, blur_type=blur_type
        )[:, :1].copy()
    height, width = d.shape
    out = np.zeros((height, width), dtype=np.float32)
    span = _data_rows(d, md)
    if span is None:
        return out

    pre = _MULTI_PRE if extrapolate else _MULTI_PRE + _MULTI_POST
    a, b = max(0, span[0] - pre), min(height, span[1] + pre)
    n = b - a
    s = _SCRATCH.f(0, n, width)
    bufs = (_SCRATCH.f(1, n, width), _SCRATCH.f(2, n, width), _SCRATCH.f(4, n, width))
    _multiscale_pre(d[a:b], md, s, bufs)
    if not extrapolate:
        below = _below_top(s, _SCRATCH.m(3, n, width))
        _multiscale_fill(s, below)
        _multiscale_smooth(s, below, bufs[0], blur_type)
        _uninvert_into(s, md, out[a:b])
        return out

    rows = _tail_rows(s, a, height, _MULTI_POST)
    if rows is None:  # every point was isolated enough for the median to erase it
        return out
    start, end = rows
    tail = _SCRATCH.f(5, end, width)  # image rows [0, end)
    _place(s, a, tail[start:], start)
    _extend_columns_up(tail[start:])
    _multiscale_fill(tail[start:], None)
    tail[:start] = tail[start]
    _multiscale_smooth(tail, None, _SCRATCH.f(6, end, width), blur_type)
    _uninvert_into(tail, md, out[:end])
    return out
