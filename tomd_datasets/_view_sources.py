"""Where ``tomd view``'s frames come from: a recording (converted on the fly) or a repository.

Split from :mod:`tomd_datasets.view`, which re-exports :func:`backproject`.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from huggingface_hub import snapshot_download

from tomd_datasets._view_records import (
    ANNOTATION_TOLERANCE_NS,
    DEPTH_METER,
    ViewConfig,
    ViewFrame,
    ViewReport,
)
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.dataset.loading import (
    decode_depth,
    decode_mask_png,
    depth_to_png_units,
)
from tomd_datasets.dataset.plan import find_annotations, find_calibration, fit_calibration
from tomd_datasets.errors import ConfigError, DatasetError, DecodeError
from tomd_datasets.frames import Clock, Frame, FrameTolerances, assemble_frames, frame_clock
from tomd_datasets.labels import load_mask
from tomd_datasets.rig import PIXEL_ORIGIN, Calibration, parse_calibration
from tomd_datasets.sources.base import Source, SourceSpec, open_source
from tomd_datasets.sources.records import Stream
from tomd_datasets.timestamps import parse_timestamp

__all__ = [
    "StampedFiles",
    "backproject",
    "dataset_frames",
    "is_repository",
    "open_repository",
    "pick_sequence",
    "prediction_files",
    "prediction_for",
    "recording_frames",
]


# -- recordings ------------------------------------------------------------------------------


class StampedFiles:
    """Mask files named by timestamp (``<ns>.png``, or any stem ``parse_timestamp`` reads)."""

    def __init__(self, files: Sequence[Path]) -> None:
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


def pick_sequence(names: Sequence[str], wanted: str | None, where: str) -> str:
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


def _recording_clock(src: Source) -> tuple[Clock, FrameTolerances]:
    """The LiDAR's clock where the recording has one (with the streams the topic map
    requires), else the left camera's, with no sweep required."""
    clock = frame_clock(src)
    if clock == "lidar":
        src.check_required()
        return clock, FrameTolerances()
    return clock, FrameTolerances(require=frozenset({Stream.LEFT}))


#: A frame's points, D_s and D_d (see :class:`ViewFrame`); ``None`` each without a sweep.
_Geometry = tuple[
    npt.NDArray[np.float32] | None, npt.NDArray[np.uint16] | None, npt.NDArray[np.uint16] | None
]


def _geometry(
    frame: Frame, calib: Calibration, completion: Literal["fast", "multiscale"]
) -> _Geometry:
    """The frame's points (no-returns left out), D_s and D_d in stored units; ``None`` each
    for a frame without a sweep."""
    # heavy: datasets (the converter's builder imports it); only for a recording
    from tomd_datasets.dataset.builder import dense_depth, sparse_depth

    if frame.sweep is None:
        return None, None, None
    sparse = sparse_depth(frame, calib)
    dense = dense_depth(sparse, completion)
    xyz = frame.sweep.xyz()
    xyz = xyz[np.isfinite(xyz).all(axis=1) & (xyz != 0).any(axis=1)]
    return (
        np.ascontiguousarray(xyz, np.float32),
        depth_to_png_units(sparse),
        depth_to_png_units(dense),
    )


def recording_frames(
    spec: SourceSpec, cfg: ViewConfig, report: ViewReport | None = None
) -> Iterator[tuple[ViewFrame, Calibration]]:
    """The frames of a recording, converted as ``tomd convert`` would (D_s, D_d, mask).

    A recording without LiDAR gives its frames on the left camera's clock, without
    points or depth; ``report.clock`` says which clock.
    """
    from tomd_datasets.dataset.builder import encode_png  # heavy: datasets

    calib, calib_from = find_calibration(spec, cfg.calibration)
    files, _ = find_annotations(spec, cfg.annotations)
    masks = StampedFiles(files)
    fitted = False
    with open_source(spec, cfg.topic_map) as src:
        clock, tol = _recording_clock(src)
        if report is not None:
            report.clock = clock
        for n, frame in enumerate(assemble_frames(src, spec.name, tol, clock=clock)):
            if n % cfg.every:
                continue
            h, w = frame.left.shape[:2]
            if not fitted:
                calib, _ = fit_calibration(
                    calib, calib_from, (w, h), scale=cfg.scale_calibration, where=spec.paths[0]
                )
                fitted = True
            xyz, sparse, dense = _geometry(frame, calib, cfg.completion)
            found = masks.near(
                (frame.timestamp_ns, frame.left_timestamp_ns), ANNOTATION_TOLERANCE_NS
            )
            mask = None if found is None else load_mask(found, (w, h)).astype(np.uint8)
            g, imu = frame.gnss, frame.imu
            yield (
                ViewFrame(
                    index=frame.index,
                    timestamp_ns=frame.timestamp_ns,
                    left=frame.left_encoded or encode_png(frame.left),
                    xyz=xyz,
                    sparse_depth=sparse,
                    dense_depth=dense,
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


def is_repository(source: str | Path) -> bool:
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
    z = depth_units[v, u].astype(np.float64) / DEPTH_METER
    pix = np.stack([u + PIXEL_ORIGIN, v + PIXEL_ORIGIN, np.ones_like(z)])
    cam = np.linalg.solve(np.asarray(calib.K, np.float64), pix) * z
    lidar = np.asarray(calib.R, np.float64).T @ (cam - np.asarray(calib.t, np.float64)[:, None])
    return np.ascontiguousarray(lidar.T, np.float32)


def _rows(path: Path) -> Iterator[dict[str, Any]]:
    import pyarrow.parquet as pq  # heavy: pyarrow (tens of MB); only for a converted repository

    pf = pq.ParquetFile(str(path))
    for batch in pf.iter_batches(batch_size=8):
        yield from batch.to_pylist()


def _vec3(d: dict[str, Any] | None) -> tuple[float, float, float] | None:
    return None if d is None else (float(d["x"]), float(d["y"]), float(d["z"]))


def dataset_frames(
    root: Path, info: DatasetInfo, sequence: str, every: int
) -> Iterator[tuple[ViewFrame, Calibration]]:
    """A converted sequence's rows in time order (windows in order, their files merged)."""
    mine = sorted(
        (meta.window, rel) for rel, meta in info.files.items() if meta.sequence == sequence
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
    # decode_depth checks the PNG is 16-bit one-channel; its metres are exact in 1/256 m
    return depth_to_png_units(decode_depth(value, where))


def open_repository(cfg: ViewConfig) -> tuple[Path, DatasetInfo, str]:
    """(local folder, its info, the sequence); a Hub repository's sequence is downloaded."""
    info = DatasetInfo.read(cfg.source, revision=cfg.revision)
    sequence = pick_sequence(info.sequences, cfg.sequence, str(cfg.source))
    if Path(cfg.source).is_dir():
        return Path(cfg.source), info, sequence
    local = snapshot_download(
        str(cfg.source),
        repo_type="dataset",
        revision=cfg.revision,
        allow_patterns=[schema.INFO_FILE, f"{schema.sequence_dir(sequence)}/*"],
    )
    return Path(local), info, sequence


# -- predictions -----------------------------------------------------------------------------


def prediction_files(folder: Path, sequence: str) -> StampedFiles:
    """``tomd predict``'s masks of ``sequence`` under ``folder`` (its OUT or OUT/masks).

    Raises:
        ConfigError: no mask folder for the sequence there.
    """
    for cand in (folder / "masks" / sequence, folder / sequence):
        if cand.is_dir():
            files = StampedFiles(sorted(cand.glob("*.png")))
            if len(files):
                return files
    raise ConfigError(
        f"--predictions {folder}: no masks of {sequence} (looked for "
        f"{folder / 'masks' / sequence}/<timestamp_ns>.png and {folder / sequence}/)"
    )


def prediction_for(
    files: StampedFiles | None, f: ViewFrame, size: tuple[int, int]
) -> npt.NDArray[np.uint8] | None:
    if files is None:
        return None
    found = files.near((f.timestamp_ns,), 0)  # predict names each mask by the LiDAR stamp
    return None if found is None else load_mask(found, size).astype(np.uint8)
