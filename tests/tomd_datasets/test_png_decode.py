"""The fast PNG reader gives OpenCV's pixels for every filter and form it takes; the rest it leaves.

Reference: ``cv2.imdecode(data, cv2.IMREAD_UNCHANGED)`` (libpng), channels
flipped to the file's order.
"""

from __future__ import annotations

import io
import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from tomd_datasets._png import SIGNATURE, decode_png
from tomd_datasets._png_unfilter import unfilter
from tomd_datasets.errors import AnnotationError
from tomd_datasets.labels import load_mask

RNG = np.random.default_rng(7)
FILTERS = {
    "none": cv2.IMWRITE_PNG_FILTER_NONE,
    "sub": cv2.IMWRITE_PNG_FILTER_SUB,
    "up": cv2.IMWRITE_PNG_FILTER_UP,
    "avg": cv2.IMWRITE_PNG_FILTER_AVG,
    "paeth": cv2.IMWRITE_PNG_FILTER_PAETH,
    "adaptive": cv2.IMWRITE_PNG_ALL_FILTERS,
}
SHAPES = [(1, 1), (1, 7), (9, 1), (13, 17), (1, 1, 3), (2, 1, 3), (11, 19, 3), (5, 6, 4), (1, 3, 4)]


def _reference(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB if img.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    return img


def _image(shape: tuple[int, ...]) -> np.ndarray:
    # half noise, half smooth ramps: every filter's predictor is exercised both ways
    img = RNG.integers(0, 256, shape, dtype=np.uint8)
    ramp = (np.arange(shape[1], dtype=np.uint16) * 37 % 256).astype(np.uint8)
    img[: shape[0] // 2] = ramp.reshape((1, -1) + (1,) * (len(shape) - 2))
    return img


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _png(ihdr: tuple[int, int, int, int, int], scanlines: bytes, extra: bytes = b"") -> bytes:
    w, h, depth, colour, interlace = ihdr
    head = _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, interlace))
    idat = _chunk(b"IDAT", zlib.compress(scanlines))
    return SIGNATURE + head + extra + idat + _chunk(b"IEND", b"")


@pytest.mark.parametrize("filt", list(FILTERS))
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
def test_every_filter_decodes_to_opencvs_pixels(shape, filt):
    data = cv2.imencode(".png", _image(shape), [cv2.IMWRITE_PNG_FILTER, FILTERS[filt]])[1]
    got = decode_png(data.tobytes())
    ref = _reference(data.tobytes())
    assert got is not None
    assert got.dtype == np.uint8
    assert got.shape == ref.shape
    assert np.array_equal(got, ref)


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 24),
    w=st.integers(1, 24),
    channels=st.sampled_from([1, 3, 4]),
    rows=st.data(),
)
def test_mixed_filters_per_row_decode_exactly(h, w, channels, rows):
    """Scanlines whose filter changes from row to row (written here, not by libpng)."""
    img = RNG.integers(0, 256, (h, w, channels), dtype=np.uint8)
    kinds = rows.draw(st.lists(st.integers(0, 4), min_size=h, max_size=h))
    n = w * channels
    flat = img.reshape(h, n).astype(np.int32)
    out = bytearray()
    for y, kind in enumerate(kinds):
        cur = flat[y]
        up = flat[y - 1] if y else np.zeros(n, np.int32)
        left = np.concatenate([np.zeros(channels, np.int32), cur[:-channels]])
        ul = np.concatenate([np.zeros(channels, np.int32), up[:-channels]])
        if kind == 0:
            pred = np.zeros(n, np.int32)
        elif kind == 1:
            pred = left
        elif kind == 2:
            pred = up
        elif kind == 3:
            pred = (left + up) // 2
        else:
            p = left + up - ul
            pa, pb, pc = abs(p - left), abs(p - up), abs(p - ul)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, ul))
        out.append(kind)
        out += ((cur - pred) % 256).astype(np.uint8).tobytes()
    data = _png((w, h, 8, {1: 0, 3: 2, 4: 6}[channels], 0), bytes(out))
    got = decode_png(data)
    assert got is not None
    assert np.array_equal(got, _reference(data))
    assert np.array_equal(got.reshape(h, w, channels), img)


def test_palette_and_many_idat_chunks_decode_like_opencv():
    idx = RNG.integers(0, 200, (300, 301), dtype=np.uint8)  # over 16 colours: 8-bit indices
    pal = Image.fromarray(idx, "P")
    pal.putpalette(RNG.integers(0, 256, 600, dtype=np.uint8).tobytes())
    buf = io.BytesIO()
    pal.save(buf, "PNG")
    data = buf.getvalue()
    assert data[24] == 8  # bit depth: 8-bit indices
    assert data.count(b"IDAT") > 1  # Pillow splits large image data into 64 KiB chunks
    got = decode_png(data)
    assert got is not None
    assert got.shape == (300, 301, 3)
    assert np.array_equal(got, _reference(data))


@pytest.mark.parametrize(
    "form",
    ["16-bit", "grey+alpha", "1-bit", "transparency", "interlaced"],
)
def test_other_forms_are_left_to_opencv(form):
    buf = io.BytesIO()
    if form == "16-bit":
        data = cv2.imencode(".png", np.full((4, 5), 999, np.uint16))[1].tobytes()
    elif form == "grey+alpha":
        Image.fromarray(np.full((4, 5, 2), 9, np.uint8), "LA").save(buf, "PNG")
        data = buf.getvalue()
    elif form == "1-bit":
        Image.fromarray(np.eye(8, dtype=bool)).save(buf, "PNG")
        data = buf.getvalue()
    elif form == "transparency":
        Image.fromarray(np.full((4, 5, 3), 7, np.uint8)).save(buf, "PNG", transparency=(7, 7, 7))
        data = buf.getvalue()
    else:
        data = _png((1, 1, 8, 0, 1), b"\x00\x05")  # Adam7 of one pixel: one pass, one row
        assert _reference(data).tolist() == [[5]]
    assert decode_png(data) is None


def test_damage_is_left_to_opencv_to_report():
    data = bytearray(cv2.imencode(".png", _image((20, 30, 3)))[1].tobytes())
    data[len(data) // 2] ^= 0x40
    assert decode_png(bytes(data)) is None  # a CRC fails: not vouched for
    bad_filter = _png((2, 2, 8, 0, 0), b"\x00\x01\x02\x05\x03\x04")
    assert decode_png(bad_filter) is None
    raw = np.frombuffer(b"\x00\x01\x02\x05\x03\x04", np.uint8)
    assert unfilter(raw, 1, np.empty((2, 2), np.uint8)) == 1  # the row with filter type 5
    short = _png((3, 3, 8, 0, 0), b"\x00\x01\x02\x03")  # one row of three
    assert decode_png(short) is None
    plte = _chunk(b"PLTE", bytes(6))  # two colours; the image uses index 5
    assert decode_png(_png((2, 1, 8, 3, 0), b"\x00\x00\x05", plte)) is None


def test_load_mask_reads_fast_and_slow_paths_alike(tmp_path):
    from tomd_datasets.labels import NON_TRAVERSABLE_RGB, TRAVERSABLE_RGB

    truth = RNG.random((40, 50)) < 0.4
    rgb = np.where(truth[:, :, None], TRAVERSABLE_RGB, NON_TRAVERSABLE_RGB).astype(np.uint8)
    fast = tmp_path / "fast.png"
    fast.write_bytes(cv2.imencode(".png", rgb[:, :, ::-1])[1].tobytes())
    deep = tmp_path / "deep.png"  # 16-bit: OpenCV's path
    deep.write_bytes(cv2.imencode(".png", truth.astype(np.uint16) * 65535)[1].tobytes())
    assert decode_png(fast.read_bytes()) is not None
    assert decode_png(deep.read_bytes()) is None
    assert np.array_equal(load_mask(fast), truth)
    assert np.array_equal(load_mask(deep), truth)
    broken = tmp_path / "broken.png"
    data = bytearray(fast.read_bytes())
    data[60] ^= 0xFF
    broken.write_bytes(bytes(data))
    with pytest.raises(AnnotationError, match="broken.png"):
        load_mask(broken)
