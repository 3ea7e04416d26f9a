"""``tomd view``'s Rerun side: the one import of rerun, the logged entities, the sinks.

Split from :mod:`tomd_datasets.view` (the entity tree is described there).
"""

from __future__ import annotations

import os
import socket
import sys
import urllib.parse
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from tomd_datasets import inputs
from tomd_datasets._telemetry import WEB_VIEWER_NO_ANALYTICS
from tomd_datasets._view_records import (
    CAMERA,
    CLASS_NAMES,
    DENSE_DEPTH,
    DEPTH_METER,
    FRAME_TIMELINE,
    GNSS,
    GNSS_POSITION,
    ILLUMINATION,
    IMAGE,
    IMU_ANGULAR,
    IMU_LINEAR,
    LEFT,
    LIDAR,
    LIDAR_RGB,
    LOOPBACK,
    LUX,
    MASK,
    MASK_OPACITY,
    PREDICTION,
    PREDICTION_RGB,
    RERUN_MIN_VERSION,
    RIG,
    SPARSE_DEPTH,
    TIMELINE,
    UNTINTED,
    ViewConfig,
    ViewFrame,
    ViewReport,
)
from tomd_datasets.errors import ConfigError, DatasetError, DependencyError
from tomd_datasets.inputs import INPUT_LABELS
from tomd_datasets.labels import TRAVERSABLE_RGB, illumination_index
from tomd_datasets.rig import PIXEL_ORIGIN, Calibration

__all__ = [
    "LocalTangentPlane",
    "import_rerun",
    "log_frame",
    "open_sinks",
    "static_entities",
    "viewer_intrinsics",
    "web_viewer_url",
]


# -- Rerun, behind one door --------------------------------------------------------------------


def import_rerun() -> Any:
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


def static_entities(
    rr: Any, rec: Any, calib: Calibration, size: tuple[int, int], *, predictions: bool = False
) -> None:
    """The rig, the camera (K, extrinsics, the mask's classes) and the series' names; with
    ``predictions``, the prediction layer's own classes (its trail in red)."""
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
        _classes(rr, TRAVERSABLE_RGB),
        static=True,
    )
    if predictions:
        rec.log(PREDICTION, _classes(rr, PREDICTION_RGB), static=True)
    rec.log(LUX, rr.SeriesLines(names=["lux"]), static=True)
    rec.log(ILLUMINATION, rr.SeriesLines(names=["0 low, 1 medium, 2 high"]), static=True)
    for path in (IMU_ANGULAR, IMU_LINEAR):
        rec.log(path, rr.SeriesLines(names=["x", "y", "z"]), static=True)


def _classes(rr: Any, trail: tuple[int, int, int]) -> Any:
    """The two classes of a mask layer: the trail in ``trail`` (tinted by the layer's
    :data:`MASK_OPACITY`), "not trail" untinted, so that the image stays readable."""
    return rr.AnnotationContext(
        [
            rr.ClassDescription(info=rr.AnnotationInfo(id=0, label=CLASS_NAMES[0], color=UNTINTED)),
            rr.ClassDescription(info=rr.AnnotationInfo(id=1, label=CLASS_NAMES[1], color=trail)),
        ]
    )


def log_frame(
    rr: Any,
    rec: Any,
    f: ViewFrame,
    prediction: npt.NDArray[np.uint8] | None,
    enu: tuple[float, float, float] | None,
    rep: ViewReport,
) -> None:
    rec.set_time(TIMELINE, timestamp=np.datetime64(f.timestamp_ns, "ns"))
    rec.set_time(FRAME_TIMELINE, sequence=f.index)
    logged: list[tuple[str, Any]] = []
    if f.xyz is not None:
        points = rr.Points3D(f.xyz, radii=rr.Radius.ui_points(1.2), colors=LIDAR_RGB)
        logged.append((LIDAR, points))
    for path, depth in ((SPARSE_DEPTH, f.sparse_depth), (DENSE_DEPTH, f.dense_depth)):
        if depth is not None:
            logged.append((path, rr.DepthImage(depth, meter=DEPTH_METER)))
    logged.append((LEFT, rr.EncodedImage(contents=f.left, media_type=_media_type(f.left))))
    if f.mask is not None:
        logged.append((MASK, rr.SegmentationImage(f.mask, opacity=MASK_OPACITY)))
    if prediction is not None:
        logged.append((PREDICTION, rr.SegmentationImage(prediction, opacity=MASK_OPACITY)))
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


class LocalTangentPlane:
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
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def web_viewer_url(port: int, relay_uri: str) -> str:
    """The loopback web viewer's address, connected to ``relay_uri``, fetching nothing outside.

    Beyond the recording the viewer would ask ``app.rerun.io`` for its examples
    (the welcome screen) and send usage statistics; the query turns both off:
    no welcome screen, the examples manifest looked for on the loopback server
    itself, and :data:`~tomd_datasets._telemetry.WEB_VIEWER_NO_ANALYTICS`.
    """
    base = f"http://{LOOPBACK}:{port}"
    query = urllib.parse.urlencode(
        {"url": relay_uri, "hide_welcome_screen": "1", "manifest_url": f"{base}/examples.json"}
    )
    return f"{base}/?{query}&{WEB_VIEWER_NO_ANALYTICS}"


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_sinks(rr: Any, rec: Any, cfg: ViewConfig, sequence: str, rep: ViewReport) -> None:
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
        relay = rr.RelayServerSink(bind_ip=LOOPBACK, port=_free_port())
        sinks.append(relay)
        rep.url = web_viewer_url(port, relay.uri)
        rec.set_sinks(*sinks, default_blueprint=_blueprint(rr))
        try:
            rr.serve_web_viewer(bind_ip=LOOPBACK, web_port=port, open_browser=False)
        except RuntimeError as err:  # rerun raises RuntimeError for a port in use
            raise ConfigError(f"--port {port}: cannot serve the web viewer ({err})") from err
        return
    rec.set_sinks(*sinks, default_blueprint=_blueprint(rr))
