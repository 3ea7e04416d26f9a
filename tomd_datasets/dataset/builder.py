"""What a TOMD row is, and how one shard of frames becomes rows.

A *shard* is one sequence's LiDAR frames in one time window. Turning a shard
into rows is a pure function, :func:`generate_rows`, of a :class:`ShardSpec`
(the source, the window, the settings): the same spec gives the same rows in
the same order on any machine. ``tomd convert`` runs it per shard
(:mod:`.shard`) and writes the rows with :func:`~.schema.arrow_schema`; this module is
the one definition of a row (a ``datasets`` user gets the rows by converting
with ``tomd convert`` and loading the folder with ``datasets.load_dataset``).

Per frame (see :func:`frame_row`): D_s = ``project_to_depth(cloud, calib)``,
D_d = IP_Basic ``fill_in_fast`` (or ``fill_in_multiscale``), both stored as
uint16 PNG of metres × 256; the mask decoded from the matched annotation;
illumination from lux. Left and right images that arrived encoded (a released
PNG, a bag's ``CompressedImage``) are stored as their own bytes after their
check (*pass-through*: a PNG's header and chunk CRCs, nothing inflated; a JPEG
decoded); raw images are PNG-encoded with :data:`PNG_SETTINGS` (see
``benchmarks/bench_png.py``).

This module imports OpenCV at module level (not ``datasets``): import it only when building.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets import _png
from tomd_datasets._frame_report import SkipReason
from tomd_datasets._png import PngFilter
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._depth import depth_to_png_units
from tomd_datasets.errors import AnnotationError, DatasetError, DecodeError
from tomd_datasets.frames import Frame, FrameReport, FrameTolerances, match_annotations
from tomd_datasets.labels import illumination_index, load_mask
from tomd_datasets.rig import Calibration, parse_calibration
from tomd_datasets.sources.base import SourceSpec
from tomd_datasets.sources.records import BadRows, CameraImage
from tomd_datasets.sources.topicmap import TopicMap

__all__ = [
    "PNG_SETTINGS",
    "FrameSettings",
    "PngSetting",
    "ShardReport",
    "ShardSpec",
    "dense_depth",
    "encode_depth_png",
    "encode_png",
    "frame_row",
    "generate_rows",
    "plan_shards",
    "sparse_depth",
]


@dataclass(frozen=True)
class PngSetting:
    """How one kind of column is PNG-encoded (always lossless).

    Attributes:
        codec: ``libdeflate`` (:func:`tomd_datasets._png.encode_png`: numpy
            filters + libdeflate) or ``opencv`` (libpng + zlib via ``cv2.imencode``).
        filter: the PNG row filter (``sub_up``: the better of Sub and Up per row).
        level: the compression level (zlib's or libdeflate's).
        strategy: zlib's strategy (``opencv`` only): ``rle`` or ``default``.
    """

    codec: Literal["libdeflate", "opencv"]
    filter: PngFilter
    level: int = 1
    strategy: Literal["rle", "default"] = "rle"

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"codec": self.codec, "filter": self.filter, "level": self.level}
        if self.codec == "opencv":
            d["strategy"] = self.strategy
        return d


#: PNG settings per kind of column, measured on full-size synthetic frames (one
#: 3 s sequence; mean bytes and ms per image against libpng level 1 RLE with its
#: adaptive filters, the setting before; ``benchmarks/bench_convert.py
#: --compare`` prints the sizes per column): D_s is mostly zeros, and
#: libpng without filters (RLE) keeps its bytes at a third of the time; D_d is
#: smooth, and Up + libdeflate level 1 is ~3x faster at +4 % size; colour (raw
#: bag images) Sub-or-Up per row + libdeflate ~3x faster; masks (0/1) unfiltered
#: RLE smaller and ~4x faster. Lossless always: decoded pixels are the same.
PNG_SETTINGS: dict[str, PngSetting] = {
    "colour": PngSetting("libdeflate", "sub_up"),
    "sparse_depth": PngSetting("opencv", "none"),
    "dense_depth": PngSetting("libdeflate", "up"),
    "mask": PngSetting("opencv", "none"),
}

_CV2_FILTERS = {
    "none": cv2.IMWRITE_PNG_FILTER_NONE,
    "sub": cv2.IMWRITE_PNG_FILTER_SUB,
    "up": cv2.IMWRITE_PNG_FILTER_UP,
    "sub_up": cv2.IMWRITE_PNG_FILTER_SUB | cv2.IMWRITE_PNG_FILTER_UP,
}
_CV2_STRATEGIES = {"rle": cv2.IMWRITE_PNG_STRATEGY_RLE, "default": cv2.IMWRITE_PNG_STRATEGY_DEFAULT}

Completion = Literal["fast", "multiscale"]


@dataclass(frozen=True)
class FrameSettings:
    """How one sequence's frames become rows.

    Attributes:
        calibration: the rig as :meth:`Calibration.to_dict` (JSON-ready, so the
            settings hash and pickle cheaply); K for the stored image size.
        completion: ``fast`` (IP_Basic ``fill_in_fast``, default, as the paper)
            or ``multiscale`` (``fill_in_multiscale``).
        max_depth_m: IP_Basic's inversion depth; deeper points are dropped from D_d.
        annotations: the annotation files of this sequence (sorted paths).
        annotation_tolerance_ns: how far an annotation's stamp may be from the
            frame's LiDAR or left-image stamp.
        keep: ``all`` rows for every frame, or only ``annotated`` frames (when
            only the annotated configs are written; skips the depth work).
        right: store the right image too (else the column is null).
        pass_through: store left/right images that arrived encoded as their
            own bytes (after their check) instead of re-encoding them.
        tolerances: frame assembly tolerances.
        bad_rows: ``skip``: leave a damaged CSV row or an undecodable message out
            (counted), instead of refusing the sequence (``error``, default).
    """

    calibration: dict[str, Any]
    completion: Completion = "fast"
    max_depth_m: float = 100.0
    annotations: tuple[str, ...] = ()
    annotation_tolerance_ns: int = 1_000_000
    keep: Literal["all", "annotated"] = "all"
    right: bool = True
    pass_through: bool = True
    tolerances: FrameTolerances = field(default_factory=FrameTolerances)
    bad_rows: BadRows = "error"

    def calib(self) -> Calibration:
        return parse_calibration(json.dumps(self.calibration), source="settings")


@dataclass(frozen=True)
class ShardSpec:
    """One unit of work: a source's LiDAR frames stamped in ``[start_ns, stop_ns)``.

    ``None`` bounds are open (the first and last window of a sequence), so no
    frame is lost to a stamp outside the recording's nominal span.

    Attributes:
        index: the shard's number in the whole conversion.
        window: the window's number within its sequence.
        first_index: LiDAR messages of the sequence stamped before the window
            (the ``frame_index`` of the window's first sweep).
        labels: annotation file → split id (0 train, 1 validation, 2 test),
            decided by the plan for every annotation key of the sequence.
        frames: LiDAR messages stamped in the window (for progress; planned).
        first: the sequence's first shard, which counts what belongs to the whole
            sequence (a CSV's unreadable rows, read by every window).
    """

    source: SourceSpec
    sequence: str
    index: int
    start_ns: int | None
    stop_ns: int | None
    settings: FrameSettings
    topic_map: TopicMap | None = None
    window: int = 0
    first_index: int = 0
    labels: tuple[tuple[str, int], ...] = ()
    frames: int = 0
    first: bool = True


@dataclass
class ShardReport:
    """What one shard did: the frame accounting and the annotations it used."""

    shard: int
    sequence: str
    frames: FrameReport
    rows: int = 0
    matched: list[str] = field(default_factory=list)
    pieces: list[dict[str, Any]] = field(default_factory=list)
    pass_through: dict[str, int] = field(default_factory=dict)


def plan_shards(
    source: SourceSpec,
    span: tuple[int, int],
    window_ns: int,
    settings: FrameSettings,
    *,
    first_shard: int = 0,
    topic_map: TopicMap | None = None,
    lidar_stamps: Sequence[int] | None = None,
    labels: tuple[tuple[str, int], ...] = (),
) -> list[ShardSpec]:
    """Cut a source's time span into windows of ``window_ns`` (first and last open-ended).

    Windows depend on the span and ``window_ns`` only, never on the number of
    workers, so the rows do not either. ``lidar_stamps`` (every LiDAR stamp
    of the source) give each window its ``first_index`` and frame count, and
    leave out the windows that hold none (no frame can come from them; one
    far-off stamp in a damaged CSV would otherwise make millions of windows).
    """
    start, end = span
    n = max(1, -(-(end - start + 1) // window_ns))
    stamps = np.sort(np.asarray(lidar_stamps if lidar_stamps is not None else [], np.int64))
    out = []
    for j, k in enumerate(_windows(stamps, start, window_ns, n, lidar_stamps is not None)):
        lo = None if k == 0 else start + k * window_ns
        hi = None if k == n - 1 else start + (k + 1) * window_ns
        a = 0 if lo is None else int(np.searchsorted(stamps, lo, side="left"))
        b = len(stamps) if hi is None else int(np.searchsorted(stamps, hi, side="left"))
        out.append(
            ShardSpec(
                source,
                source.name,
                first_shard + j,
                lo,
                hi,
                settings,
                topic_map,
                window=k,
                first_index=a,
                labels=labels,
                frames=b - a,
                first=j == 0,
            )
        )
    return out


def _windows(
    stamps: npt.NDArray[np.int64], start: int, window_ns: int, n: int, known: bool
) -> list[int]:
    """The windows of ``n`` to plan: every one, or where the stamps are ``known`` those
    holding a stamp (the first where none does)."""
    if not known:
        return list(range(n))
    held = np.unique(np.clip((stamps - start) // window_ns, 0, n - 1)).tolist()
    return [int(k) for k in held] or [0]


# -- encoding ------------------------------------------------------------------------------


def encode_png(img: npt.NDArray[Any], setting: PngSetting | str = "colour") -> bytes:
    """Lossless PNG of an H×W×3 uint8 **RGB**, H×W uint8 or H×W uint16 image.

    ``setting``: a :class:`PngSetting` or a key of :data:`PNG_SETTINGS`.
    """
    s = PNG_SETTINGS[setting] if isinstance(setting, str) else setting
    if s.codec == "libdeflate":
        return _png.encode_png(img, filter=s.filter, level=s.level)
    px: npt.NDArray[Any] = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    params = [
        cv2.IMWRITE_PNG_COMPRESSION,
        int(s.level),
        cv2.IMWRITE_PNG_STRATEGY,
        _CV2_STRATEGIES[s.strategy],
        cv2.IMWRITE_PNG_FILTER,
        _CV2_FILTERS[s.filter],
    ]
    ok, buf = cv2.imencode(".png", px, params)
    if not ok:  # pragma: no cover - cv2 encodes every uint8/uint16 array
        raise DatasetError(f"PNG encoding failed for a {img.shape} {img.dtype} image")
    return buf.tobytes()


def encode_depth_png(
    depth: npt.NDArray[np.floating[Any]], setting: PngSetting | str = "dense_depth"
) -> bytes:
    """Depth in metres → uint16 PNG of ``round(d × 256)`` (0 = none; clipped at 255.99 m)."""
    return encode_png(depth_to_png_units(depth), setting)


def _camera_image(img: CameraImage, settings: FrameSettings) -> tuple[dict[str, Any], bool]:
    """An ``Image`` value: the recorded bytes (pass-through) or a fresh PNG."""
    if img.encoded is not None and settings.pass_through:
        return {"bytes": img.encoded, "path": None}, True
    return {"bytes": encode_png(img.pixels, "colour"), "path": None}, False


def _vec(v: Sequence[float], names: str) -> dict[str, float]:
    return {k: float(x) for k, x in zip(names, v, strict=True)}


def sparse_depth(frame: Frame, calib: Calibration) -> npt.NDArray[np.float32]:
    """D_s of a frame: its cloud projected into its left image (metres, 0 = none).

    Raises:
        CalibrationError: the left image is not the size the calibration's K is for.
    """
    from tomd_datasets.geometry.projection import project_to_depth

    h, w = frame.left_image.height, frame.left_image.width  # no decode of a passed-through PNG
    calib.check_image_size(w, h, source=f"{frame.sequence} left image at {frame.left_timestamp_ns}")
    return project_to_depth(frame.cloud.xyz(), calib)


def dense_depth(
    sparse: npt.NDArray[np.float32], completion: Completion = "fast", max_depth_m: float = 100.0
) -> npt.NDArray[np.float32]:
    """D_d: ``sparse`` completed by IP_Basic (``fill_in_fast`` or ``fill_in_multiscale``)."""
    from tomd_datasets.geometry.completion import fill_in_fast, fill_in_multiscale

    fill = fill_in_fast if completion == "fast" else fill_in_multiscale
    return fill(sparse, max_depth=max_depth_m)


def _mask_png(mask_path: Path, frame: Frame) -> dict[str, Any]:
    """The annotation as the stored mask PNG, checked against the left image's size.

    Raises:
        AnnotationError: the mask does not decode or is not the left image's size.
    """
    h, w = frame.left_image.height, frame.left_image.width
    mask = load_mask(mask_path)
    if mask.shape[:2] != (h, w):
        raise AnnotationError(
            f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]} but the left image "
            f"of frame {frame.timestamp_ns} in {frame.sequence} is {w}x{h}"
        )
    return {"bytes": encode_png(mask.view(np.uint8), "mask"), "path": None}


def _camera_columns(
    frame: Frame, settings: FrameSettings, pass_through: dict[str, int] | None
) -> dict[str, Any]:
    """The left and right image columns (right ones null unless stored); counts pass-through."""
    row: dict[str, Any] = {}
    row[schema.LEFT], passed = _camera_image(frame.left_image, settings)
    row[schema.RIGHT_TIMESTAMP] = None
    row[schema.RIGHT] = None
    if pass_through is not None:
        pass_through[schema.LEFT] = pass_through.get(schema.LEFT, 0) + int(passed)
    if settings.right and frame.right_image is not None:
        row[schema.RIGHT_TIMESTAMP] = frame.right_timestamp_ns
        row[schema.RIGHT], passed = _camera_image(frame.right_image, settings)
        if pass_through is not None:
            pass_through[schema.RIGHT] = pass_through.get(schema.RIGHT, 0) + int(passed)
            stored = f"{schema.RIGHT}_stored"
            pass_through[stored] = pass_through.get(stored, 0) + 1
    return row


def _sensor_columns(frame: Frame) -> dict[str, Any]:
    """The GNSS, IMU and cmd_vel columns (null where the frame has none)."""
    g, imu, cmd = frame.gnss, frame.imu, frame.cmd_vel
    return {
        schema.GNSS: None
        if g is None
        else {
            "latitude": float(g.latitude),
            "longitude": float(g.longitude),
            "altitude": float(g.altitude),
            "status": int(g.status),
            "covariance_type": int(g.covariance_type),
            "covariance": _vec(
                tuple(g.covariance)[:9] if len(g.covariance) >= 9 else (0.0,) * 9,
                schema.GNSS_COVARIANCE_KEYS,  # type: ignore[arg-type]
            ),
        },
        schema.IMU: None
        if imu is None
        else {
            "orientation": _vec(imu.orientation, "xyzw"),
            "angular_velocity": _vec(imu.angular_velocity, "xyz"),
            "linear_acceleration": _vec(imu.linear_acceleration, "xyz"),
        },
        schema.CMD_VEL: None
        if cmd is None
        else {"linear": _vec(cmd.linear, "xyz"), "angular": _vec(cmd.angular, "xyz")},
    }


def frame_row(
    frame: Frame,
    calib: Calibration,
    settings: FrameSettings,
    mask_path: Path | None,
    *,
    calibration_json: str | None = None,
    pass_through: dict[str, int] | None = None,
) -> dict[str, Any]:
    """One frame as a row (see :mod:`.schema`; column order as :func:`~.schema.features_dict`).

    ``pass_through`` (when given) counts, per image column, the images stored
    as their recorded bytes.

    Raises:
        CalibrationError: the left image is not the size the calibration's K is for.
        AnnotationError: the mask does not decode or is not the left image's size.
        GeometryError: projection / completion got bad input.
    """
    sparse = sparse_depth(frame, calib)
    dense = dense_depth(sparse, settings.completion, settings.max_depth_m)
    mask_png = None if mask_path is None else _mask_png(mask_path, frame)
    # classify the lux as stored (float32), so that a reader recomputing the
    # level from the column never disagrees at a bin edge
    lux = None if frame.lux is None else float(np.float32(frame.lux))
    row: dict[str, Any] = {
        schema.SEQUENCE: frame.sequence,
        schema.FRAME_INDEX: frame.index,
        schema.TIMESTAMP: frame.timestamp_ns,
        schema.LEFT_TIMESTAMP: frame.left_timestamp_ns,
        **_camera_columns(frame, settings, pass_through),
        schema.SPARSE_DEPTH: {"bytes": encode_depth_png(sparse, "sparse_depth"), "path": None},
        schema.DENSE_DEPTH: {"bytes": encode_depth_png(dense, "dense_depth"), "path": None},
        schema.MASK: mask_png,
        schema.LUX: lux,
        schema.ILLUMINATION: -1 if lux is None else int(illumination_index(lux)),
        **_sensor_columns(frame),
        schema.CALIBRATION: calibration_json
        if calibration_json is not None
        else json.dumps(calib.to_dict(), sort_keys=True),
    }
    return row


# -- shards -------------------------------------------------------------------------------


class _AnnotationIndex:
    """Annotation files of one sequence, sorted by the stamp in their names."""

    def __init__(self, files: Sequence[str]) -> None:
        from tomd_datasets.timestamps import parse_timestamp

        stamped: list[tuple[int, Path]] = []
        self.unreadable: list[Path] = []
        for f in files:
            p = Path(f)
            try:
                stamped.append((parse_timestamp(p.stem), p))
            except DecodeError:
                self.unreadable.append(p)
        stamped.sort()
        self.times = np.asarray([t for t, _ in stamped], np.int64)
        self.paths = [p for _, p in stamped]

    def near(self, stamps: Sequence[int], tol: int) -> list[Path]:
        out: set[Path] = set()
        for t in stamps:
            lo = int(np.searchsorted(self.times, t - tol, side="left"))
            hi = int(np.searchsorted(self.times, t + tol, side="right"))
            out.update(self.paths[lo:hi])
        return sorted(out)


def generate_rows(
    shard: ShardSpec, report: ShardReport | None = None
) -> Iterator[tuple[str, dict[str, Any], Path | None]]:
    """The rows of one shard, as ``(key, row, annotation file or None)``, in LiDAR order.

    A pure function of ``shard``: the same spec gives the same rows. ``key``
    is ``<sequence>/<LiDAR stamp>``; ``frame_index`` counts the sequence's
    LiDAR messages from its start (``shard.first_index`` for the window's first).

    Raises:
        SourceError, CalibrationError, AnnotationError, GeometryError: as the
            stages below raise them, naming the file.
    """
    from tomd_datasets.frames import assemble_frames
    from tomd_datasets.sources.base import open_source

    s = shard.settings
    calib = s.calib()
    calib_json = json.dumps(calib.to_dict(), sort_keys=True)
    rep = (
        report
        if report is not None
        else ShardReport(shard.index, shard.sequence, FrameReport(shard.sequence))
    )
    ann = _AnnotationIndex(s.annotations)
    tol = s.annotation_tolerance_ns
    with open_source(shard.source, shard.topic_map, bad_rows=s.bad_rows) as src:
        if shard.first:  # a CSV is read whole by every window: its rows count once
            for rel, (n, cause) in sorted(src.skipped_rows.items()):
                rep.frames.skip(SkipReason.UNREADABLE_ROW, rel, cause, n)
        for frame in assemble_frames(
            src,
            shard.sequence,
            s.tolerances,
            report=rep.frames,
            start_ns=shard.start_ns,
            stop_ns=shard.stop_ns,
            first_index=shard.first_index,
            lazy_images=s.pass_through,
            bad_rows=s.bad_rows,
        ):
            stamps = (frame.timestamp_ns, frame.left_timestamp_ns)
            cands = ann.near(stamps, tol)
            mask_path = (
                match_annotations(cands, [stamps], tolerance_ns=tol).by_frame.get(
                    frame.timestamp_ns
                )
                if cands
                else None
            )
            if mask_path is None and s.keep == "annotated":
                continue
            if mask_path is not None:
                rep.matched.append(str(mask_path))
            row = frame_row(
                frame,
                calib,
                s,
                mask_path,
                calibration_json=calib_json,
                pass_through=rep.pass_through,
            )
            rep.rows += 1
            yield f"{shard.sequence}/{frame.timestamp_ns}", row, mask_path
