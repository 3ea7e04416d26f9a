"""Stored images → arrays: PNG bytes decoded (OpenCV), checked, and resized.

The decoding half of :mod:`.loading` (re-exported there): :class:`.Decoder`,
the resized copy and ``tomd validate`` all decode through these.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.dataset._depth import depth_from_png_units
from tomd_datasets.errors import DatasetError

__all__ = [
    "decode_depth",
    "decode_image",
    "decode_mask_png",
    "resize_colour",
    "resize_nearest",
]


def _payload(value: Any) -> bytes | None:
    if value is None:
        return None
    if isinstance(value, dict):
        b = value.get("bytes")
        if b is None and value.get("path"):
            return Path(value["path"]).read_bytes()
        return None if b is None else bytes(b)
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    # a PIL image (a dataset loaded without decode=False)
    buf = np.asarray(value)
    ok, enc = cv2.imencode(".png", buf if buf.ndim == 2 else cv2.cvtColor(buf, cv2.COLOR_RGB2BGR))
    return enc.tobytes() if ok else None


def _imdecode(data: bytes, flags: int, what: str) -> npt.NDArray[Any]:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise DatasetError(f"{what}: stored image does not decode")
    return np.asarray(img)


def decode_image(value: Any, what: str = "image") -> npt.NDArray[np.uint8]:
    """A stored colour image (PNG bytes / Image dict / PIL) → H×W×3 uint8 RGB."""
    data = _payload(value)
    if data is None:
        raise DatasetError(f"{what}: no image stored")
    # decoded straight to RGB: no BGR → RGB pass over the pixels
    return np.asarray(_imdecode(data, cv2.IMREAD_COLOR_RGB, what), np.uint8)


def _depth_u16(value: Any, what: str) -> npt.NDArray[np.uint16]:
    """A stored depth PNG → its H×W uint16 values (metres × :data:`schema.DEPTH_SCALE`)."""
    data = _payload(value)
    if data is None:
        raise DatasetError(f"{what}: no depth stored")
    raw = _imdecode(data, cv2.IMREAD_UNCHANGED, what)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(
            f"{what}: depth must be a 16-bit one-channel PNG, got {raw.dtype} {raw.shape}"
        )
    return raw


def decode_depth(value: Any, what: str = "depth") -> npt.NDArray[np.float32]:
    """A stored depth PNG → H×W float32 metres (uint16 / 256; 0 = no depth)."""
    return depth_from_png_units(_depth_u16(value, what))


def _mask_raw(value: Any, what: str) -> npt.NDArray[np.uint8] | None:
    data = _payload(value)
    if data is None:
        return None
    m = _imdecode(data, cv2.IMREAD_UNCHANGED, what)
    if m.ndim != 2:
        raise DatasetError(f"{what}: mask must be one-channel, got shape {m.shape}")
    return np.asarray(m)


def decode_mask_png(value: Any, what: str = "mask") -> npt.NDArray[np.uint8] | None:
    """A stored mask PNG → H×W uint8 0/1, or ``None`` when the frame is unlabelled."""
    m = _mask_raw(value, what)
    return None if m is None else (m > 0).astype(np.uint8)


# -- resizing (one home: the Decoder and the resized copy both call these) -------------------


def resize_colour(img: npt.NDArray[np.uint8], size: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """A colour image at ``size = (width, height)``: area averaging when shrinking both
    sides, bilinear otherwise (channel order does not matter: channels are independent)."""
    w, h = size
    h0, w0 = img.shape[:2]
    if (w, h) == (w0, h0):
        return img
    interp = cv2.INTER_AREA if w < w0 and h < h0 else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(img, (w, h), interpolation=interp), np.uint8)


def resize_nearest(img: npt.NDArray[Any], size: tuple[int, int]) -> npt.NDArray[Any]:
    """Depth or mask values at ``size``: nearest neighbour, so no value is invented."""
    w, h = size
    if img.shape[:2] == (h, w):
        return img
    return np.asarray(cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST))
