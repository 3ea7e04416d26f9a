"""One frame of the clock with everything matched to it (:class:`Frame`).

Split from :mod:`tomd_datasets.frames`, which re-exports it and makes frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tomd_datasets._frame_report import Clock
from tomd_datasets.errors import FrameError
from tomd_datasets.sources.records import CameraImage, GnssFix, ImuReading, PointCloud, Twist

__all__ = ["Frame"]


@dataclass
class Frame:
    """One message of the clock with everything matched to it (units as in ``records``).

    On the LiDAR clock a frame is a sweep; on the camera clock, a left image
    (``timestamp_ns == left_timestamp_ns``), with the nearest sweep where one
    was in tolerance (``sweep``, else ``None``). ``index`` counts the
    sequence's messages of the clock from 0 (dropped ones included), so it
    identifies the sweep (or image) in the recording whatever was dropped.
    ``left_image`` / ``right_image`` carry the images' sizes, their recorded
    bytes where those decode to exactly the pixels (``left_encoded``: a
    released 8-bit colour PNG, a bag's ``CompressedImage``), and the pixels
    (``left`` / ``right``: H×W×3 uint8 RGB), decoded on first use where the
    bytes were only checked (see ``assemble_frames(lazy_images=...)``).
    """

    sequence: str
    index: int
    timestamp_ns: int
    left_image: CameraImage
    left_timestamp_ns: int
    sweep: PointCloud | None = None
    lidar_timestamp_ns: int | None = None
    clock: Clock = "lidar"
    right_image: CameraImage | None = None
    right_timestamp_ns: int | None = None
    lux: float | None = None
    gnss: GnssFix | None = None
    gnss_timestamp_ns: int | None = None
    imu: ImuReading | None = None
    cmd_vel: Twist | None = None

    @property
    def cloud(self) -> PointCloud:
        """The LiDAR sweep.

        Raises:
            FrameError: a camera-clock frame without one (see ``sweep``).
        """
        if self.sweep is None:
            raise FrameError(
                f"{self.sequence}: frame {self.index} (camera clock, {self.timestamp_ns}) "
                "has no LiDAR sweep"
            )
        return self.sweep

    @property
    def left(self) -> npt.NDArray[np.uint8]:
        """The left image, H×W×3 uint8 RGB (decoded now if only checked so far)."""
        return self.left_image.pixels

    @property
    def right(self) -> npt.NDArray[np.uint8] | None:
        return None if self.right_image is None else self.right_image.pixels

    @property
    def left_encoded(self) -> bytes | None:
        return self.left_image.encoded

    @property
    def right_encoded(self) -> bytes | None:
        return None if self.right_image is None else self.right_image.encoded
