"""The in-memory records every source yields, and the synthetic world emits.

Time is integer nanoseconds since the Unix epoch. Lengths are metres, angles
radians, images H×W×3 uint8 RGB. These types are the contract between readers
(bags, MCAP, released folders), the synthetic writer, and frame assembly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Final, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

__all__ = [
    "BAD_ROWS",
    "OUSTER_DTYPE",
    "BadRows",
    "CameraImage",
    "GnssFix",
    "ImuReading",
    "PointCloud",
    "Sample",
    "Stream",
    "Twist",
]


#: What a damaged CSV row or an undecodable message does: ``error`` refuses the sequence
#: where it is a CSV row (a bag's message drops the frames that read it, as ever);
#: ``skip`` leaves the row or message out, counted (``tomd convert --bad-rows``).
BadRows = Literal["error", "skip"]
BAD_ROWS: Final[tuple[BadRows, ...]] = ("error", "skip")


class Stream(StrEnum):
    """The logical sensor streams of the TOMD rig."""

    LIDAR = "lidar"
    LEFT = "left"
    RIGHT = "right"
    IMU = "imu"
    GNSS = "gnss"
    LUX = "lux"
    CMD_VEL = "cmd_vel"


#: The ouster-ros ``PointCloud2`` point layout (point_step 48). Readers never rely
#: on it: they build the dtype from each message's own ``fields``. The synthetic
#: world writes exactly this layout.
OUSTER_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "t", "reflectivity", "ring", "ambient", "range"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2", "<u2", "<u4"],
        "offsets": [0, 4, 8, 16, 20, 24, 26, 28, 32],
        "itemsize": 48,
    }
)


@dataclass(frozen=True)
class PointCloud:
    """One LiDAR sweep.

    Attributes:
        points: structured array of shape (height·width,) whose fields include
            ``x``, ``y``, ``z`` (float32, metres, LiDAR frame) and, when the
            source has it, ``intensity``. From a bag it is a zero-copy view of
            the message buffer. No-return points are all-zero.
        height: rows (beams) of an organised cloud, 1 if unorganised.
        width: columns of an organised cloud, N if unorganised.
    """

    points: npt.NDArray[np.void]
    height: int
    width: int

    @property
    def fields(self) -> tuple[str, ...]:
        names = self.points.dtype.names
        return tuple(names) if names else ()

    def xyz(self) -> npt.NDArray[np.float32]:
        """(N, 3) float32 coordinates (a copy when the fields are not packed)."""
        p = self.points
        return np.stack([p["x"], p["y"], p["z"]], axis=-1).astype(np.float32, copy=False)

    def intensity(self) -> npt.NDArray[np.float32]:
        """(N,) float32 intensity, zeros when the source has none."""
        if "intensity" in self.fields:
            return self.points["intensity"].astype(np.float32, copy=False)
        return np.zeros(len(self.points), np.float32)

    def __len__(self) -> int:
        return len(self.points)


class ImuReading(NamedTuple):
    """``sensor_msgs/Imu`` content: orientation quaternion (x, y, z, w), rad/s, m/s²."""

    orientation: tuple[float, float, float, float]
    angular_velocity: tuple[float, float, float]
    linear_acceleration: tuple[float, float, float]


class GnssFix(NamedTuple):
    """``sensor_msgs/NavSatFix`` content.

    ``status`` follows NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS (RTK).
    ``covariance`` is the row-major 3×3 ENU position covariance in m².
    """

    latitude: float
    longitude: float
    altitude: float
    status: int
    covariance: tuple[float, ...]
    covariance_type: int


class Twist(NamedTuple):
    """``geometry_msgs/Twist`` content: m/s and rad/s in the robot frame."""

    linear: tuple[float, float, float]
    angular: tuple[float, float, float]


class CameraImage:
    """One camera image: its size, its pixels (decoded on first use), and its recorded bytes.

    ``encoded`` holds the bytes as recorded (a released PNG, a bag's
    ``CompressedImage``) when every reader decodes them to exactly ``pixels``
    (8-bit colour PNG or JPEG), so a writer can store them as they are without
    decoding; else ``None``.

    Raises (from ``pixels``):
        DecodeError: the bytes do not decode, naming the file or topic.
    """

    __slots__ = ("_decode", "_pixels", "encoded", "height", "width")

    def __init__(
        self,
        width: int,
        height: int,
        *,
        pixels: npt.NDArray[np.uint8] | None = None,
        decode: Callable[[], npt.NDArray[np.uint8]] | None = None,
        encoded: bytes | None = None,
    ) -> None:
        if pixels is None and decode is None:
            raise ValueError("CameraImage needs pixels or a decoder")
        self.width, self.height = int(width), int(height)
        self._pixels, self._decode = pixels, decode
        self.encoded = encoded

    @staticmethod
    def of(pixels: npt.NDArray[np.uint8], encoded: bytes | None = None) -> CameraImage:
        """An image whose pixels are at hand (H×W×3 uint8 RGB)."""
        return CameraImage(
            int(pixels.shape[1]), int(pixels.shape[0]), pixels=pixels, encoded=encoded
        )

    @property
    def pixels(self) -> npt.NDArray[np.uint8]:
        """H×W×3 uint8 RGB (decoded once, on first use)."""
        if self._pixels is None:
            assert self._decode is not None
            self._pixels = self._decode()
        return self._pixels

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.height, self.width, 3)


@dataclass(frozen=True)
class Sample:
    """One timestamped message of one stream, decoded on demand.

    ``value()`` returns, by stream: LIDAR → :class:`PointCloud`; LEFT/RIGHT →
    H×W×3 uint8 RGB array; IMU → :class:`ImuReading`; GNSS → :class:`GnssFix`;
    LUX → float (lux); CMD_VEL → :class:`Twist`. Decoding is deferred so frame
    assembly pays only for the images it keeps.

    An image that arrives encoded (a released PNG, a bag's ``CompressedImage``)
    also offers ``image()``: a :class:`CameraImage` with the recorded bytes
    (``encoded`` is set), checked but decoded only when its pixels are asked
    for, so a writer can store those bytes as they are; for other images
    ``image()`` wraps ``value()``.

    Raises (from ``value()`` / ``image()``):
        DecodeError: the payload is corrupt; the message names file and topic.
    """

    stream: Stream
    timestamp_ns: int
    topic: str
    decode: Callable[[], Any]
    encoded: Callable[[], CameraImage] | None = None

    def value(self) -> Any:
        return self.decode()

    def image(self) -> CameraImage:
        """The image with its recorded bytes where they can be stored as they are."""
        if self.encoded is None:
            return CameraImage.of(self.decode())
        return self.encoded()
