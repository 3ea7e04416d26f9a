"""``tomd view``'s vocabulary: the Rerun entity paths and timelines, its settings and records.

Split from :mod:`tomd_datasets.view` (which documents the entity tree and
re-exports the public names).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import ConfigError

if TYPE_CHECKING:
    from tomd_datasets.sources.topicmap import TopicMap

APPLICATION_ID: Final = "tomd"
#: The recording's own clock: the frame's LiDAR stamp (a recording without LiDAR: its left
#: image's), ns since the Unix epoch.
TIMELINE: Final = "timestamp"
#: The frame's ``frame_index`` (LiDAR sweeps, or left images, from 0, dropped ones counted).
FRAME_TIMELINE: Final = "frame"
#: The oldest rerun-sdk whose API this module is written against (``set_time``, ``Scalars``).
RERUN_MIN_VERSION: Final = (0, 47)

RIG: Final = "rig"
LIDAR: Final = "rig/lidar"
CAMERA: Final = "rig/camera"
IMAGE: Final = "rig/camera/image"
LEFT: Final = "rig/camera/image/left"
SPARSE_DEPTH: Final = "rig/camera/image/sparse_depth"
DENSE_DEPTH: Final = "rig/camera/image/dense_depth"
MASK: Final = "rig/camera/image/mask"
PREDICTION: Final = "rig/camera/image/prediction"
LUX: Final = "lux/lux"
ILLUMINATION: Final = "lux/illumination"
GNSS: Final = "gnss"
GNSS_POSITION: Final = "gnss/position"
GNSS_TRACK: Final = "gnss/track"
IMU_ANGULAR: Final = "imu/angular_velocity"
IMU_LINEAR: Final = "imu/linear_acceleration"

#: Class names of the segmentation images (mask values: 1 traversable, 0 not).
CLASS_NAMES: Final = {0: "not trail", 1: "trail"}
#: An annotation file belongs to the frame whose LiDAR or left-image stamp is this near
#: (the tolerance of :func:`~tomd_datasets.frames.match_annotations`).
ANNOTATION_TOLERANCE_NS: Final = 1_000_000
#: The web viewer's port unless told (Rerun's own default).
DEFAULT_WEB_PORT: Final = 9090
LOOPBACK: Final = "127.0.0.1"
DEPTH_METER: Final = 256.0  # stored depth units per metre (schema.DEPTH_SCALE)
MASK_OPACITY: Final = 0.5  # the trail tinted over the image, the image still visible
#: The LiDAR points' colour (amber: apart from the trail's purple and the prediction's red).
LIDAR_RGB: Final = (255, 196, 0)
#: The predicted trail's colour (red, as ``tomd predict``'s overlay draws it); the annotated
#: trail keeps the palette's. "not trail" is drawn in neither: its pixels stay untinted.
PREDICTION_RGB: Final = (255, 48, 48)
#: The colour of the pixels of a class drawn in no colour (fully transparent).
UNTINTED: Final = (0, 0, 0, 0)

Sink = Literal["save", "serve", "spawn"]


# -- settings and records --------------------------------------------------------------------


@dataclass(frozen=True)
class ViewConfig:
    """What ``tomd view`` does; every field is a CLI option.

    Attributes:
        source: a recording (bag, MCAP, ROS2 folder, released folder, or a folder
            of them), a converted repository folder, or a Hub id ``ORG/NAME``.
        sequence: which sequence; needed when the source holds several.
        predictions: ``tomd predict``'s output folder (or its ``masks/``):
            ``masks/<sequence>/<timestamp_ns>.png`` in the annotation palette.
        save: the ``.rrd`` file to write.
        serve: serve the web viewer and the recording on loopback.
        web_port: the web viewer's port with ``serve``.
        every: log every Nth frame.
        annotations: annotation folder for a recording (default: as ``tomd convert``
            finds them, ``annotations/<sequence>/`` beside or above it).
        calibration: calibration file for a recording (default: as ``tomd convert``).
        scale_calibration: rescale K to the images' size (``--scale-calib``).
        completion: IP_Basic variant for a recording's D_d (``fast``, as convert).
        topic_map: which topic is which stream.
        revision: Hub revision of a converted repository.
    """

    source: str | Path
    sequence: str | None = None
    predictions: Path | None = None
    save: Path | None = None
    serve: bool = False
    web_port: int = DEFAULT_WEB_PORT
    every: int = 1
    annotations: Path | None = None
    calibration: Path | None = None
    scale_calibration: bool = False
    completion: Literal["fast", "multiscale"] = "fast"
    topic_map: TopicMap | None = None
    revision: str | None = None

    def validated(self) -> ViewConfig:
        """Self, after checking the options that need no files.

        Raises:
            ConfigError: naming the option.
        """
        if self.every < 1:
            raise ConfigError(f"--every must be at least 1, got {self.every}")
        if not 0 <= self.web_port < 65536:
            raise ConfigError(f"--port must be a TCP port (0-65535), got {self.web_port}")
        if self.save is not None and Path(self.save).suffix != ".rrd":
            raise ConfigError(f"--save {self.save}: the file must end in .rrd")
        if self.completion not in ("fast", "multiscale"):
            raise ConfigError(f"--completion must be fast or multiscale, got {self.completion!r}")
        return self


@dataclass
class ViewFrame:
    """One frame as logged, from either kind of source (units as the dataset's columns).

    Attributes:
        index: ``frame_index``; timestamp_ns: the LiDAR stamp (ns), or the left image's
            for a recording without LiDAR (the camera clock).
        left: the left image as PNG or JPEG bytes (the recorded ones where kept, as
            ``tomd convert`` stores them).
        xyz: (N, 3) float32 points in the LiDAR frame, metres; ``None`` without LiDAR.
        sparse_depth, dense_depth: H×W uint16, metres × 256, 0 = none; ``None``
            without LiDAR.
        mask: H×W uint8, 1 traversable, or ``None`` (unlabelled).
        lux: lux or ``None``; gnss: (latitude, longitude in degrees, altitude in metres)
            or ``None``;
        angular_velocity (rad/s), linear_acceleration (m/s²): or ``None``.
    """

    index: int
    timestamp_ns: int
    left: bytes
    xyz: npt.NDArray[np.float32] | None
    sparse_depth: npt.NDArray[np.uint16] | None
    dense_depth: npt.NDArray[np.uint16] | None
    mask: npt.NDArray[np.uint8] | None = None
    lux: float | None = None
    gnss: tuple[float, float, float] | None = None
    angular_velocity: tuple[float, float, float] | None = None
    linear_acceleration: tuple[float, float, float] | None = None


@dataclass
class ViewReport:
    """What :func:`view` logged: per entity path, the frames it has a value at."""

    sequence: str
    source: str
    kind: Literal["recording", "dataset"]
    frames: int = 0
    #: a recording's frame clock: ``lidar``, or ``camera`` for one without LiDAR
    clock: str | None = None
    entities: dict[str, int] = field(default_factory=dict)
    saved: Path | None = None
    url: str | None = None
    spawned: bool = False
    note: str | None = None
    #: the Rerun recording stream; with ``serve`` its relay lives as long as it is referenced
    stream: Any = field(default=None, repr=False)

    def count(self, entity: str) -> None:
        self.entities[entity] = self.entities.get(entity, 0) + 1

    def summary(self) -> str:
        """One paragraph for the terminal."""
        kind: str = self.kind
        if self.clock == "camera":
            kind += ", on the left camera's clock: no LiDAR, so no points or depth"
        parts = [f"{self.sequence}: {self.frames} frames from {self.source} ({kind})"]
        labelled = self.entities.get(MASK, 0)
        parts.append(f"{labelled} labelled")
        if PREDICTION in self.entities:
            parts.append(f"{self.entities[PREDICTION]} with predictions")
        lines = [", ".join(parts)]
        if self.saved is not None:
            lines.append(f"wrote {self.saved} (open it with: rerun {self.saved})")
        if self.url is not None:
            lines.append(f"web viewer (this machine only): {self.url}")
        if self.spawned:
            lines.append("sent to a spawned Rerun viewer")
        if self.note:
            lines.append(self.note)
        return "\n".join(lines)
