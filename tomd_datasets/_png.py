"""PNG at the speed of its codec: a writer on libdeflate, and a check that inflates nothing.

The writer (:func:`encode_png`) filters the scanlines in numpy with one fixed
PNG filter (or, for ``"sub_up"``, the better of Sub and Up per row, by
libpng's sum-of-absolute-differences rule) and deflates them with libdeflate
(the ``deflate`` package): about three times faster than libpng + zlib at level 1,
and as small or smaller for depth (see ``benchmarks/bench_png.py``). Any PNG
decoder reads the result; the pixels are exactly the input's.

The check (:func:`inspect_png`) reads the header and walks every chunk,
verifying its CRC-32: a byte flipped in transit, a truncated file or a chunk
that is not where the format puts it is found without inflating the image.
It says whether the file is an 8-bit RGB image (one that decodes to the same
pixels in every reader) so that its bytes can be stored as they are.

The reader (:func:`decode_png`) decodes the common 8-bit forms with libdeflate
and a compiled unfilter (:mod:`tomd_datasets._png_unfilter`), several times
faster than libpng + zlib, to OpenCV's pixels; anything else, and anything it
cannot vouch for, it leaves to OpenCV.
"""

from __future__ import annotations

import struct
from typing import Any, Literal, NamedTuple

import deflate
import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import DecodeError

__all__ = ["SIGNATURE", "PngFilter", "PngInfo", "decode_png", "encode_png", "inspect_png"]

SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: The PNG row filters :func:`encode_png` can apply (``sub_up``: per row, the better of the two).
PngFilter = Literal["none", "sub", "up", "sub_up"]

_NONE, _SUB, _UP = 0, 1, 2
# colour type → samples per pixel (PNG specification, table 11.1)
_SAMPLES = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_CRITICAL = {b"IHDR", b"PLTE", b"IDAT", b"IEND"}
# deflate's best case is about 1032:1, so an image's IDAT data is never shorter
_MAX_RATIO = 1032


class PngInfo(NamedTuple):
    """What a PNG's header and chunks say (nothing decoded).

    Attributes:
        width, height: pixels.
        bit_depth: bits per sample (1, 2, 4, 8 or 16).
        colour_type: 0 grey, 2 RGB, 3 palette, 4 grey + alpha, 6 RGBA.
        interlaced: Adam7 interlacing.
        transparency: a ``tRNS`` chunk is present (readers add an alpha channel).
    """

    width: int
    height: int
    bit_depth: int
    colour_type: int
    interlaced: bool
    transparency: bool

    @property
    def rgb8(self) -> bool:
        """Whether every reader decodes it to H×W×3 uint8 RGB (8-bit RGB, no tRNS)."""
        return self.colour_type == 2 and self.bit_depth == 8 and not self.transparency


def _chunk(kind: bytes, data: bytes | bytearray) -> bytes:
    return b"".join(
        (
            struct.pack(">I", len(data)),
            kind,
            bytes(data),
            struct.pack(">I", deflate.crc32(data, deflate.crc32(kind))),
        )
    )


def _filtered(rows: npt.NDArray[np.uint8], bpp: int, how: PngFilter) -> npt.NDArray[np.uint8]:
    """Filtered scanlines of ``rows`` (H × row bytes, C-contiguous): H × (1 + row bytes)."""
    h, n = rows.shape
    out = np.empty((h, 1 + n), np.uint8)
    if how == "none":
        out[:, 0] = _NONE
        out[:, 1:] = rows
        return out
    if how == "sub":
        out[:, 0] = _SUB
        out[:, 1 : 1 + bpp] = rows[:, :bpp]
        np.subtract(rows[:, bpp:], rows[:, :-bpp], out=out[:, 1 + bpp :])
        return out
    out[:, 0] = _UP
    out[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=out[1:, 1:])
    if how == "up":
        return out
    sub = np.empty((h, n), np.uint8)
    sub[:, :bpp] = rows[:, :bpp]
    np.subtract(rows[:, bpp:], rows[:, :-bpp], out=sub[:, bpp:])
    # libpng's heuristic: the smaller sum of |residual| (bytes read as signed) wins;
    # a row sums at most 128 per byte, so int64 never overflows
    cost_up = np.add.reduce(np.abs(out[:, 1:].view(np.int8)), axis=1, dtype=np.int64)
    cost_sub = np.add.reduce(np.abs(sub.view(np.int8)), axis=1, dtype=np.int64)
    better = np.flatnonzero(cost_sub < cost_up)
    if better.size:
        out[better, 0] = _SUB
        out[better, 1:] = sub[better]
    return out


def encode_png(img: npt.NDArray[Any], *, filter: PngFilter = "up", level: int = 1) -> bytes:
    """Lossless PNG of an H×W uint8 / uint16 grey or H×W×3 uint8 **RGB** image.

    ``level`` is libdeflate's (1 fastest … 12 smallest). A strided ``img`` is
    packed first (a copy).

    Raises:
        ValueError: another shape or dtype, or an empty image.
    """
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] == 3 and a.dtype == np.uint8:
        colour_type, depth, bpp = 2, 8, 3
    elif a.ndim == 2 and a.dtype in (np.uint8, np.uint16):
        colour_type, depth, bpp = 0, 8 * a.dtype.itemsize, a.dtype.itemsize
    else:
        raise ValueError(
            f"encode_png takes H×W uint8/uint16 or H×W×3 uint8, not {a.shape} {a.dtype}"
        )
    h, w = a.shape[:2]
    if h == 0 or w == 0:
        raise ValueError(f"encode_png: empty image {a.shape}")
    # PNG samples are big-endian: 16-bit rows are the byte-swapped copy
    packed = a.astype(">u2") if depth == 16 else np.ascontiguousarray(a)
    rows = packed.view(np.uint8).reshape(h, w * bpp)
    data = deflate.zlib_compress(_filtered(rows, bpp, filter), int(level))
    ihdr = struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, 0)
    return b"".join((SIGNATURE, _chunk(b"IHDR", ihdr), _chunk(b"IDAT", data), _chunk(b"IEND", b"")))


def inspect_png(data: bytes | bytearray | memoryview, what: str) -> PngInfo:
    """Check a PNG's structure and every chunk's CRC-32, inflating nothing.

    Raises:
        DecodeError: not a PNG, a bad header, a chunk that is cut off or whose
            CRC does not match, IDAT missing or not contiguous, no IEND, or
            image data too short for the declared size; naming ``what``.
    """
    buf = memoryview(data).cast("B")
    size = len(buf)
    if bytes(buf[:8]) != SIGNATURE:
        raise DecodeError(f"{what}: not a PNG (no PNG signature)")
    pos = 8
    info: PngInfo | None = None
    idat = 0
    idat_state = 0  # 0 before IDAT, 1 inside the run, 2 after it
    first_idat = b""
    transparency = False
    while True:
        if pos + 12 > size:
            raise DecodeError(f"{what}: PNG is cut off at byte {pos} of {size} (no IEND chunk)")
        (length,) = struct.unpack_from(">I", buf, pos)
        kind = bytes(buf[pos + 4 : pos + 8])
        end = pos + 12 + length
        if length > 0x7FFFFFFF or end > size:
            raise DecodeError(
                f"{what}: PNG chunk {kind!r} at byte {pos} claims {length} bytes, "
                f"past the end of the file ({size} bytes): the file is cut off"
            )
        body = buf[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack_from(">I", buf, pos + 8 + length)
        if deflate.crc32(body, deflate.crc32(kind)) != crc:
            raise DecodeError(f"{what}: PNG chunk {kind!r} at byte {pos} fails its CRC (corrupt)")
        if info is None:
            if kind != b"IHDR" or length != 13:
                raise DecodeError(f"{what}: PNG does not start with a valid IHDR chunk")
            info = _header(bytes(body), what)
        elif kind == b"IHDR":
            raise DecodeError(f"{what}: PNG has a second IHDR chunk")
        elif kind == b"IDAT":
            if idat_state == 2:
                raise DecodeError(f"{what}: PNG image data (IDAT) is not contiguous")
            if idat_state == 0:
                first_idat = bytes(body[:2])
            idat_state = 1
            idat += length
        elif kind == b"IEND":
            break
        else:
            if idat_state == 1:
                idat_state = 2
            if kind == b"tRNS":
                transparency = True
            elif kind[0] < 0x61 and kind not in _CRITICAL:  # upper-case first letter: critical
                raise DecodeError(f"{what}: PNG has an unknown critical chunk {kind!r}")
        pos = end
    assert info is not None
    if idat == 0:
        raise DecodeError(f"{what}: PNG has no image data (IDAT)")
    if info.colour_type == 3 and not _has_chunk(buf, b"PLTE"):
        raise DecodeError(f"{what}: palette PNG has no PLTE chunk")
    if len(first_idat) < 2 or (first_idat[0] & 0x0F) != 8 or int.from_bytes(first_idat) % 31:
        raise DecodeError(f"{what}: PNG image data is not a zlib stream")
    bits = info.width * _SAMPLES[info.colour_type] * info.bit_depth
    raw = info.height * (1 + (bits + 7) // 8)
    if idat * _MAX_RATIO < raw:
        raise DecodeError(
            f"{what}: PNG holds {idat} bytes of image data, too few for "
            f"{info.width}x{info.height} (cut off?)"
        )
    return info._replace(transparency=transparency)


def _has_chunk(buf: memoryview, kind: bytes) -> bool:
    pos, size = 8, len(buf)
    while pos + 12 <= size:
        (length,) = struct.unpack_from(">I", buf, pos)
        if bytes(buf[pos + 4 : pos + 8]) == kind:
            return True
        pos += 12 + length
    return False


def _header(body: bytes, what: str) -> PngInfo:
    w, h, depth, colour, comp, filt, interlace = struct.unpack(">IIBBBBB", body)
    if not (0 < w < 2**31 and 0 < h < 2**31):
        raise DecodeError(f"{what}: PNG header declares a {w}x{h} image")
    if depth not in _DEPTHS.get(colour, ()):
        raise DecodeError(f"{what}: PNG header has bit depth {depth} with colour type {colour}")
    if comp != 0 or filt != 0 or interlace not in (0, 1):
        raise DecodeError(f"{what}: PNG header has an unknown compression, filter or interlace")
    return PngInfo(w, h, depth, colour, bool(interlace), False)


def _bodies(buf: memoryview, kind: bytes) -> list[memoryview]:
    """The bodies of every ``kind`` chunk, in order (of a PNG :func:`inspect_png` has passed)."""
    out, pos, size = [], 8, len(buf)
    while pos + 12 <= size:
        (length,) = struct.unpack_from(">I", buf, pos)
        if bytes(buf[pos + 4 : pos + 8]) == kind:
            out.append(buf[pos + 8 : pos + 8 + length])
        pos += 12 + length
    return out


def decode_png(data: bytes | bytearray | memoryview) -> npt.NDArray[np.uint8] | None:
    """The pixels of an 8-bit, non-interlaced grey, RGB, RGBA or palette PNG; else None.

    The array is what ``cv2.imdecode(data, cv2.IMREAD_UNCHANGED)`` gives, in
    the file's channel order (RGB, RGBA) instead of OpenCV's BGR: ``(H, W)``
    for grey, ``(H, W, 3)`` for RGB and palette, ``(H, W, 4)`` for RGBA.
    None means "decode it with OpenCV": another form (16-bit, below 8 bits,
    grey + alpha, interlaced, a ``tRNS`` chunk), or a file this decoder
    cannot vouch for (a failed check, a stream libdeflate rejects, a palette
    index past the palette). So a damaged file is reported by OpenCV, as it
    was before this decoder.
    """
    try:
        info = inspect_png(data, "PNG")
    except DecodeError:
        return None
    if info.interlaced or info.bit_depth != 8 or info.transparency or info.colour_type == 4:
        return None
    buf = memoryview(data).cast("B")
    h, w = info.height, info.width
    samples = _SAMPLES[info.colour_type]
    n = w * samples
    parts = _bodies(buf, b"IDAT")
    stream = parts[0] if len(parts) == 1 else b"".join(parts)
    try:
        raw = deflate.zlib_decompress(stream, h * (n + 1))
    except deflate.DeflateError:
        return None
    if len(raw) != h * (n + 1):
        return None
    from tomd_datasets._png_unfilter import unfilter  # heavy: numba, only when decoding

    rows = np.empty((h, n), np.uint8)
    if unfilter(np.frombuffer(raw, np.uint8), samples, rows) >= 0:
        return None
    if info.colour_type == 3:
        plte = _bodies(buf, b"PLTE")[0]
        if len(plte) % 3:
            return None
        palette = np.frombuffer(plte, np.uint8).reshape(-1, 3)
        if int(rows.max(initial=0)) >= len(palette):
            return None
        out: npt.NDArray[np.uint8] = palette[rows]
        return out
    return rows if samples == 1 else rows.reshape(h, w, samples)
