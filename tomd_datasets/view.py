"""``tomd view``: one sequence of a recording or of a converted repository, as a Rerun recording.

``SRC`` is anything ``tomd inspect`` reads (ROS1 bags, ROS2 folders, MCAP,
released folders), whose frames come from the same assembly as conversion
(the LiDAR clock, :func:`~tomd_datasets.frames.assemble_frames`; D_s and D_d by
the converter's own :func:`~tomd_datasets.dataset.builder.sparse_depth` /
:func:`~tomd_datasets.dataset.builder.dense_depth`), or a converted repository
(a folder with ``tomd_info.json``, or a Hub id), whose stored rows are shown as
they are. Every entity of a frame is logged at the frame's LiDAR stamp on the
:data:`TIMELINE` timeline (integer ns since the epoch, the dataset's
``timestamp_ns``), and at its ``frame_index`` on :data:`FRAME_TIMELINE`.

The entity tree (paths are the constants below)::

    rig                               view coordinates: LiDAR frame, x forward, y left, z up
    rig/lidar                         Points3D: the sweep in metres (no-return points left out);
                                      from a converted repository, which stores no cloud, D_s
                                      back-projected (the points the camera sees)
    rig/camera                        Transform3D: the extrinsics, p_cam = R p_lidar + t
    rig/camera/image                  Pinhole: K and the image size, so the viewer projects the
                                      points onto the images below; AnnotationContext of the
                                      two classes (1 trail, 0 not trail) in the palette colours
    rig/camera/image/left             the left image (its recorded PNG/JPEG bytes where stored)
    rig/camera/image/sparse_depth     D_s, DepthImage (uint16, 1/256 m, 0 = none, as stored)
    rig/camera/image/dense_depth      D_d, the same
    rig/camera/image/mask             the annotation, SegmentationImage (labelled frames only)
    rig/camera/image/prediction       ``--predictions DIR``: ``tomd predict``'s masks
    lux/lux                           Scalars: lux at the frame time
    lux/illumination                  Scalars: 0 low, 1 medium, 2 high (the benchmark's bins)
    gnss                              view coordinates: east, north, up (metres), a local
                                      tangent plane at the first fix (no map tiles fetched)
    gnss/position                     Points3D: the fix; gnss/track (static): the whole track
    imu/angular_velocity              Scalars x, y, z (rad/s)
    imu/linear_acceleration           Scalars x, y, z (m/s²)

The viewer's pinhole puts the centre of the top-left pixel at (0.5, 0.5); the
published K puts it at (1, 1) (:data:`~tomd_datasets.rig.PIXEL_ORIGIN`, the
paper's ``− (1, 1)``). The logged K is shifted by ``0.5 − PIXEL_ORIGIN`` so
that the viewer projects each LiDAR point onto the pixel where D_s holds it.

Where it goes: ``save`` writes an ``.rrd`` file (open it with ``rerun FILE``);
``serve`` serves Rerun's web viewer and the recording on loopback only (nothing
listens beyond this machine); with neither, a native viewer is spawned where
one can be (a display, and Rerun's analytics off: :mod:`tomd_datasets._telemetry`),
else ``<sequence>.rrd`` is written. Rerun is an optional extra
(``pip install 'tomd-datasets[view]'``), imported only here.
"""

from __future__ import annotations

import heapq
import os
import socket
import sys
import urllib.parse
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from tomd_datasets import inputs
from tomd_datasets._telemetry import WEB_VIEWER_NO_ANALYTICS
from tomd_datasets.dataset import schema
from tomd_datasets.errors import ConfigError, DatasetError, DecodeError, DependencyError
from tomd_datasets.inputs import INPUT_LABELS
from tomd_datasets.labels import (
    NON_TRAVERSABLE_RGB,
    TRAVERSABLE_RGB,
    illumination_index,
    load_mask,
)
from tomd_datasets.rig import PIXEL_ORIGIN, Calibration, parse_calibration
from tomd_datasets.sources.base import SourceSpec, discover_sources

if TYPE_CHECKING:
    from tomd_datasets.sources.topicmap import TopicMap

__all__ = [
    "ANNOTATION_TOLERANCE_NS",
    "APPLICATION_ID",
    "CAMERA",
    "CLASS_NAMES",
    "DEFAULT_WEB_PORT",
    "DENSE_DEPTH",
    "FRAME_TIMELINE",
    "GNSS",
    "GNSS_POSITION",
    "GNSS_TRACK",
    "ILLUMINATION",
    "IMAGE",
    "IMU_ANGULAR",
    "IMU_LINEAR",
    "LEFT",
    "LIDAR",
    "LUX",
    "MASK",
    "PREDICTION",
    "RERUN_MIN_VERSION",
    "RIG",
    "SPARSE_DEPTH",
    "TIMELINE",
    "ViewConfig",
    "ViewFrame",
    "ViewReport",
    "backproject",
    "view",
    "viewer_intrinsics",
    "web_viewer_url",
]

#: The Rerun application the recordings belong to (one recording id per sequence).
APPLICATION_ID: Final = "tomd"
#: The recording's own clock: the frame's LiDAR stamp, ns since the Unix epoch.
TIMELINE: Final = "timestamp"
#: The frame's ``frame_index`` (LiDAR sweeps from 0, dropped ones counted).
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
_LOOPBACK: Final = "127.0.0.1"
_DEPTH_METER: Final = 256.0  # stored depth units per metre (schema.DEPTH_SCALE)
_MASK_OPACITY: Final = 0.4  # the trail over the image, the image still visible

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
        index: ``frame_index``; timestamp_ns: the LiDAR stamp (ns).
        left: the left image as PNG or JPEG bytes (the recorded ones where kept, as
            ``tomd convert`` stores them).
        xyz: (N, 3) float32 points in the LiDAR frame, metres.
        sparse_depth, dense_depth: H×W uint16, metres × 256, 0 = none.
        mask: H×W uint8, 1 traversable, or ``None`` (unlabelled).
        lux: lux or ``None``; gnss: (latitude, longitude in degrees, altitude in metres)
            or ``None``;
        angular_velocity (rad/s), linear_acceleration (m/s²): or ``None``.
    """

    index: int
    timestamp_ns: int
    left: bytes
    xyz: npt.NDArray[np.float32]
    sparse_depth: npt.NDArray[np.uint16]
    dense_depth: npt.NDArray[np.uint16]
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
        parts = [f"{self.sequence}: {self.frames} frames from {self.source} ({self.kind})"]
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


# -- Rerun, behind one door --------------------------------------------------------------------


def _import_rerun() -> Any:
    """The ``rerun`` module, checked; the one place that imports it.

    Raises:
        ConfigError: rerun-sdk is not installed (naming the extra).
        DependencyError: it is older than :data:`RERUN_MIN_VERSION`.
    """
    try:
        import rerun as rr  # heavy: rerun-sdk (Arrow, a Rust extension), only for tomd view
    except ImportError as err:
        raise ConfigError(
            "tomd view needs Rerun: pip install 'tomd-datasets[view]' (or pip install rerun-sdk)"
        ) from err
    version = tuple(int(x) for x in str(rr.__version__).split(".")[:2] if x.isdigit())
    if version < RERUN_MIN_VERSION:
        want = ".".join(map(str, RERUN_MIN_VERSION))
        raise DependencyError(
            f"tomd view needs rerun-sdk >= {want}, found {rr.__version__}: "
            "pip install -U 'tomd-datasets[view]'"
        )
    return rr


def viewer_intrinsics(calib: Calibration) -> npt.NDArray[np.float64]:
    """K with the viewer's pixel convention (top-left pixel centre at 0.5, not at PIXEL_ORIGIN)."""
    k = np.array(calib.K, np.float64)
    k[0, 2] += 0.5 - PIXEL_ORIGIN
    k[1, 2] += 0.5 - PIXEL_ORIGIN
    return k


def _static_entities(rr: Any, rec: Any, calib: Calibration, size: tuple[int, int]) -> None:
    rec.log(RIG, rr.ViewCoordinates.FLU, static=True)
    rec.log(GNSS, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        CAMERA,
        rr.Transform3D(
            translation=np.asarray(calib.t, np.float64),
            mat3x3=np.asarray(calib.R, np.float64),
            relation=rr.TransformRelation.ChildFromParent,
        ),
        static=True,
    )
    rec.log(
        IMAGE,
        rr.Pinhole(
            image_from_camera=viewer_intrinsics(calib),
            resolution=[size[0], size[1]],
            camera_xyz=rr.ViewCoordinates.RDF,
        ),
        rr.AnnotationContext(
            [
                rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=name, color=colour))
                for i, name, colour in (
                    (0, CLASS_NAMES[0], NON_TRAVERSABLE_RGB),
                    (1, CLASS_NAMES[1], TRAVERSABLE_RGB),
                )
            ]
        ),
        static=True,
    )
    rec.log(LUX, rr.SeriesLines(names=["lux"]), static=True)
    rec.log(ILLUMINATION, rr.SeriesLines(names=["0 low, 1 medium, 2 high"]), static=True)
    for path in (IMU_ANGULAR, IMU_LINEAR):
        rec.log(path, rr.SeriesLines(names=["x", "y", "z"]), static=True)


def _log_frame(
    rr: Any,
    rec: Any,
    f: ViewFrame,
    prediction: npt.NDArray[np.uint8] | None,
    enu: tuple[float, float, float] | None,
    rep: ViewReport,
) -> None:
    rec.set_time(TIMELINE, timestamp=np.datetime64(f.timestamp_ns, "ns"))
    rec.set_time(FRAME_TIMELINE, sequence=f.index)
    logged: list[tuple[str, Any]] = [
        (LIDAR, rr.Points3D(f.xyz, radii=rr.Radius.ui_points(1.5))),
        (SPARSE_DEPTH, rr.DepthImage(f.sparse_depth, meter=_DEPTH_METER)),
        (DENSE_DEPTH, rr.DepthImage(f.dense_depth, meter=_DEPTH_METER)),
    ]
    logged.append((LEFT, rr.EncodedImage(contents=f.left, media_type=_media_type(f.left))))
    if f.mask is not None:
        logged.append((MASK, rr.SegmentationImage(f.mask, opacity=_MASK_OPACITY)))
    if prediction is not None:
        logged.append((PREDICTION, rr.SegmentationImage(prediction, opacity=_MASK_OPACITY)))
    if f.lux is not None and np.isfinite(f.lux):
        logged.append((LUX, rr.Scalars([f.lux])))
        logged.append((ILLUMINATION, rr.Scalars([float(illumination_index(f.lux))])))
    if enu is not None:
        logged.append((GNSS_POSITION, rr.Points3D([enu], radii=rr.Radius.ui_points(6))))
    if f.angular_velocity is not None:
        logged.append((IMU_ANGULAR, rr.Scalars(list(f.angular_velocity))))
    if f.linear_acceleration is not None:
        logged.append((IMU_LINEAR, rr.Scalars(list(f.linear_acceleration))))
    for path, entity in logged:
        rec.log(path, entity)
        rep.count(path)
    rep.frames += 1


def _media_type(data: bytes) -> str:
    """The image's MIME type from its first bytes (what the viewer decodes it as)."""
    if data.startswith(b"\x89PNG"):
        return "image/png"
    if data.startswith(b"\xff\xd8"):
        return "image/jpeg"
    raise DatasetError(f"left image: neither PNG nor JPEG (starts {data[:4]!r})")


class _LocalTangentPlane:
    """East, north, up in metres from the first fix given (an equirectangular plane on the
    WGS-84 equatorial radius: for a trail a few km long the error is below 0.1 %)."""

    RADIUS_M: Final = 6_378_137.0

    def __init__(self) -> None:
        self.origin: tuple[float, float, float] | None = None

    def enu(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        if self.origin is None:
            self.origin = (lat, lon, alt)
        lat0, lon0, alt0 = self.origin
        east = np.radians(lon - lon0) * np.cos(np.radians(lat0)) * self.RADIUS_M
        north = np.radians(lat - lat0) * self.RADIUS_M
        return float(east), float(north), alt - alt0


def _blueprint(rr: Any) -> Any:
    """The layout: the camera with the LiDAR projected on it and the trail over it, D_s and
    D_d beside it, the rig in 3D, the GNSS track, and the time series."""
    rrb = rr.blueprint
    camera = [f"/{LEFT}", f"/{MASK}", f"/{PREDICTION}", f"/{LIDAR}"]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="camera, LiDAR, trail", origin=f"/{IMAGE}", contents=camera),
                rrb.Horizontal(
                    rrb.Spatial2DView(
                        name=INPUT_LABELS[inputs.SPARSE_DEPTH],
                        origin=f"/{IMAGE}",
                        contents=f"/{SPARSE_DEPTH}",
                    ),
                    rrb.Spatial2DView(
                        name=INPUT_LABELS[inputs.DENSE_DEPTH],
                        origin=f"/{IMAGE}",
                        contents=f"/{DENSE_DEPTH}",
                    ),
                ),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="rig (LiDAR frame)", origin=f"/{RIG}"),
                rrb.Spatial3DView(name="GNSS (east, north, up)", origin=f"/{GNSS}"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="lux", origin=f"/{LUX}"),
                rrb.TimeSeriesView(name="illumination", origin=f"/{ILLUMINATION}"),
                rrb.TimeSeriesView(name="IMU angular velocity (rad/s)", origin=f"/{IMU_ANGULAR}"),
                rrb.TimeSeriesView(name="IMU acceleration (m/s²)", origin=f"/{IMU_LINEAR}"),
            ),
            column_shares=[3, 2, 2],
        ),
        collapse_panels=True,
    )


# -- where the recording goes ------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((_LOOPBACK, 0))
        return int(s.getsockname()[1])


def web_viewer_url(port: int, relay_uri: str) -> str:
    """The loopback web viewer's address, connected to ``relay_uri``, fetching nothing outside.

    Beyond the recording the viewer would ask ``app.rerun.io`` for its examples
    (the welcome screen) and send usage statistics; the query turns both off:
    no welcome screen, the examples manifest looked for on the loopback server
    itself, and :data:`~tomd_datasets._telemetry.WEB_VIEWER_NO_ANALYTICS`.
    """
    base = f"http://{_LOOPBACK}:{port}"
    query = urllib.parse.urlencode(
        {"url": relay_uri, "hide_welcome_screen": "1", "manifest_url": f"{base}/examples.json"}
    )
    return f"{base}/?{query}&{WEB_VIEWER_NO_ANALYTICS}"


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _open_sinks(rr: Any, rec: Any, cfg: ViewConfig, sequence: str, rep: ViewReport) -> None:
    """Attach the file, the loopback servers or a spawned viewer to ``rec`` (see the module)."""
    save = cfg.save
    if save is None and not cfg.serve:
        if not _has_display():
            rep.note = "no display here, so no viewer was spawned"
        elif rr.bindings.analytics_allowed():
            rep.note = (
                "no viewer spawned: Rerun's viewer reports usage statistics unless "
                "`rerun analytics disable` was run"
            )
        else:
            rec.spawn(connect=True, default_blueprint=_blueprint(rr))
            rep.spawned = True
            return
        save = Path(f"{sequence}.rrd")
    sinks: list[Any] = []
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))
        rep.saved = save
    if cfg.serve:
        port = cfg.web_port or _free_port()
        relay = rr.RelayServerSink(bind_ip=_LOOPBACK, port=_free_port())
        sinks.append(relay)
        rep.url = web_viewer_url(port, relay.uri)
        rec.set_sinks(*sinks, default_blueprint=_blueprint(rr))
        try:
            rr.serve_web_viewer(bind_ip=_LOOPBACK, web_port=port, open_browser=False)
        except RuntimeError as err:  # rerun raises RuntimeError for a port in use
            raise ConfigError(f"--port {port}: cannot serve the web viewer ({err})") from err
        return
    rec.set_sinks(*sinks, default_blueprint=_blueprint(rr))


# -- recordings ------------------------------------------------------------------------------


class _StampedFiles:
    """Mask files named by timestamp (``<ns>.png``, or any stem ``parse_timestamp`` reads)."""

    def __init__(self, files: Sequence[Path]) -> None:
        from tomd_datasets.timestamps import parse_timestamp

        stamped: list[tuple[int, Path]] = []
        for p in files:
            try:
                stamped.append((parse_timestamp(p.stem), p))
            except DecodeError:
                continue  # not a mask of a frame: tomd convert reports these
        stamped.sort()
        self.times = np.asarray([t for t, _ in stamped], np.int64)
        self.paths = [p for _, p in stamped]

    def __len__(self) -> int:
        return len(self.paths)

    def near(self, stamps: Sequence[int], tolerance_ns: int) -> Path | None:
        """The file stamped nearest to one of ``stamps``, within ``tolerance_ns``."""
        best: tuple[int, Path] | None = None
        for t in stamps:
            j = int(np.searchsorted(self.times, t))
            for k in (j - 1, j):
                if 0 <= k < len(self.times):
                    d = abs(int(self.times[k]) - t)
                    if d <= tolerance_ns and (best is None or d < best[0]):
                        best = (d, self.paths[k])
        return None if best is None else best[1]


def _pick_sequence(names: Sequence[str], wanted: str | None, where: str) -> str:
    if wanted is not None:
        if wanted not in names:
            raise ConfigError(
                f"{where}: no sequence {wanted!r}; it holds {', '.join(names) or 'none'}"
            )
        return wanted
    if len(names) != 1:
        raise ConfigError(
            f"{where} holds {len(names)} sequences ({', '.join(names)}): pick one with --sequence"
        )
    return names[0]


def _recording_frames(spec: SourceSpec, cfg: ViewConfig) -> Iterator[tuple[ViewFrame, Calibration]]:
    """The frames of a recording, converted as ``tomd convert`` would (D_s, D_d, mask)."""
    # heavy: datasets (the converter's builder), rosbags (the readers); only for a recording
    from tomd_datasets.dataset.builder import dense_depth, encode_png, sparse_depth
    from tomd_datasets.dataset.loading import depth_to_png_units
    from tomd_datasets.dataset.plan import find_annotations, find_calibration, fit_calibration
    from tomd_datasets.frames import assemble_frames
    from tomd_datasets.sources.base import open_source

    calib, calib_from = find_calibration(spec, cfg.calibration)
    files, _ = find_annotations(spec, cfg.annotations)
    masks = _StampedFiles(files)
    fitted = False
    with open_source(spec, cfg.topic_map) as src:
        src.check_required()
        for n, frame in enumerate(assemble_frames(src, spec.name)):
            if n % cfg.every:
                continue
            h, w = frame.left.shape[:2]
            if not fitted:
                calib, _ = fit_calibration(
                    calib, calib_from, (w, h), scale=cfg.scale_calibration, where=spec.paths[0]
                )
                fitted = True
            sparse = sparse_depth(frame, calib)
            dense = dense_depth(sparse, cfg.completion)
            found = masks.near(
                (frame.timestamp_ns, frame.left_timestamp_ns), ANNOTATION_TOLERANCE_NS
            )
            mask = None if found is None else load_mask(found, (w, h)).astype(np.uint8)
            xyz = frame.cloud.xyz()
            xyz = xyz[np.isfinite(xyz).all(axis=1) & (xyz != 0).any(axis=1)]
            g, imu = frame.gnss, frame.imu
            yield (
                ViewFrame(
                    index=frame.index,
                    timestamp_ns=frame.timestamp_ns,
                    left=frame.left_encoded or encode_png(frame.left),
                    xyz=np.ascontiguousarray(xyz, np.float32),
                    sparse_depth=depth_to_png_units(sparse),
                    dense_depth=depth_to_png_units(dense),
                    mask=mask,
                    lux=frame.lux,
                    gnss=None
                    if g is None
                    else (float(g.latitude), float(g.longitude), float(g.altitude)),
                    angular_velocity=None if imu is None else imu.angular_velocity,
                    linear_acceleration=None if imu is None else imu.linear_acceleration,
                ),
                calib,
            )


# -- converted repositories ------------------------------------------------------------------


def _is_repository(source: str | Path) -> bool:
    p = Path(source)
    if p.is_dir():
        return (p / schema.INFO_FILE).is_file()
    # not a path here: a Hub id ORG/NAME (a recording is always a local path)
    return not p.exists() and str(source).count("/") == 1


def backproject(depth_units: npt.NDArray[np.uint16], calib: Calibration) -> npt.NDArray[np.float32]:
    """D_s (stored units) → (N, 3) float32 points in the LiDAR frame, metres.

    The inverse of :func:`~tomd_datasets.geometry.projection.project_to_depth`
    up to its rounding: pixel (v, u) holds z, so the point is
    ``R^T (z K^-1 [u + o, v + o, 1] − t)`` with ``o`` the pixel origin.
    """
    v, u = np.nonzero(depth_units)
    z = depth_units[v, u].astype(np.float64) / _DEPTH_METER
    pix = np.stack([u + PIXEL_ORIGIN, v + PIXEL_ORIGIN, np.ones_like(z)])
    cam = np.linalg.solve(np.asarray(calib.K, np.float64), pix) * z
    lidar = np.asarray(calib.R, np.float64).T @ (cam - np.asarray(calib.t, np.float64)[:, None])
    return np.ascontiguousarray(lidar.T, np.float32)


def _rows(path: Path) -> Iterator[dict[str, Any]]:
    import pyarrow.parquet as pq  # heavy: pyarrow; only for a converted repository

    pf = pq.ParquetFile(str(path))
    for batch in pf.iter_batches(batch_size=8):
        yield from batch.to_pylist()


def _vec3(d: dict[str, Any] | None) -> tuple[float, float, float] | None:
    return None if d is None else (float(d["x"]), float(d["y"]), float(d["z"]))


def _dataset_frames(
    root: Path, info: dict[str, Any], sequence: str, every: int
) -> Iterator[tuple[ViewFrame, Calibration]]:
    """A converted sequence's rows in time order (windows in order, their files merged)."""
    from tomd_datasets.dataset.loading import decode_mask_png  # heavy: huggingface_hub

    files = info.get("files") or {}
    mine = sorted(
        (int(meta.get("window", 0)), rel)
        for rel, meta in files.items()
        if meta.get("sequence") == sequence
    )
    windows: dict[int, list[str]] = {}
    for w, rel in mine:
        windows.setdefault(w, []).append(rel)
    calib: Calibration | None = None
    n = 0
    for w in sorted(windows):
        streams = [_rows(root / rel) for rel in windows[w]]
        for row in heapq.merge(*streams, key=lambda r: int(r[schema.FRAME_INDEX])):
            n += 1
            if (n - 1) % every:
                continue
            where = f"{root}: {sequence} frame {row[schema.FRAME_INDEX]}"
            if calib is None:
                calib = parse_calibration(row[schema.CALIBRATION], source=where)
            left = _stored_bytes(row[schema.LEFT], where)
            sparse = _depth_units(row[schema.SPARSE_DEPTH], where)
            g, imu = row.get(schema.GNSS), row.get(schema.IMU)
            lux = row.get(schema.LUX)
            yield (
                ViewFrame(
                    index=int(row[schema.FRAME_INDEX]),
                    timestamp_ns=int(row[schema.TIMESTAMP]),
                    left=left,
                    xyz=backproject(sparse, calib),
                    sparse_depth=sparse,
                    dense_depth=_depth_units(row[schema.DENSE_DEPTH], where),
                    mask=decode_mask_png(row.get(schema.MASK), where),
                    lux=None if lux is None else float(lux),
                    gnss=None
                    if g is None
                    else (float(g["latitude"]), float(g["longitude"]), float(g["altitude"])),
                    angular_velocity=None if imu is None else _vec3(imu["angular_velocity"]),
                    linear_acceleration=None if imu is None else _vec3(imu["linear_acceleration"]),
                ),
                calib,
            )


def _stored_bytes(value: Any, where: str) -> bytes:
    data = value.get("bytes") if isinstance(value, dict) else None
    if not data:
        raise DatasetError(f"{where}: no left image stored")
    return bytes(data)


def _depth_units(value: Any, where: str) -> npt.NDArray[np.uint16]:
    from tomd_datasets.dataset.loading import decode_depth, depth_to_png_units  # heavy: hf hub

    # decode_depth checks the PNG is 16-bit one-channel; its metres are exact in 1/256 m
    return depth_to_png_units(decode_depth(value, where))


def _open_repository(cfg: ViewConfig) -> tuple[Path, dict[str, Any], str]:
    """(local folder, its info, the sequence); a Hub repository's sequence is downloaded."""
    from tomd_datasets.dataset.loading import check_format_version, read_info  # heavy: hf hub

    info = read_info(cfg.source, revision=cfg.revision)
    check_format_version(info, str(cfg.source))
    names = [str(s["sequence"]) for s in info.get("sources", [])]
    sequence = _pick_sequence(names, cfg.sequence, str(cfg.source))
    if Path(cfg.source).is_dir():
        return Path(cfg.source), info, sequence
    from huggingface_hub import snapshot_download  # heavy-ish: only for a Hub id

    local = snapshot_download(
        str(cfg.source),
        repo_type="dataset",
        revision=cfg.revision,
        allow_patterns=[schema.INFO_FILE, f"{schema.sequence_dir(sequence)}/*"],
    )
    return Path(local), info, sequence


# -- predictions -----------------------------------------------------------------------------


def _prediction_files(folder: Path, sequence: str) -> _StampedFiles:
    """``tomd predict``'s masks of ``sequence`` under ``folder`` (its OUT or OUT/masks).

    Raises:
        ConfigError: no mask folder for the sequence there.
    """
    for cand in (folder / "masks" / sequence, folder / sequence):
        if cand.is_dir():
            files = _StampedFiles(sorted(cand.glob("*.png")))
            if len(files):
                return files
    raise ConfigError(
        f"--predictions {folder}: no masks of {sequence} (looked for "
        f"{folder / 'masks' / sequence}/<timestamp_ns>.png and {folder / sequence}/)"
    )


def _prediction(
    files: _StampedFiles | None, f: ViewFrame, size: tuple[int, int]
) -> npt.NDArray[np.uint8] | None:
    if files is None:
        return None
    found = files.near((f.timestamp_ns,), 0)  # predict names each mask by the LiDAR stamp
    return None if found is None else load_mask(found, size).astype(np.uint8)


# -- the verb --------------------------------------------------------------------------------


def view(cfg: ViewConfig, *, progress: bool = True) -> ViewReport:
    """Log one sequence of ``cfg.source`` to Rerun (the entity tree in the module docstring).

    With ``cfg.serve`` the servers keep running in this process after the call
    returns, as long as the report (its ``stream``) is referenced (the CLI waits
    for Ctrl-C); a file is complete when it returns.

    Raises:
        ConfigError: bad options; Rerun not installed; several sequences and no
            ``--sequence``; predictions without masks of the sequence.
        DependencyError: a rerun-sdk older than :data:`RERUN_MIN_VERSION`.
        SourceError, CalibrationError, AnnotationError, DatasetError,
        RepositoryNotFoundError, FormatVersionError: a source that cannot be read
            (the same one-line errors as ``tomd convert`` / ``tomd.load``).
    """
    cfg = cfg.validated()
    rr = _import_rerun()
    frames: Iterator[tuple[ViewFrame, Calibration]]
    if _is_repository(cfg.source):
        root, info, sequence = _open_repository(cfg)
        frames = _dataset_frames(root, info, sequence, cfg.every)
        rep = ViewReport(sequence, str(cfg.source), "dataset")
    else:
        specs = discover_sources([cfg.source], cfg.topic_map)
        names = sorted({s.name for s in specs})
        sequence = _pick_sequence(names, cfg.sequence, str(cfg.source))
        same = [s for s in specs if s.name == sequence]
        if len(same) > 1:
            raise ConfigError(
                f"{cfg.source}: {sequence} is recorded twice ({same[0].paths[0]} and "
                f"{same[1].paths[0]}); point SRC at one of them"
            )
        frames = _recording_frames(same[0], cfg)
        rep = ViewReport(sequence, str(cfg.source), "recording")
    predictions = None if cfg.predictions is None else _prediction_files(cfg.predictions, sequence)

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=sequence, send_properties=False)
    rep.stream = rec
    _open_sinks(rr, rec, cfg, sequence, rep)
    local = _LocalTangentPlane()
    track: list[tuple[float, float, float]] = []
    bar = tqdm(desc="view", unit="frame", disable=not progress or None)
    try:
        for f, calib in frames:
            if rep.frames == 0:
                _static_entities(rr, rec, calib, calib.image_size)
            enu = None if f.gnss is None else local.enu(*f.gnss)
            _log_frame(rr, rec, f, _prediction(predictions, f, calib.image_size), enu, rep)
            if enu is not None:
                track.append(enu)
            bar.update(1)
        if not rep.frames:
            raise DatasetError(f"{cfg.source}: {sequence} has no frame to show")
        if track:
            rec.log(GNSS_TRACK, rr.LineStrips3D([track]), static=True)
            rep.count(GNSS_TRACK)
    finally:
        bar.close()
        rec.flush()
        if not cfg.serve:
            rec.disconnect()  # a file sink writes its footer here: the file is complete
    return rep
