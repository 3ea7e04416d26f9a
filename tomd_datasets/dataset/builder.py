"""The ``datasets`` builder that turns recordings into rows, one shard at a time.

A *shard* is one sequence's LiDAR frames in one time window. Turning a shard
into rows is a pure function, :func:`generate_rows`, of a :class:`ShardSpec`
(the source, the window, the settings): the same spec gives the same rows in
the same order on any machine, so a cluster engine can run the shards that
:func:`plan_shards` lists anywhere and concatenate them in list order.

:class:`TomdFrames` is a ``datasets.GeneratorBasedBuilder`` whose one split,
``frames``, lists the shards in ``gen_kwargs``: ``download_and_prepare(...,
num_proc=N)`` then shards the work over N processes with ``datasets``' own
sharded generation (contiguous runs of shards per process, output in list
order). Memory per worker stays bounded: frames are assembled in a streaming
fashion and ``datasets`` flushes every ``writer_batch_size`` rows.

Per frame (see :func:`frame_row`): D_s = ``project_to_depth(cloud, calib)``,
D_d = IP_Basic ``fill_in_fast`` (or ``fill_in_multiscale``), both stored as
uint16 PNG of metres × 256; the mask decoded from the matched annotation;
illumination from lux.

This module imports ``datasets`` at module level: import it only when building.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import datasets
import numpy as np
import numpy.typing as npt

from tomd_datasets._io import atomic_write_text
from tomd_datasets.dataset import schema
from tomd_datasets.errors import AnnotationError, DatasetError, DecodeError
from tomd_datasets.frames import Frame, FrameReport, FrameTolerances, match_annotations
from tomd_datasets.rig import Calibration, parse_calibration
from tomd_datasets.sources.base import SourceSpec
from tomd_datasets.sources.topicmap import TopicMap

__all__ = [
    "FRAMES_SPLIT",
    "FrameSettings",
    "ShardReport",
    "ShardSpec",
    "TomdFrames",
    "TomdFramesConfig",
    "encode_depth_png",
    "encode_png",
    "frame_row",
    "generate_rows",
    "plan_shards",
]

#: The one split of the frames builder.
FRAMES_SPLIT = "frames"
#: Rows ``datasets`` buffers per worker before writing (bounded memory: a
#: full-size row is ~5-10 MB of PNGs).
WRITER_BATCH_SIZE = 16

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
        right: store the right image too.
        png_level: zlib level of the PNG encoder (0-9); 1 is fast and
            close in size to 9 for camera images (see benchmarks).
        tolerances: frame assembly tolerances.
    """

    calibration: dict[str, Any]
    completion: Completion = "fast"
    max_depth_m: float = 100.0
    annotations: tuple[str, ...] = ()
    annotation_tolerance_ns: int = 1_000_000
    keep: Literal["all", "annotated"] = "all"
    right: bool = True
    png_level: int = 1
    tolerances: FrameTolerances = field(default_factory=FrameTolerances)

    def calib(self) -> Calibration:
        return parse_calibration(json.dumps(self.calibration), source="settings")


@dataclass(frozen=True)
class ShardSpec:
    """One unit of work: a source's LiDAR frames stamped in ``[start_ns, stop_ns)``.

    ``None`` bounds are open (the first and last window of a sequence), so no
    frame is lost to a stamp outside the recording's nominal span.
    """

    source: SourceSpec
    sequence: str
    index: int
    start_ns: int | None
    stop_ns: int | None
    settings: FrameSettings
    topic_map: TopicMap | None = None


@dataclass
class ShardReport:
    """What one shard did: the frame accounting and the annotations it used."""

    shard: int
    sequence: str
    frames: FrameReport
    rows: int = 0
    matched: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "shard": self.shard,
            "sequence": self.sequence,
            "rows": self.rows,
            "frames": self.frames.to_dict(),
            "matched_annotations": sorted(self.matched),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> ShardReport:
        f = d["frames"]
        rep = FrameReport(
            f["source"],
            read=int(f["lidar_read"]),
            kept=int(f["kept"]),
            dropped=dict(f["dropped"]),
            missing=dict(f["missing_optional"]),
            messages=dict(f["messages"]),
            decode_errors=list(f["decode_errors"]),
            decodes={k: dict(v) for k, v in f.get("decodes", {}).items()},
        )
        return ShardReport(
            int(d["shard"]), str(d["sequence"]), rep, int(d["rows"]), list(d["matched_annotations"])
        )


def plan_shards(
    source: SourceSpec,
    span: tuple[int, int],
    window_ns: int,
    settings: FrameSettings,
    *,
    first_shard: int = 0,
    topic_map: TopicMap | None = None,
) -> list[ShardSpec]:
    """Cut a source's time span into windows of ``window_ns`` (first and last open-ended).

    Windows depend on the span and ``window_ns`` only, never on the number of
    workers, so the rows do not either.
    """
    start, end = span
    n = max(1, -(-(end - start + 1) // window_ns))
    out = []
    for k in range(n):
        lo = None if k == 0 else start + k * window_ns
        hi = None if k == n - 1 else start + (k + 1) * window_ns
        out.append(ShardSpec(source, source.name, first_shard + k, lo, hi, settings, topic_map))
    return out


# -- encoding ------------------------------------------------------------------------------


def encode_png(img: npt.NDArray[Any], level: int = 1) -> bytes:
    """Lossless PNG of an H×W×3 uint8 RGB, H×W uint8 or H×W uint16 image."""
    px: npt.NDArray[Any] = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(".png", px, [cv2.IMWRITE_PNG_COMPRESSION, int(level)])
    if not ok:  # pragma: no cover - cv2 encodes every uint8/uint16 array
        raise DatasetError(f"PNG encoding failed for a {img.shape} {img.dtype} image")
    return buf.tobytes()


def encode_depth_png(depth: npt.NDArray[np.floating[Any]], level: int = 1) -> bytes:
    """Depth in metres → uint16 PNG of ``round(d × 256)`` (0 = none; clipped at 255.99 m)."""
    q = np.clip(np.rint(np.asarray(depth, np.float64) * schema.DEPTH_SCALE), 0, 65535)
    return encode_png(q.astype(np.uint16), level)


def _vec(v: Sequence[float], names: str) -> dict[str, float]:
    return {k: float(x) for k, x in zip(names, v, strict=True)}


def frame_row(
    frame: Frame,
    calib: Calibration,
    settings: FrameSettings,
    mask_path: Path | None,
    *,
    calibration_json: str | None = None,
) -> dict[str, Any]:
    """One frame as a row of the ``sequences`` schema (see :mod:`.schema`).

    Raises:
        CalibrationError: the left image is not the size the calibration's K is for.
        AnnotationError: the mask does not decode or is not the left image's size.
        GeometryError: projection / completion got bad input.
    """
    from tomd_datasets.geometry.completion import fill_in_fast, fill_in_multiscale
    from tomd_datasets.geometry.projection import project_to_depth
    from tomd_datasets.labels import illumination_index, load_mask

    h, w = frame.left.shape[:2]
    calib.check_image_size(w, h, source=f"{frame.sequence} left image at {frame.left_timestamp_ns}")
    sparse = project_to_depth(frame.cloud.xyz(), calib)
    fill = fill_in_fast if settings.completion == "fast" else fill_in_multiscale
    dense = fill(sparse, max_depth=settings.max_depth_m)
    mask_png: dict[str, Any] | None = None
    if mask_path is not None:
        mask = load_mask(mask_path)
        if mask.shape[:2] != (h, w):
            raise AnnotationError(
                f"{mask_path}: mask is {mask.shape[1]}x{mask.shape[0]} but the left image "
                f"of frame {frame.timestamp_ns} in {frame.sequence} is {w}x{h}"
            )
        mask_png = {"bytes": encode_png(mask.astype(np.uint8), settings.png_level), "path": None}
    lvl = settings.png_level
    # classify the lux as stored (float32), so that a reader recomputing the
    # level from the column never disagrees at a bin edge
    lux = None if frame.lux is None else float(np.float32(frame.lux))
    row: dict[str, Any] = {
        schema.SEQUENCE: frame.sequence,
        schema.FRAME_INDEX: frame.index,
        schema.TIMESTAMP: frame.timestamp_ns,
        schema.LEFT_TIMESTAMP: frame.left_timestamp_ns,
        schema.LEFT: {"bytes": encode_png(frame.left, lvl), "path": None},
    }
    if settings.right:
        row[schema.RIGHT_TIMESTAMP] = frame.right_timestamp_ns
        row[schema.RIGHT] = (
            {"bytes": encode_png(frame.right, lvl), "path": None}
            if frame.right is not None
            else None
        )
    g, imu, cmd = frame.gnss, frame.imu, frame.cmd_vel
    row.update(
        {
            schema.SPARSE_DEPTH: {"bytes": encode_depth_png(sparse, lvl), "path": None},
            schema.DENSE_DEPTH: {"bytes": encode_depth_png(dense, lvl), "path": None},
            schema.MASK: mask_png,
            schema.LUX: lux,
            schema.ILLUMINATION: -1 if lux is None else int(illumination_index(lux)),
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
            schema.CALIBRATION: calibration_json
            if calibration_json is not None
            else json.dumps(calib.to_dict(), sort_keys=True),
        }
    )
    return row


# -- shards -------------------------------------------------------------------------------


class _AnnotationIndex:
    """Annotation files of one sequence, sorted by the stamp in their names."""

    def __init__(self, files: Sequence[str]) -> None:
        from tomd_datasets.sources.released import parse_timestamp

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
) -> Iterator[tuple[str, dict[str, Any]]]:
    """The rows of one shard, as ``(key, row)``, in LiDAR time order.

    A pure function of ``shard``: the same spec gives the same rows. ``key``
    is ``<sequence>/<LiDAR stamp>``. ``frame_index`` counts LiDAR messages
    from the start of the *window* (its offset is added when shards are
    joined, from the windows' reports).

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
    with open_source(shard.source, shard.topic_map) as src:
        for frame in assemble_frames(
            src,
            shard.sequence,
            s.tolerances,
            report=rep.frames,
            start_ns=shard.start_ns,
            stop_ns=shard.stop_ns,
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
            row = frame_row(frame, calib, s, mask_path, calibration_json=calib_json)
            rep.rows += 1
            yield f"{shard.sequence}/{frame.timestamp_ns}", row


# -- the datasets builder ------------------------------------------------------------------


@dataclass
class TomdFramesConfig(datasets.BuilderConfig):  # type: ignore[misc]
    """Config of :class:`TomdFrames`.

    Attributes:
        shards: the work, in output order (see :func:`plan_shards`).
        right: whether rows carry the right image (the ``sequences`` schema).
        report_dir: where each shard's :class:`ShardReport` is written as JSON
            once the shard is done (``shard-00000.json``); empty: not written.
    """

    shards: tuple[ShardSpec, ...] = ()
    right: bool = True
    report_dir: str = ""


class TomdFrames(datasets.GeneratorBasedBuilder):  # type: ignore[misc]
    """Every selected frame of the given shards, in one ``frames`` split."""

    BUILDER_CONFIG_CLASS = TomdFramesConfig
    VERSION = datasets.Version(f"{schema.FORMAT_VERSION}.0")
    DEFAULT_WRITER_BATCH_SIZE = WRITER_BATCH_SIZE
    config: TomdFramesConfig

    def _info(self) -> datasets.DatasetInfo:
        cfg = schema.SEQUENCES if self.config.right else schema.ANNOTATED
        return datasets.DatasetInfo(
            description="TOMD frames (intermediate of tomd convert)",
            features=schema.features(cfg),
        )

    def _split_generators(self, dl_manager: Any) -> list[datasets.SplitGenerator]:
        return [
            datasets.SplitGenerator(
                name=FRAMES_SPLIT,
                gen_kwargs={
                    "shards": list(self.config.shards),
                    "report_dir": self.config.report_dir,
                },
            )
        ]

    def _generate_examples(  # type: ignore[override]
        self, shards: list[ShardSpec], report_dir: str
    ) -> Iterator[tuple[str, dict[str, Any]]]:
        for shard in shards:
            rep = ShardReport(shard.index, shard.sequence, FrameReport(shard.sequence))
            yield from generate_rows(shard, rep)
            if report_dir:
                path = Path(report_dir) / f"shard-{shard.index:05d}.json"
                os.makedirs(path.parent, exist_ok=True)
                atomic_write_text(path, json.dumps(rep.to_dict(), indent=1))
