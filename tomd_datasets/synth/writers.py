"""Writers for the synthetic world: ROS1 bags, the release's extracted layout, masks.

``write_synth(out, cfg)`` lays out::

    OUT/bags/<sequence>.bag                   ROS1 bags, messages in timestamp order
    OUT/calibration.txt                       the rig (bags carry no calibration)
    OUT/TOMD/<sequence>/Images/left/<ts>.png  the public release's extracted layout
    OUT/TOMD/<sequence>/Images/right/<ts>.png
    OUT/TOMD/<sequence>/Pointclouds/<ts>.npy  (N, 4) float32 x, y, z, intensity
    OUT/TOMD/<sequence>/IMU/imu.csv  GPS/pvt.csv  GPS/navstafix.csv
    OUT/TOMD/<sequence>/Lux/illuminance.csv  Control/cmd_vel.csv  calibration.txt
    OUT/annotations/<sequence>/<ts>.png       palette masks of the left image
    OUT/synth.json                            settings, per-sequence summary, lux spread

``<ts>`` is the timestamp in integer nanoseconds. Each bag is written to a
``.partial`` file and renamed when complete, so an interrupted run leaves no
bag that looks whole.

The two writers are :class:`BagSink` (:mod:`._bag_sink`) and :class:`ReleasedSink`
(:mod:`._released_sink`); this module runs the sequences through them, in
parallel, and summarises what was written.
"""

from __future__ import annotations

import json
import math
import os
import queue as q
import shutil
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from tomd_datasets._io import atomic_write_text
from tomd_datasets.errors import ConfigError
from tomd_datasets.labels import (
    ILLUMINATION_LEVELS,
    LuxQuantiles,
    encode_mask_palette,
    illumination_level,
    lux_quantiles,
)
from tomd_datasets.rig import Calibration
from tomd_datasets.sources.records import Stream
from tomd_datasets.synth._bag_sink import DEFAULT_BAG_TOPICS, BagSink, ImageEncoding, LuxType
from tomd_datasets.synth._released_sink import CsvStyle, ReleasedSink
from tomd_datasets.synth.world import generate_sequence, sequence_name, sequence_world

__all__ = [
    "DEFAULT_BAG_TOPICS",
    "BagSink",
    "ReleasedSink",
    "SequenceSummary",
    "SynthOptions",
    "synth_lux_quantiles",
    "synth_summary_text",
    "write_synth",
]


@dataclass(frozen=True)
class SynthOptions:
    """How ``write_synth`` writes what the world generates.

    Attributes:
        formats: any of ``bag`` (ROS1 bags) and ``released`` (extracted layout).
        compression: bag chunk compression, ``none`` or ``lz4``.
        image_encoding: bag image encoding (``bgra8`` as the ZED driver, ``bgr8``,
            ``rgb8``; ``jpeg``/``png`` write ``CompressedImage``).
        lux_type: bag lux message: ``float32`` (std_msgs/Float32), ``illuminance``
            (sensor_msgs/Illuminance) or ``custom`` (a bag-defined vendor type).
        csv_style: released-layout CSVs, ``plain`` or ``rostopic``.
        jobs: worker processes (sequences are written in parallel).
        overwrite: replace an existing output instead of refusing.
    """

    formats: tuple[str, ...] = ("bag", "released")
    compression: Literal["none", "lz4"] = "none"
    image_encoding: ImageEncoding = "bgra8"
    lux_type: LuxType = "float32"
    csv_style: CsvStyle = "plain"
    jobs: int = 2
    overwrite: bool = False

    def validated(self) -> SynthOptions:
        bad = set(self.formats) - {"bag", "released"}
        if bad or not self.formats:
            raise ConfigError(f"unknown output formats {sorted(bad)}; use bag and/or released")
        if self.compression not in ("none", "lz4"):
            raise ConfigError(f"compression must be none or lz4, not {self.compression!r}")
        if self.image_encoding not in ("bgra8", "bgr8", "rgb8", "jpeg", "png"):
            raise ConfigError(f"unknown image encoding {self.image_encoding!r}")
        if self.lux_type not in ("float32", "illuminance", "custom"):
            raise ConfigError(f"unknown lux type {self.lux_type!r}")
        if self.csv_style not in ("plain", "rostopic"):
            raise ConfigError(f"csv style must be plain or rostopic, not {self.csv_style!r}")
        if self.jobs < 1:
            raise ConfigError("jobs must be at least 1")
        return self


@dataclass
class SequenceSummary:
    """What was written for one sequence (stored in ``synth.json``, all but ``lux``).

    ``lux_levels`` counts the lux readings per illumination level;
    ``lux_quantiles`` is their spread within each level that has any (see
    :func:`~tomd_datasets.labels.lux_quantiles`); ``lux`` holds the readings
    themselves (lux, in time order), so the whole set's spread can be computed
    (:func:`synth_lux_quantiles`).
    """

    name: str
    index: int
    lidar_frames: int = 0
    images: int = 0
    masks: int = 0
    messages: int = 0
    lux_min: float = math.inf
    lux_max: float = -math.inf
    lux_levels: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(ILLUMINATION_LEVELS, 0)
    )
    lux_quantiles: list[LuxQuantiles] = field(default_factory=list)
    first_ns: int = 0
    last_ns: int = 0
    lux: list[float] = field(default_factory=list, repr=False)

    def to_jsonable(self) -> dict[str, Any]:
        """The ``synth.json`` record: every field but the raw ``lux`` readings."""
        record = asdict(self)
        del record["lux"]
        out: dict[str, Any] = _jsonable(record)
        return out

    def render(self) -> str:
        """What ``tomd synth`` prints: one line, then one per non-empty illumination level."""
        lv = ", ".join(f"{k} {v}" for k, v in self.lux_levels.items())
        head = (
            f"{self.name}: {self.lidar_frames} LiDAR frames, {self.images} images, "
            f"{self.masks} masks, lux {self.lux_min:.1f}..{self.lux_max:.1f} ({lv})"
        )
        return "\n".join([head, *(f"  {q.render()}" for q in self.lux_quantiles)])


def synth_lux_quantiles(summaries: Sequence[SequenceSummary]) -> tuple[LuxQuantiles, ...]:
    """The spread of lux within each illumination level over all ``summaries`` together."""
    readings = [v for s in summaries for v in s.lux]
    return lux_quantiles(np.asarray(readings, np.float64))


def synth_summary_text(summaries: Sequence[SequenceSummary]) -> str:
    """``tomd synth``'s report: each sequence (:meth:`SequenceSummary.render`), then the set's
    lux spread per non-empty level."""
    lines = [s.render() for s in summaries]
    if len(summaries) > 1:
        every = synth_lux_quantiles(summaries)
        if every:
            lines.append(f"all {len(summaries)} sequences:")
            lines += [f"  {q.render()}" for q in every]
    return "\n".join(lines)


_PROGRESS: Any = None


def _init_worker(queue: Any) -> None:
    global _PROGRESS
    _PROGRESS = queue


def _open_sinks(
    stack: ExitStack, out: Path, name: str, calib: Calibration, opts: SynthOptions
) -> tuple[BagSink | None, ReleasedSink | None]:
    """The writers of sequence ``name`` that ``opts.formats`` asks for, entered on ``stack``."""
    bag: BagSink | None = None
    rel: ReleasedSink | None = None
    if "bag" in opts.formats:
        (out / "bags").mkdir(parents=True, exist_ok=True)
        bag = stack.enter_context(
            BagSink(
                out / "bags" / f"{name}.bag",
                compression=opts.compression,
                image_encoding=opts.image_encoding,
                lux_type=opts.lux_type,
            )
        )
    if "released" in opts.formats:
        rel = stack.enter_context(
            ReleasedSink(out / "TOMD" / name, calib, csv_style=opts.csv_style)
        )
    return bag, rel


def _write_mask(path: Path, mask: npt.NDArray[np.bool_]) -> None:
    png = cv2.cvtColor(encode_mask_palette(mask), cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(path), png)


def _count(summary: SequenceSummary, stream: Stream, value: Any) -> None:
    """Add one written message of ``stream`` to ``summary``."""
    summary.messages += 1
    if stream is Stream.LIDAR:
        summary.lidar_frames += 1
    elif stream in (Stream.LEFT, Stream.RIGHT):
        summary.images += 1
    elif stream is Stream.LUX:
        lux = float(value)
        summary.lux_min = min(summary.lux_min, lux)
        summary.lux_max = max(summary.lux_max, lux)
        summary.lux_levels[illumination_level(lux)] += 1
        summary.lux.append(lux)


def _write_sequence(out: Path, cfg: Any, index: int, opts: SynthOptions) -> SequenceSummary:
    name = sequence_name(cfg, index)
    summary = SequenceSummary(name=name, index=index)
    calib = sequence_world(cfg, index).calibration
    ann_dir = out / "annotations" / name
    ann_dir.mkdir(parents=True, exist_ok=True)
    with ExitStack() as stack:
        bag, rel = _open_sinks(stack, out, name, calib, opts)
        pending = 0
        for ev in generate_sequence(cfg, index):
            if summary.first_ns == 0:
                summary.first_ns = ev.timestamp_ns
            summary.last_ns = max(summary.last_ns, ev.timestamp_ns)
            if ev.stream == "mask":
                _write_mask(ann_dir / f"{ev.timestamp_ns}.png", ev.value)
                summary.masks += 1
                continue
            stream = Stream(ev.stream)
            if bag is not None:
                bag.write(ev.timestamp_ns, stream, ev.value)
            if rel is not None:
                rel.write(ev.timestamp_ns, stream, ev.value)
            _count(summary, stream, ev.value)
            if stream is Stream.LIDAR:
                pending += 1
                if _PROGRESS is not None and pending >= 5:
                    _PROGRESS.put(pending)
                    pending = 0
        summary.lux_quantiles = list(lux_quantiles(np.asarray(summary.lux, np.float64)))
        if _PROGRESS is not None and pending:
            _PROGRESS.put(pending)
    return summary


def _targets(out: Path, names: Iterable[str], opts: SynthOptions) -> Iterator[Path]:
    for name in names:
        if "bag" in opts.formats:
            yield out / "bags" / f"{name}.bag"
        if "released" in opts.formats:
            yield out / "TOMD" / name
        yield out / "annotations" / name


def _clear_targets(out: Path, names: Iterable[str], opts: SynthOptions) -> None:
    """Remove what a previous run wrote for ``names``, or refuse unless ``opts.overwrite``."""
    existing = [p for p in _targets(out, names, opts) if p.exists()]
    if existing and not opts.overwrite:
        raise ConfigError(
            f"{existing[0]} already exists ({len(existing)} outputs in {out}); "
            "pass --overwrite to replace them"
        )
    for p in existing:
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


def _write_all(
    out: Path, cfg: Any, opts: SynthOptions, jobs: int, bar: Any
) -> list[SequenceSummary]:
    """Every sequence of ``cfg``, in ``jobs`` worker processes (in this one when 1)."""
    if jobs <= 1:
        _init_worker(_BarQueue(bar))
        try:
            return [_write_sequence(out, cfg, i, opts) for i in range(cfg.sequences)]
        finally:
            _init_worker(None)
    ctx = get_context("fork")
    queue = ctx.Manager().Queue()
    with ProcessPoolExecutor(
        max_workers=jobs, mp_context=ctx, initializer=_init_worker, initargs=(queue,)
    ) as pool:
        futs = [pool.submit(_write_sequence, out, cfg, i, opts) for i in range(cfg.sequences)]
        while not all(f.done() for f in futs):
            _drain(queue, bar, timeout=0.2)
        _drain(queue, bar, timeout=0.0)
        return [f.result() for f in futs]


def write_synth(
    out: str | Path,
    cfg: Any,
    opts: SynthOptions | None = None,
    *,
    progress: bool = True,
) -> list[SequenceSummary]:
    """Generate ``cfg.sequences`` synthetic sequences and write them under ``out``.

    Args:
        out: output directory (created).
        cfg: a :class:`tomd_datasets.synth.world.SynthConfig`.
        opts: output options; defaults write both bags and the released layout.
        progress: show a progress bar of LiDAR frames written.

    Raises:
        ConfigError: bad options, or outputs already exist and ``overwrite`` is off.
    """
    opts = (opts or SynthOptions()).validated()
    cfg = cfg.validated()
    out = Path(out)
    _clear_targets(out, [sequence_name(cfg, i) for i in range(cfg.sequences)], opts)
    out.mkdir(parents=True, exist_ok=True)
    total = round(cfg.duration_s * cfg.lidar_hz) * cfg.sequences
    jobs = min(opts.jobs, cfg.sequences, os.cpu_count() or 1)
    bar = tqdm(total=total, unit="frame", desc="synth", disable=not progress or None)
    try:
        summaries = _write_all(out, cfg, opts, jobs, bar)
    finally:
        bar.close()
    calib = sequence_world(cfg, 0).calibration
    (out / "calibration.txt").write_text(calib.to_text(), encoding="utf-8")
    meta = {
        "generator": "tomd synth",
        "config": _jsonable(asdict(cfg)),
        "options": _jsonable(asdict(opts)),
        "sequences": [s.to_jsonable() for s in summaries],
        "lux_quantiles": _jsonable([asdict(q) for q in synth_lux_quantiles(summaries)]),
    }
    atomic_write_text(out / "synth.json", json.dumps(meta, indent=2))
    return summaries


class _BarQueue:
    def __init__(self, bar: Any) -> None:
        self.bar = bar

    def put(self, n: int) -> None:
        self.bar.update(n)


def _drain(queue: Any, bar: Any, timeout: float) -> None:
    try:
        n = queue.get(timeout=timeout) if timeout > 0 else queue.get_nowait()
        bar.update(n)
        while True:
            bar.update(queue.get_nowait())
    except q.Empty:
        return


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, (np.integer, np.floating)):
        return obj.item()
    return obj
