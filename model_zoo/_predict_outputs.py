"""What ``tomd predict`` writes: mask files (whole or not at all), overlays, the overlay video.

Split from :mod:`model_zoo.predict`, which re-exports :func:`overlay_image` and the
overlay's colour and opacity.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import ConfigError

from .errors import ModelError

__all__ = [
    "OVERLAY_ALPHA",
    "OVERLAY_RGB",
    "OverlayVideo",
    "atomic_write",
    "encode_png_rgb",
    "overlay_image",
]

#: The trail's colour in the overlay (the prediction red, as the demo's figures draw it),
#: and how much of it covers the image.
OVERLAY_RGB: Final = (255, 0, 0)
OVERLAY_ALPHA: Final = 0.45


def atomic_write(path: Path, data: bytes) -> None:
    """``path`` holds ``data`` whole or not at all (an interrupt leaves no half file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def encode_png_rgb(rgb: npt.NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - cv2 encodes every uint8 RGB image
        raise ModelError(f"PNG encoding failed for a {rgb.shape} image")
    return bytes(buf.tobytes())


def overlay_image(
    left: npt.NDArray[np.uint8], mask: npt.NDArray[np.uint8]
) -> npt.NDArray[np.uint8]:
    """``left`` (H×W×3 RGB) with the traversable pixels of ``mask`` tinted :data:`OVERLAY_RGB`."""
    out = left.copy()
    sel = mask.astype(bool)
    tint = np.asarray(OVERLAY_RGB, np.float32)
    out[sel] = np.rint((1 - OVERLAY_ALPHA) * left[sel] + OVERLAY_ALPHA * tint).astype(np.uint8)
    return out


class OverlayVideo:
    """``overlay/<sequence>.mp4``: H.264 (libx264, yuv420p) through PyAV, stamped in ms.

    Frames are stamped with their own times (the left image's stamp), so the
    video plays at the recording's pace whatever ``--every`` skipped.
    """

    def __init__(self, path: Path, rate: float) -> None:
        try:
            import av  # heavy: PyAV (FFmpeg), only when an overlay is written
        except ImportError as err:
            raise ConfigError(
                "the overlay video needs PyAV: pip install 'tomd-datasets[models]' "
                "(or pass --no-overlay)"
            ) from err
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._av = av
        self.container = av.open(str(path), mode="w")
        self.stream: Any = None
        self.rate = Fraction(rate).limit_denominator(1000)
        self.t0: int | None = None
        self.last_pts = -1

    def add(self, rgb: npt.NDArray[np.uint8], t_ns: int) -> None:
        h, w = rgb.shape[:2]
        if self.stream is None:
            self.stream = self.container.add_stream("libx264", rate=self.rate)
            # yuv420p (what every player decodes) needs even sides: pad by one pixel
            self.stream.width, self.stream.height = w + w % 2, h + h % 2
            self.stream.pix_fmt = "yuv420p"
            self.stream.codec_context.time_base = Fraction(1, 1000)
            self.t0 = t_ns
        if w % 2 or h % 2:
            rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        assert self.t0 is not None
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        pts = max(self.last_pts + 1, round((t_ns - self.t0) / 1e6))
        frame.pts, frame.time_base = pts, Fraction(1, 1000)
        self.last_pts = pts
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        try:
            if self.stream is not None:
                for packet in self.stream.encode(None):
                    self.container.mux(packet)
        finally:
            self.container.close()
        if self.stream is None:  # no frame: an empty container is no video
            self.path.unlink(missing_ok=True)
