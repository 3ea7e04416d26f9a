"""Traversability masks and illumination levels.

Masks. A decoded mask is an ``(H, W)`` bool array, True = traversable. The
annotation format of the release is not documented, so :func:`decode_mask`
accepts every convention seen around TOMD and its peers, one per image:

- **palette** (the authors' segmentation configs; PNG): traversable
  ``(128, 64, 128)``, non-traversable ``(244, 35, 232)``;
- **green** (ground truth as the paper's figures draw it): pure green
  ``(0, 255, 0)`` traversable, black non-traversable;
- **grayscale** 0/255 (white traversable) or 0/1 (1 traversable), as
  ``(H, W)``, ``(H, W, 1)`` or a colour image with equal channels;
- bool arrays as they are. An alpha channel is dropped.

Colours match within ``tolerance`` per channel (default
:data:`DEFAULT_TOLERANCE` = 8), which absorbs the noise of a mask that went
through JPEG while keeping the conventions' colours far apart; 0/1 masks
are matched exactly. Any pixel that matches no known colour, a mix of two
conventions, or an image of the wrong size is an :class:`AnnotationError`
naming the source, how many pixels and which colours.

Illumination. The paper splits test frames by lux (section IV):
low ``[0, 100)``, medium ``[100, 10 000]``, high ``> 10 000`` lux. The
bounds, the level names and the one way to write a level's range for people
are defined once, in :mod:`tomd_datasets.illumination` (no imports, so the
light schema module can use it) and re-exported here. Here lives the one
summary of how lux spreads within each level (:func:`lux_quantiles`,
:class:`LuxQuantiles`, :func:`format_lux`) that
``tomd inspect`` and ``tomd synth`` print.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import AnnotationError, LabelError
from tomd_datasets.illumination import (
    ILLUMINATION_LEVELS,
    LOW_MAX_LUX,
    MEDIUM_MAX_LUX,
    UNKNOWN_LEVEL,
    level_range,
)

__all__ = [
    "DEFAULT_TOLERANCE",
    "ILLUMINATION_LEVELS",
    "LOW_MAX_LUX",
    "LUX_PERCENTILES",
    "MEDIUM_MAX_LUX",
    "NON_TRAVERSABLE_RGB",
    "TRAVERSABLE_RGB",
    "UNKNOWN_LEVEL",
    "LuxQuantiles",
    "decode_mask",
    "encode_mask_palette",
    "format_lux",
    "illumination_index",
    "illumination_level",
    "level_range",
    "load_mask",
    "lux_quantiles",
]


#: Palette colour of traversable pixels (RGB).
TRAVERSABLE_RGB: tuple[int, int, int] = (128, 64, 128)
#: Palette colour of non-traversable pixels (RGB).
NON_TRAVERSABLE_RGB: tuple[int, int, int] = (244, 35, 232)
_GREEN = (0, 255, 0)
_BLACK = (0, 0, 0)
_WHITE = (255, 255, 255)

#: Per-channel tolerance when matching mask colours (uint8 levels).
DEFAULT_TOLERANCE: int = 8

# Convention name -> (traversable colour, non-traversable colour).
_CONVENTIONS: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "palette": (TRAVERSABLE_RGB, NON_TRAVERSABLE_RGB),
    "green": (_GREEN, _BLACK),
    "grayscale 0/255": (_WHITE, _BLACK),
}

BoolArray = npt.NDArray[np.bool_]
UInt8Array = npt.NDArray[np.uint8]


# -- masks ------------------------------------------------------------------------------


def _to_uint8(arr: npt.NDArray[np.generic], source: str) -> UInt8Array:
    """Values of a mask as uint8, refusing anything that does not fit losslessly."""
    if arr.dtype == np.uint8:
        return arr  # type: ignore[return-value]
    if arr.dtype.kind not in "uif":
        raise AnnotationError(f"{source}: mask has unsupported dtype {arr.dtype}")
    if arr.size == 0:
        return arr.astype(np.uint8)
    lo, hi = arr.min(), arr.max()
    if arr.dtype.kind == "f" and not (
        np.all(np.isfinite(arr)) and np.array_equal(arr, np.round(arr))
    ):
        raise AnnotationError(f"{source}: float mask has non-integer values")
    if lo < 0 or hi > 255:
        raise AnnotationError(
            f"{source}: mask values span {lo}..{hi}; expected 0/1, 0/255 or uint8 colours"
        )
    return arr.astype(np.uint8)


def _check_size(shape: tuple[int, ...], expected: tuple[int, int] | None, source: str) -> None:
    if expected is None:
        return
    width, height = expected
    if (shape[1], shape[0]) != (int(width), int(height)):
        raise AnnotationError(
            f"{source}: mask is {shape[1]}x{shape[0]} but {int(width)}x{int(height)} "
            "(width x height) was expected"
        )


def _colour_bits(
    img: UInt8Array, colours: tuple[tuple[int, int, int], ...], tol: int
) -> UInt8Array:
    """Per pixel, bit ``k`` set where the pixel is within ``tol`` of ``colours[k]`` in every
    channel (``cv2.inRange`` of each colour, all at once; at most 8 colours).

    One lookup table per channel maps a value to the colours it is near; the
    three channels' bits ANDed are the colours the pixel is near.
    """
    planes = cv2.split(img)
    bits: UInt8Array = cv2.LUT(planes[0], _near_lut(colours, 0, tol))  # type: ignore[assignment]
    for ch in (1, 2):
        cv2.bitwise_and(bits, cv2.LUT(planes[ch], _near_lut(colours, ch, tol)), dst=bits)
    return bits


@functools.lru_cache(maxsize=64)
def _near_lut(colours: tuple[tuple[int, int, int], ...], ch: int, tol: int) -> UInt8Array:
    """Value → bit ``k`` set where the value is within ``tol`` of channel ``ch`` of colour ``k``.

    Cached: the same few tables serve every mask (callers only read them).
    """
    values = np.arange(256)
    lut = np.zeros(256, dtype=np.uint8)
    for k, colour in enumerate(colours):
        lut |= (np.abs(values - colour[ch]) <= tol).astype(np.uint8) << k
    lut.flags.writeable = False  # shared by every caller
    return lut


def _describe_colours(pixels: npt.NDArray[np.uint8], limit: int = 5) -> str:
    """'(r, g, b) ×count, ...' for the commonest of an ``(N, C)`` set of pixels."""
    codes: npt.NDArray[np.uint32]
    if pixels.shape[1] == 1:
        codes = pixels[:, 0].astype(np.uint32)
    else:
        wide = pixels.astype(np.uint32)
        codes = wide[:, 0] * np.uint32(65536) + wide[:, 1] * np.uint32(256) + wide[:, 2]
    values, counts = np.unique(codes, return_counts=True)
    order = np.argsort(counts, kind="stable")[::-1][:limit]
    parts = []
    for i in order:
        c = int(values[i])
        label = str(c) if pixels.shape[1] == 1 else str((c >> 16, (c >> 8) & 255, c & 255))
        parts.append(f"{label} x{int(counts[i])}")
    more = f", and {len(values) - limit} more colours" if len(values) > limit else ""
    return ", ".join(parts) + more


def _unknown(source: str, bad: BoolArray, img: UInt8Array, tol: int, what: str) -> AnnotationError:
    n = int(np.count_nonzero(bad))
    px = img[bad] if img.ndim == 3 else img[bad][:, None]
    share = 100.0 * n / bad.size
    return AnnotationError(
        f"{source}: {n} pixels ({share:.3g}%) match no known mask {what} "
        f"(tolerance {tol}): {_describe_colours(px)}. Known: palette traversable "
        f"{TRAVERSABLE_RGB} / non-traversable {NON_TRAVERSABLE_RGB}; green (0, 255, 0) / "
        "black; white / black (0/255); 1 / 0"
    )


def _decode_gray(img: UInt8Array, tol: int, source: str) -> BoolArray:
    if int(img.max(initial=0)) <= 1:  # a 0/1 mask: exact by construction
        ones: BoolArray = img == 1
        return ones
    low = img <= tol
    high = img >= 255 - tol
    bad = ~(low | high)
    if bad.any():
        raise _unknown(source, bad, img, tol, "values")
    return high


def _decode_colour(img: UInt8Array, tol: int, source: str) -> BoolArray:
    if int(img.max(initial=0)) <= 1:  # RGB-stored 0/1 mask
        mixed = np.any(img != img[:, :, :1], axis=2)
        if mixed.any():
            raise _unknown(source, mixed, img, 0, "colours")
        ones: BoolArray = img[:, :, 0] == 1
        return ones
    known = (*_CONVENTIONS["palette"], _GREEN, _BLACK, _WHITE)
    bits = _colour_bits(img, known, tol)
    if cv2.countNonZero(bits) != bits.size:
        raise _unknown(source, bits == 0, img, tol, "colours")
    n = 1 << len(known)
    counts = cv2.calcHist([bits], [0], None, [n], [0, n]).reshape(-1)
    seen = np.flatnonzero(counts)  # the sets of colours that occur, as bit patterns
    present = {c for k, c in enumerate(known) if np.any(seen & (1 << k))}
    fits = [name for name, (t, n) in _CONVENTIONS.items() if present <= {t, n}]
    if not fits:
        raise AnnotationError(
            f"{source}: mask mixes colours of different conventions: "
            f"{', '.join(str(c) for c in sorted(present))}"
        )
    bit = np.uint8(1 << known.index(_CONVENTIONS[fits[0]][0]))
    out: BoolArray = (bits & bit) != 0
    return out


def decode_mask(
    img: npt.ArrayLike,
    *,
    expected_size: tuple[int, int] | None = None,
    source: str = "mask",
    tolerance: int = DEFAULT_TOLERANCE,
) -> BoolArray:
    """Decode one annotation image into a traversability mask.

    Args:
        img: the decoded annotation, **RGB** channel order (see
            :func:`load_mask` for files): ``(H, W)``, ``(H, W, 1)``,
            ``(H, W, 3)`` or ``(H, W, 4)`` (alpha dropped); uint8, bool, or
            any dtype holding integers 0..255.
        expected_size: ``(width, height)`` the mask must have (e.g. the left
            image's), or None.
        source: what to call the mask in error messages (a file name).
        tolerance: per-channel tolerance for colour / 0-255 matching (0 =
            exact; 0/1 masks are always exact).

    Returns:
        ``(H, W)`` bool, True where traversable.

    Raises:
        AnnotationError: wrong shape, size or dtype; pixels matching no known
            colour (with how many and the commonest colours); colours of two
            conventions in one mask.
    """
    arr = np.asarray(img)
    if not 0 <= int(tolerance) < 64:
        raise AnnotationError(f"{source}: tolerance must be in 0..63, got {tolerance}")
    tol = int(tolerance)
    if arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3):
        raise AnnotationError(
            f"{source}: mask must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {arr.shape}"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise AnnotationError(f"{source}: mask is empty ({arr.shape})")
    _check_size(arr.shape, expected_size, source)
    if arr.dtype == np.bool_:
        if arr.ndim == 2:
            return arr.copy()
        arr = arr.astype(np.uint8)
    u8 = np.ascontiguousarray(_to_uint8(arr, source))
    if u8.ndim == 2:
        return _decode_gray(u8, tol, source)
    return _decode_colour(u8, tol, source)


def encode_mask_palette(mask: npt.ArrayLike) -> UInt8Array:
    """The palette form of a mask: ``(H, W, 3)`` uint8 RGB.

    Traversable pixels are :data:`TRAVERSABLE_RGB`, the others
    :data:`NON_TRAVERSABLE_RGB`; :func:`decode_mask` inverts it exactly.
    Note: write it with an RGB-aware encoder, or flip to BGR for OpenCV.

    Raises:
        LabelError: ``mask`` is not 2-D, or not bool / integer 0-1.
    """
    arr = np.asarray(mask)
    if arr.ndim != 2:
        raise LabelError(f"mask must be (H, W), got shape {arr.shape}")
    if arr.dtype != np.bool_:
        if arr.dtype.kind not in "ui" or (arr.size and (arr.min() < 0 or arr.max() > 1)):
            raise LabelError(f"mask must be bool or 0/1 integers, got dtype {arr.dtype}")
        arr = arr.astype(bool)
    out = np.empty((*arr.shape, 3), dtype=np.uint8)
    out[...] = np.asarray(NON_TRAVERSABLE_RGB, dtype=np.uint8)
    out[arr] = np.asarray(TRAVERSABLE_RGB, dtype=np.uint8)
    return out


def load_mask(
    path: str | Path,
    expected_size: tuple[int, int] | None = None,
    *,
    tolerance: int = DEFAULT_TOLERANCE,
) -> BoolArray:
    """Read and decode an annotation file (PNG, JPEG or anything OpenCV reads).

    Args:
        path: the file.
        expected_size: ``(width, height)`` it must have, or None.
        tolerance: see :func:`decode_mask`.

    Returns:
        ``(H, W)`` bool, True where traversable.

    Raises:
        AnnotationError: naming the file, when it is missing, unreadable, does
            not decode as an image, or fails :func:`decode_mask`.
    """
    p = Path(path)
    try:
        raw = np.fromfile(p, dtype=np.uint8)  # also works for non-ASCII paths
    except OSError as err:
        raise AnnotationError(f"{p}: cannot read mask ({err.strerror or err})") from err
    from tomd_datasets._png import decode_png

    # the common 8-bit PNGs several times faster than OpenCV, to its pixels (RGB
    # order); None for anything else (a JPEG, another PNG form, damage): OpenCV's
    fast = decode_png(raw.data)
    if fast is not None:
        return decode_mask(fast, expected_size=expected_size, source=str(p), tolerance=tolerance)
    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED) if raw.size else None
    if img is None:
        raise AnnotationError(f"{p}: not a decodable image (empty or corrupt file?)")
    if img.ndim == 3 and img.shape[2] in (3, 4) and img.dtype == np.uint8:
        # OpenCV decodes BGR(A); cvtColor packs RGB at a fraction of a strided copy's cost
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGB)
    elif img.ndim == 3 and img.shape[2] == 3:
        img = img[:, :, ::-1]
    elif img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, 2::-1]  # BGRA -> RGB
    wide = img.dtype == np.uint16 and img.size > 0 and int(img.max()) > 255
    if wide and np.isin(img, (0, 65535)).all():
        img = (img > 0).astype(np.uint8)  # a 16-bit 0/65535 mask
    return decode_mask(img, expected_size=expected_size, source=str(p), tolerance=tolerance)


# -- illumination ---------------------------------------------------------------------


def illumination_level(lux: float) -> str:
    """Illumination level of one lux reading.

    The paper's rule: ``"low"`` for 0 ≤ lux < 100, ``"medium"`` for
    100 ≤ lux ≤ 10 000, ``"high"`` for lux > 10 000.

    Raises:
        LabelError: ``lux`` is not a number, negative, NaN or infinite.
    """
    if isinstance(lux, bool) or not isinstance(lux, int | float | np.integer | np.floating):
        raise LabelError(f"lux must be a number, got {type(lux).__name__}")
    value = float(lux)
    if not math.isfinite(value) or value < 0:
        raise LabelError(f"lux must be finite and non-negative, got {lux!r}")
    if value < LOW_MAX_LUX:
        return ILLUMINATION_LEVELS[0]
    if value <= MEDIUM_MAX_LUX:
        return ILLUMINATION_LEVELS[1]
    return ILLUMINATION_LEVELS[2]


def illumination_index(lux: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Vectorised level index (0 low, 1 medium, 2 high; see :func:`illumination_level`).

    Args:
        lux: a scalar or array of lux readings.

    Returns:
        int64 array of the same shape (0-d for a scalar).

    Raises:
        LabelError: any value is negative, NaN or infinite, or not numeric.
    """
    arr = np.asarray(lux)
    if arr.dtype == np.bool_ or arr.dtype.kind not in "uif":
        raise LabelError(f"lux must be numeric, got dtype {arr.dtype}")
    values = arr.astype(np.float64)
    bad = ~np.isfinite(values) | (values < 0)
    if bad.any():
        first = values[bad].ravel()[0]
        raise LabelError(
            f"lux must be finite and non-negative: {int(np.count_nonzero(bad))} bad "
            f"value(s), e.g. {first!r}"
        )
    index = (values >= LOW_MAX_LUX).astype(np.int64)
    index += values > MEDIUM_MAX_LUX
    return index


#: The percentiles :class:`LuxQuantiles` holds between its min and max.
LUX_PERCENTILES: tuple[float, ...] = (5.0, 25.0, 50.0, 75.0, 95.0)


@dataclass(frozen=True)
class LuxQuantiles:
    """How the lux readings of one illumination level spread (all values in lux).

    The percentiles are numpy's default (linear interpolation between the
    closest ranks), so ``median`` of an even count is the mean of the middle two.
    """

    level: str
    count: int
    min: float
    p5: float
    p25: float
    median: float
    p75: float
    p95: float
    max: float

    def render(self) -> str:
        """One line, e.g. ``low      312 readings: min 0.21  p5 0.35 ... max 98.1 lx``."""
        values = (
            ("min", self.min),
            ("p5", self.p5),
            ("p25", self.p25),
            ("median", self.median),
            ("p75", self.p75),
            ("p95", self.p95),
            ("max", self.max),
        )
        body = "  ".join(f"{name} {format_lux(v)}" for name, v in values)
        noun = "reading" if self.count == 1 else "readings"
        return f"{self.level:<7}{self.count:>7} {noun}: {body} lx"


def format_lux(lux: float) -> str:
    """A lux value for people: three significant figures, never an exponent.

    ``0.0123``, ``0.21``, ``4.83``, ``98.2``; whole lux from 100 up (``150``,
    ``83000``); three decimals below 0.01 lx, the lux meter's resolution.
    """
    value = float(lux)
    if value >= 99.95:  # .3g would round these to 3 digits and then to an exponent
        return f"{value:.0f}"
    if value >= 0.01 or value == 0:
        return f"{value:.3g}"
    return f"{value:.3f}"


def lux_quantiles(lux: npt.ArrayLike) -> tuple[LuxQuantiles, ...]:
    """The spread of lux readings within each illumination level.

    Args:
        lux: lux readings, any shape (flattened); NaN entries (missing
            readings) are left out.

    Returns:
        One :class:`LuxQuantiles` per level that has readings, in
        :data:`ILLUMINATION_LEVELS` order; levels without readings are omitted,
        so an empty input gives ``()``.

    Raises:
        LabelError: a reading is negative or infinite, or the input is not numeric.
    """
    arr = np.asarray(lux)
    if arr.dtype == np.bool_ or arr.dtype.kind not in "uif":
        raise LabelError(f"lux must be numeric, got dtype {arr.dtype}")
    values = arr.astype(np.float64).ravel()
    values = values[~np.isnan(values)]
    index = illumination_index(values)
    out = []
    for i, level in enumerate(ILLUMINATION_LEVELS):
        v = values[index == i]
        if v.size == 0:
            continue
        p5, p25, p50, p75, p95 = (float(x) for x in np.percentile(v, LUX_PERCENTILES))
        out.append(
            LuxQuantiles(
                level=level,
                count=int(v.size),
                min=float(v.min()),
                p5=p5,
                p25=p25,
                median=p50,
                p75=p75,
                p95=p95,
                max=float(v.max()),
            )
        )
    return tuple(out)
