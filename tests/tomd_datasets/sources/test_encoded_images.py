"""Encoded images keep their bytes only when those bytes decode to the same RGB pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tomd_datasets.errors import DecodeError
from tomd_datasets.sources._image import decode_encoded


def _enc(ext: str, img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


def test_colour_png_and_jpeg_pass_through():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (12, 20, 3), dtype=np.uint8)
    png = _enc(".png", bgr)
    got = decode_encoded(png, "x.png")
    assert got.encoded == png
    assert got.format == "png"
    assert np.array_equal(got.rgb, bgr[:, :, ::-1])
    jpg = _enc(".jpg", bgr)
    got = decode_encoded(jpg, "x.jpg")
    assert got.encoded == jpg
    assert got.format == "jpeg"
    assert np.array_equal(got.rgb, cv2.imdecode(np.frombuffer(jpg, np.uint8), 1)[:, :, ::-1])


@pytest.mark.parametrize(
    "img",
    [
        np.full((6, 8), 7, np.uint8),  # grey
        np.full((6, 8, 4), 9, np.uint8),  # BGRA
        np.full((6, 8, 3), 1000, np.uint16),  # 16-bit colour
    ],
    ids=["grey", "rgba", "16-bit"],
)
def test_other_pngs_are_re_encoded(img):
    got = decode_encoded(_enc(".png", img), "x.png")
    assert got.encoded is None
    assert got.rgb.dtype == np.uint8
    assert got.rgb.shape == (6, 8, 3)


def test_corrupt_bytes_name_the_file():
    with pytest.raises(DecodeError, match=r"left/1\.png: image does not decode"):
        decode_encoded(b"\x89PNG\r\n\x1a\nnot really", "left/1.png")
    with pytest.raises(DecodeError, match="empty.png"):
        decode_encoded(b"", "empty.png")
