"""``tomd view``: one sequence of a recording or of a converted repository, as a Rerun recording.

``SRC`` is anything ``tomd inspect`` reads (ROS1 bags, ROS2 folders, MCAP,
released folders), whose frames come from the same assembly as conversion
(the LiDAR clock, :func:`~tomd_datasets.frames.assemble_frames`; D_s and D_d by
the converter's own :func:`~tomd_datasets.dataset.builder.sparse_depth` /
:func:`~tomd_datasets.dataset.builder.dense_depth`; a recording without LiDAR
on the left camera's clock, with no points and no depth), or a converted
repository (a folder with ``tomd_info.json``, or a Hub id), whose stored rows are
shown as they are. Every entity of a frame is logged at the frame's stamp (the
LiDAR's; on the camera clock, the left image's) on the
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
                                      two classes: 1 trail in the palette's colour, 0 not trail
                                      transparent (the image stays readable under the mask)
    rig/camera/image/left             the left image (its recorded PNG/JPEG bytes where stored)
    rig/camera/image/sparse_depth     D_s, DepthImage (uint16, 1/256 m, 0 = none, as stored)
    rig/camera/image/dense_depth      D_d, the same
    rig/camera/image/mask             the annotation, SegmentationImage (labelled frames only)
    rig/camera/image/prediction       ``--predictions DIR``: ``tomd predict``'s masks, with
                                      their own AnnotationContext (the trail in red)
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
(``pip install 'tomd-datasets[view]'``), imported only when :func:`view` runs
(:func:`tomd_datasets._view_rerun.import_rerun`).
"""

from __future__ import annotations

from collections.abc import Iterator

from tqdm import tqdm

from tomd_datasets._view_records import (
    ANNOTATION_TOLERANCE_NS,
    APPLICATION_ID,
    CAMERA,
    CLASS_NAMES,
    DEFAULT_WEB_PORT,
    DENSE_DEPTH,
    FRAME_TIMELINE,
    GNSS,
    GNSS_POSITION,
    GNSS_TRACK,
    ILLUMINATION,
    IMAGE,
    IMU_ANGULAR,
    IMU_LINEAR,
    LEFT,
    LIDAR,
    LIDAR_RGB,
    LUX,
    MASK,
    MASK_OPACITY,
    PREDICTION,
    PREDICTION_RGB,
    RERUN_MIN_VERSION,
    RIG,
    SPARSE_DEPTH,
    TIMELINE,
    ViewConfig,
    ViewFrame,
    ViewReport,
)
from tomd_datasets._view_rerun import (
    LocalTangentPlane,
    import_rerun,
    log_frame,
    open_sinks,
    static_entities,
    viewer_intrinsics,
    web_viewer_url,
)
from tomd_datasets._view_sources import (
    backproject,
    dataset_frames,
    is_repository,
    open_repository,
    pick_sequence,
    prediction_files,
    prediction_for,
    recording_frames,
)
from tomd_datasets.errors import ConfigError, DatasetError
from tomd_datasets.rig import Calibration
from tomd_datasets.sources.base import discover_sources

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
    "LIDAR_RGB",
    "LUX",
    "MASK",
    "MASK_OPACITY",
    "PREDICTION",
    "PREDICTION_RGB",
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


# -- the verb --------------------------------------------------------------------------------


def _frames(cfg: ViewConfig) -> tuple[Iterator[tuple[ViewFrame, Calibration]], ViewReport]:
    """The frames of the one sequence ``cfg`` asks for, and the report to fill.

    Raises:
        ConfigError: several sequences and no ``--sequence``, or one recorded twice.
    """
    if is_repository(cfg.source):
        root, info, sequence = open_repository(cfg)
        return dataset_frames(root, info, sequence, cfg.every), ViewReport(
            sequence, str(cfg.source), "dataset"
        )
    specs = discover_sources([cfg.source], cfg.topic_map)
    names = sorted({s.name for s in specs})
    sequence = pick_sequence(names, cfg.sequence, str(cfg.source))
    same = [s for s in specs if s.name == sequence]
    if len(same) > 1:
        raise ConfigError(
            f"{cfg.source}: {sequence} is recorded twice ({same[0].paths[0]} and "
            f"{same[1].paths[0]}); point SRC at one of them"
        )
    rep = ViewReport(sequence, str(cfg.source), "recording")
    return recording_frames(same[0], cfg, rep), rep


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
    rr = import_rerun()
    frames, rep = _frames(cfg)
    sequence = rep.sequence
    predictions = None if cfg.predictions is None else prediction_files(cfg.predictions, sequence)

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=sequence, send_properties=False)
    rep.stream = rec
    open_sinks(rr, rec, cfg, sequence, rep)
    local = LocalTangentPlane()
    track: list[tuple[float, float, float]] = []
    bar = tqdm(desc="view", unit="frame", disable=not progress or None)
    try:
        for f, calib in frames:
            if rep.frames == 0:
                shown = predictions is not None
                static_entities(rr, rec, calib, calib.image_size, predictions=shown)
            enu = None if f.gnss is None else local.enu(*f.gnss)
            log_frame(rr, rec, f, prediction_for(predictions, f, calib.image_size), enu, rep)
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
