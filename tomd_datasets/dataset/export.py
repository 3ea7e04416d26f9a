"""``tomd convert``: recordings → a Hub-ready dataset repository (Parquet + card).

The way through (each step named in :func:`convert`):

1. *plan*: discover sequences; per sequence find its calibration and its
   annotation files; check the calibration against the first left image; cut
   the sequence into time windows (:func:`~.builder.plan_shards`).
2. *frames*: run the :class:`~.builder.TomdFrames` builder over all shards with
   ``datasets``' sharded generation (``num_proc``) into an Arrow cache under
   ``DIR/.tomd-work/<fingerprint>/``. A completed cache is reused by a rerun.
3. *split*: join the shards (fixing ``frame_index`` from the shard reports),
   assign splits — seeded 8:1:1 over the sorted (sequence, frame) keys of the
   labelled frames; whole sequences for ``annotated_by_sequence``; one split
   per sequence for ``sequences``; test frames grouped by illumination.
4. *write*: stream each group into size-capped Parquet shards with pyarrow
   (zstd, small row groups, the ``huggingface`` features metadata kept), in a
   staging folder; sha256 of every file.
5. *publish*: move the staged ``data/`` into DIR, then write ``tomd_info.json``
   and, last, ``README.md``. ``datasets`` reads nothing until the card exists
   and the card only names complete splits, so an interrupted conversion never
   leaves a half-written split that ``load_dataset`` would pick up; the same
   inputs always give byte-identical Parquet files.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from tomd_datasets._io import atomic_write_text
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import (
    EmptySplitError,
    NoAnnotationsError,
    OutputExistsError,
)
from tomd_datasets.errors import CalibrationError, ConfigError, DatasetError, TomdError
from tomd_datasets.frames import FrameReport, FrameTolerances
from tomd_datasets.rig import Calibration, default_calibration, load_calibration
from tomd_datasets.sources.base import SourceSpec
from tomd_datasets.sources.topicmap import TopicMap

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "ConvertOptions",
    "ConvertResult",
    "assign_by_sequence",
    "assign_random",
    "convert",
]

_SEC = 1_000_000_000
_ANNOTATION_EXT = {".png", ".bmp", ".tif", ".tiff"}
EmptyPolicy = Literal["error", "omit"]


@dataclass(frozen=True)
class ConvertOptions:
    """What ``tomd convert`` does; every field is a CLI option.

    Attributes:
        configs: which configs to write (default all three).
        explicit_configs: the user named ``configs``: a config that cannot be
            built is then an error rather than omitted with a note.
        seed: seed of the split permutation (and of the sequence assignment's
            tie-break).
        ratios: train : validation : test proportions (default 8:1:1).
        completion: IP_Basic variant for D_d: ``fast`` (default) or ``multiscale``.
        window_s: length of a shard's time window in seconds (default 30).
        num_proc: worker processes (``datasets`` sharded generation).
        annotations: folder of masks, per-sequence subfolders or flat; default:
            ``annotations/<sequence>/`` beside or above each source.
        calibration: one calibration file for every source; default: a
            released folder's ``calibration.txt``, a ``calibration.txt``
            beside or above a bag, else the published rig.
        scale_calibration: rescale K to the images' size when they differ
            (otherwise a size mismatch is an error).
        tolerances: frame assembly tolerances.
        topic_map: the topic/sensor map (default: the shipped one).
        empty_splits: what to do with an empty lux split of ``annotated``:
            ``error`` (default) or ``omit`` it with a note in the card.
        overwrite: replace an output folder holding a different conversion.
        keep_work: keep the Arrow cache under ``DIR/.tomd-work`` afterwards.
        license: the card's licence field (Hub licence id).
        png_level: PNG zlib level (0-9).
        progress: show progress bars.
    """

    configs: tuple[str, ...] = schema.CONFIGS
    explicit_configs: bool = False
    seed: int = 0
    ratios: tuple[float, float, float] = (8.0, 1.0, 1.0)
    completion: Literal["fast", "multiscale"] = "fast"
    window_s: float = 30.0
    num_proc: int = 1
    annotations: Path | None = None
    calibration: Path | None = None
    scale_calibration: bool = False
    tolerances: FrameTolerances = field(default_factory=FrameTolerances)
    topic_map: TopicMap | None = None
    empty_splits: EmptyPolicy = "error"
    overwrite: bool = False
    keep_work: bool = False
    license: str = "unknown"
    png_level: int = 1
    progress: bool = True

    def validated(self) -> ConvertOptions:
        """Raise :class:`ConfigError` on an invalid option."""
        bad = [c for c in self.configs if c not in schema.CONFIGS]
        if bad or not self.configs:
            raise ConfigError(
                f"unknown configs {bad}; choose from {', '.join(schema.CONFIGS)}"
                if bad
                else "no config to write"
            )
        if len(self.ratios) != 3 or min(self.ratios) <= 0:
            raise ConfigError(f"split ratios must be three positive numbers, got {self.ratios}")
        if self.completion not in ("fast", "multiscale"):
            raise ConfigError(f"completion must be fast or multiscale, not {self.completion!r}")
        if not self.window_s > 0:
            raise ConfigError(f"window must be positive, got {self.window_s} s")
        if self.num_proc < 1:
            raise ConfigError("num_proc must be at least 1")
        if self.empty_splits not in ("error", "omit"):
            raise ConfigError(f"empty_splits must be error or omit, not {self.empty_splits!r}")
        if not 0 <= self.png_level <= 9:
            raise ConfigError(f"png level must be 0-9, got {self.png_level}")
        self.tolerances.validated()
        return self


@dataclass
class ConvertResult:
    """What a conversion wrote: the repository folder and its ``tomd_info.json``."""

    out: Path
    info: dict[str, Any]
    up_to_date: bool = False

    def summary(self) -> str:
        lines = []
        for cfg, c in self.info["configs"].items():
            sizes = ", ".join(f"{s} {v['num_examples']}" for s, v in c["splits"].items())
            lines.append(f"{cfg}: {sizes}")
        for cfg, why in self.info.get("omitted", {}).items():
            lines.append(f"{cfg}: omitted ({why})")
        for note in self.info.get("notes", []):
            lines.append(f"note: {note}")
        state = "up to date" if self.up_to_date else "wrote"
        return "\n".join([*lines, f"{state} {self.out}"])


# -- split assignment ------------------------------------------------------------------------


def _counts(n: int, ratios: Sequence[float]) -> list[int]:
    """Largest-remainder allocation of n items to the ratios (ties to the earlier split)."""
    total = float(sum(ratios))
    exact = [n * r / total for r in ratios]
    base = [math.floor(x) for x in exact]
    order = sorted(range(len(ratios)), key=lambda i: (-(exact[i] - base[i]), i))
    for i in order[: n - sum(base)]:
        base[i] += 1
    return base


def assign_random(n: int, ratios: Sequence[float], seed: int) -> npt.NDArray[np.int8]:
    """Split ids (0 train, 1 validation, 2 test) of n keys taken in sorted order.

    A seeded permutation of the keys; the first ``n·8/10`` (largest-remainder
    rounding) go to train, the next ``n/10`` to validation, the rest to test.
    """
    counts = _counts(n, ratios)
    perm = np.random.default_rng(seed).permutation(n)
    out = np.empty(n, np.int8)
    out[perm[: counts[0]]] = 0
    out[perm[counts[0] : counts[0] + counts[1]]] = 1
    out[perm[counts[0] + counts[1] :]] = 2
    return out


def assign_by_sequence(
    sizes: dict[str, int], ratios: Sequence[float], seed: int
) -> dict[str, int] | None:
    """Whole sequences to splits (0/1/2), each split non-empty, closest to the ratios.

    Exhaustive for up to 10 sequences (3^10 assignments), greedy beyond.
    Returns ``None`` when fewer than three sequences have frames.
    """
    names = [s for s in sorted(sizes) if sizes[s] > 0]
    if len(names) < 3:
        return None
    order = [names[i] for i in np.random.default_rng(seed).permutation(len(names))]
    total = float(sum(sizes[s] for s in order))
    target = [r / float(sum(ratios)) for r in ratios]

    def cost(assign: Sequence[int]) -> float:
        got = [0.0, 0.0, 0.0]
        for s, a in zip(order, assign, strict=True):
            got[a] += sizes[s]
        return sum(abs(g / total - t) for g, t in zip(got, target, strict=True))

    if len(order) <= 10:
        import itertools

        best: tuple[int, ...] | None = None
        best_cost = math.inf
        for assign in itertools.product(range(3), repeat=len(order)):
            if len(set(assign)) < 3:
                continue
            c = cost(assign)
            if c < best_cost - 1e-12:
                best, best_cost = assign, c
        assert best is not None
        return dict(zip(order, best, strict=True))
    # greedy: smallest sequences seed validation and test, then largest deficit first
    by_size = sorted(order, key=lambda s: (-sizes[s], order.index(s)))
    out = {by_size[-1]: 1, by_size[-2]: 2}
    got = [0.0, float(sizes[by_size[-1]]), float(sizes[by_size[-2]])]
    for s in by_size[:-2]:
        k = max(range(3), key=lambda i: (target[i] * total - got[i], -i))
        out[s] = k
        got[k] += sizes[s]
    return out


# -- planning --------------------------------------------------------------------------------


@dataclass
class _Plan:
    spec: SourceSpec
    calib: Calibration
    calib_from: str
    image_size: tuple[int, int]
    annotations: list[Path]
    annotations_from: str | None


def _find_calibration(spec: SourceSpec, opts: ConvertOptions) -> tuple[Calibration, str]:
    if opts.calibration is not None:
        return load_calibration(opts.calibration), str(opts.calibration)
    base = spec.paths[0]
    cands = (
        [base / "calibration.txt"]
        if spec.kind == "released"
        else [base.parent / "calibration.txt", base.parent.parent / "calibration.txt"]
    )
    if spec.kind == "bag" and base.is_dir():  # a ROS2 bag folder
        cands.insert(0, base / "calibration.txt")
    for c in cands:
        if c.is_file():
            return load_calibration(c), str(c)
    return default_calibration(), "default rig (published TOMD calibration)"


def _annotation_files(folder: Path) -> list[Path]:
    return sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in _ANNOTATION_EXT
    )


def _find_annotations(spec: SourceSpec, opts: ConvertOptions) -> tuple[list[Path], str | None]:
    name = spec.name
    if opts.annotations is not None:
        root = Path(opts.annotations)
        if not root.is_dir():
            raise NoAnnotationsError(f"{root}: annotation folder does not exist")
        sub = root / name
        if sub.is_dir():
            return _annotation_files(sub), str(sub)
        flat = _annotation_files(root)
        # a flat folder serves every sequence: each matches its own stamps
        return flat, str(root) if flat else None
    base = spec.paths[0]
    for anc in (base.parent, base.parent.parent, base):
        sub = anc / "annotations" / name
        if sub.is_dir():
            return _annotation_files(sub), str(sub)
    return [], None


def _first_image_size(spec: SourceSpec, topic_map: TopicMap | None) -> tuple[int, int]:
    from tomd_datasets.sources.base import open_source
    from tomd_datasets.sources.records import Stream

    with open_source(spec, topic_map) as src:
        src.check_required()
        for sample in src.samples([Stream.LEFT]):
            img = sample.value()
            return int(img.shape[1]), int(img.shape[0])
    raise DatasetError(f"{spec.paths[0]}: no left image to convert")


def _plan(sources: Sequence[str | Path], opts: ConvertOptions) -> list[_Plan]:
    from tomd_datasets.sources.base import discover_sources

    plans = []
    for spec in discover_sources(sources, opts.topic_map):
        calib, calib_from = _find_calibration(spec, opts)
        w, h = _first_image_size(spec, opts.topic_map)
        if calib.image_size != (w, h):
            if not opts.scale_calibration:
                raise CalibrationError(
                    f"{spec.paths[0]}: images are {w}x{h} but the calibration ({calib_from}) "
                    f"is for {calib.image_size[0]}x{calib.image_size[1]}; pass --calib with the "
                    "right file, or --scale-calib to rescale K to the images"
                )
            calib = calib.scaled(w, h)
            calib_from += f" (scaled to {w}x{h})"
        files, ann_from = _find_annotations(spec, opts)
        plans.append(_Plan(spec, calib, calib_from, (w, h), files, ann_from))
    return plans


def _file_id(p: Path) -> list[Any]:
    """Identity of an input for the fingerprint: path and size (a folder: count, total size)."""
    if p.is_dir():
        n = size = 0
        for root, _, files in os.walk(p):
            for f in files:
                n += 1
                size += os.path.getsize(os.path.join(root, f))
        return [str(p.resolve()), n, size]
    return [str(p.resolve()), p.stat().st_size if p.exists() else -1]


def _fingerprint(plans: Sequence[_Plan], opts: ConvertOptions) -> str:
    payload = {
        "format": schema.FORMAT_VERSION,
        "sources": [
            {
                "name": p.spec.name,
                "kind": p.spec.kind,
                "paths": [_file_id(q) for q in p.spec.paths],
                "calibration": p.calib.to_dict(),
                "annotations": [[f.name, f.stat().st_size] for f in p.annotations],
            }
            for p in plans
        ],
        "settings": _settings(opts),
        "topic_map": repr(opts.topic_map),
    }
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def _settings(opts: ConvertOptions) -> dict[str, Any]:
    tol = asdict(opts.tolerances)
    tol["require"] = sorted(str(s) for s in opts.tolerances.require)
    return {
        "configs": list(opts.configs),
        "seed": opts.seed,
        "ratios": list(opts.ratios),
        "completion": f"IP_Basic fill_in_{opts.completion}",
        "max_depth_m": 100.0,
        "window_s": opts.window_s,
        "tolerances": tol,
        "empty_splits": opts.empty_splits,
        "png_level": opts.png_level,
        "license": opts.license,
        "depth_encoding": f"uint16 PNG, metres x {schema.DEPTH_SCALE:g}, 0 = no depth",
        "projection": "paper: round(K p'/z') - (1, 1), nearest point kept",
    }


# -- the output folder -----------------------------------------------------------------------


def _read_info(out: Path) -> dict[str, Any] | None:
    p = out / schema.INFO_FILE
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _publishing(out: Path) -> bool:
    """True when ``out``'s card is the stand-in of an unfinished publish."""
    card = out / schema.CARD_FILE
    try:
        with card.open(encoding="utf-8", errors="replace") as f:
            return schema.is_incomplete_card(f.read(512))
    except OSError:
        return False


def _check_out(out: Path, fingerprint: str, opts: ConvertOptions) -> bool:
    """True when ``out`` already holds this very conversion (nothing to do)."""
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out}: exists and is not a folder")
    if not out.exists():
        return False
    info = _read_info(out)
    entries = sorted(p.name for p in out.iterdir() if p.name != schema.WORK_DIR)
    if _publishing(out):
        # a conversion killed while publishing: its data/ may be old, new or absent,
        # and load_dataset refuses the folder; redo the publish
        return False
    if info is None:
        if entries:
            raise OutputExistsError(
                f"{out}: holds files that are not a TOMD conversion ({', '.join(entries[:3])}"
                f"{'...' if len(entries) > 3 else ''}); choose an empty or new --out"
            )
        return False
    same = info.get("fingerprint") == fingerprint
    if same and (out / schema.CARD_FILE).is_file():
        return True
    if not same and not opts.overwrite:
        names = ", ".join(s["sequence"] for s in info.get("sources", []))
        raise OutputExistsError(
            f"{out}: holds a different TOMD conversion (of {names or 'other sources'}, "
            "or with other settings); pass --overwrite to replace it, or choose another --out"
        )
    return False


# -- frames (stage 2) ------------------------------------------------------------------------


def _unwrap(err: BaseException) -> TomdError | None:
    seen: BaseException | None = err
    while seen is not None:
        if isinstance(seen, TomdError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def _run_frames(
    plans: Sequence[_Plan], opts: ConvertOptions, work: Path
) -> tuple[list[Path], list[Any]]:
    """Stage 2: the builder over all shards. Returns the Arrow files and the shard list."""
    import datasets

    from tomd_datasets.dataset.builder import FRAMES_SPLIT, FrameSettings, TomdFrames, plan_shards
    from tomd_datasets.sources.base import open_source

    keep: Literal["all", "annotated"] = "all" if schema.SEQUENCES in opts.configs else "annotated"
    right = schema.SEQUENCES in opts.configs
    shards: list[Any] = []
    for plan in plans:
        settings = FrameSettings(
            calibration=plan.calib.to_dict(),
            completion=opts.completion,
            annotations=tuple(str(p) for p in plan.annotations),
            keep=keep,
            right=right,
            png_level=opts.png_level,
            tolerances=opts.tolerances,
        )
        with open_source(plan.spec, opts.topic_map) as src:
            span = src.time_span()
        new = plan_shards(
            plan.spec, span, int(opts.window_s * _SEC), settings, topic_map=opts.topic_map
        )
        for s in new:  # number shards globally: their reports share one folder
            object.__setattr__(s, "index", len(shards))
            shards.append(s)
    frames_dir = work / "frames"
    report_dir = work / "reports"
    done = (frames_dir / "dataset_info.json").is_file() and all(
        (report_dir / f"shard-{s.index:05d}.json").is_file() for s in shards
    )
    if not done:
        # a killed run leaves datasets' ``.incomplete`` folder and stale reports behind
        for stale in (frames_dir, Path(str(frames_dir) + ".incomplete"), report_dir):
            shutil.rmtree(stale, ignore_errors=True)
        builder = TomdFrames(
            cache_dir=str(work / "cache"),
            config_name="frames",
            shards=tuple(shards),
            right=right,
            report_dir=str(report_dir),
        )
        was_enabled = datasets.is_progress_bar_enabled()
        if not opts.progress:
            datasets.disable_progress_bars()
        try:
            builder.download_and_prepare(
                output_dir=str(frames_dir),
                file_format="arrow",
                num_proc=opts.num_proc if opts.num_proc > 1 else None,
            )
        except Exception as err:
            cause = _unwrap(err)
            if cause is not None:
                raise cause from err
            raise
        finally:
            if was_enabled:
                datasets.enable_progress_bars()
    files = sorted(frames_dir.glob(f"*-{FRAMES_SPLIT}*.arrow"))
    return files, shards


def _open_frames(files: Sequence[Path]) -> pa.Table:
    import pyarrow as pa

    tables = []
    for f in files:
        with pa.memory_map(str(f)) as source:
            # datasets writes the IPC stream format; reading from a memory map is
            # zero-copy, so image bytes stay on disk until a row group needs them
            tables.append(pa.ipc.open_stream(source).read_all())
    if not tables:
        raise DatasetError("the frames builder wrote no data")
    return pa.concat_tables(tables)


#: Image bytes read through one memory map of the frames before it is re-opened.
REMAP_BYTES = 32 << 20


class _FrameStore:
    """The frames table, memory-mapped, handing out rows.

    Pages of a memory map that were read stay resident (and count in the
    process's RSS, which is what schedulers such as Slurm enforce) until the
    map is released. Re-mapping after every :data:`REMAP_BYTES` of image data
    read keeps peak RSS flat whatever the bag's length; rows already handed out
    keep their own map alive until they are dropped.

    The builder numbers frames per time window; the store's table carries the
    frame index within the sequence (computed once, on the first map).
    """

    def __init__(
        self, files: Sequence[Path], shards: Sequence[Any], reports: Sequence[Any], budget: int
    ) -> None:
        self._files = list(files)
        self._budget = budget
        self._read = 0
        first = _open_frames(self._files)
        self._frame_index = _frame_index(first, shards, reports)
        self._table: pa.Table | None = self._indexed(first)

    def _indexed(self, table: pa.Table) -> pa.Table:
        col = table.schema.get_field_index(schema.FRAME_INDEX)
        return table.set_column(col, schema.FRAME_INDEX, self._frame_index)

    def table(self) -> pa.Table:
        if self._table is None:
            self._table = self._indexed(_open_frames(self._files))
        return self._table

    def take(self, columns: Sequence[str], idx: npt.NDArray[np.int64], nbytes: int) -> pa.Table:
        """Rows ``idx`` of ``columns``; ``nbytes`` (their image bytes) counts toward a re-map."""
        if self._read >= self._budget:
            self._table, self._read = None, 0
        out = _take_rows(self.table().select(list(columns)), idx)
        self._read += nbytes
        return out

    def release(self) -> None:
        self._table = None


# -- writing (stage 4) -----------------------------------------------------------------------


@dataclass
class _Written:
    path: str
    sha256: str
    bytes: int
    rows: int
    config: str
    group: str
    num_bytes: int


def _row_bytes(table: pa.Table) -> npt.NDArray[np.int64]:
    """Approximate stored bytes per row: the image payloads plus a small fixed part."""
    import pyarrow.compute as pc

    out = np.full(table.num_rows, 256, np.int64)
    for col in schema.IMAGE_COLUMNS:
        if col in table.column_names:
            lengths = pc.binary_length(pc.struct_field(table[col], "bytes"))
            out += np.asarray(pc.fill_null(lengths, 0).to_numpy(zero_copy_only=False), np.int64)
    return out


def _layout(rows: int, total_bytes: int) -> int:
    """How many files a group of ``rows`` rows and ``total_bytes`` bytes is cut into."""
    by_size = -(-total_bytes // schema.SHARD_MAX_BYTES)
    by_workers = min(schema.MIN_SHARDS, rows // schema.MIN_ROWS_PER_SHARD)
    return max(1, by_size, by_workers)


def _writer_options(schema_: pa.Schema) -> dict[str, Any]:
    """Per-column Parquet options: PNG bytes plain, no statistics; the rest zstd + dictionary."""
    import pyarrow as pa

    def leaves(prefix: str, t: pa.DataType) -> list[str]:
        if pa.types.is_struct(t):
            return [leaf for f in t for leaf in leaves(f"{prefix}.{f.name}", f.type)]
        return [prefix]

    compression: dict[str, str] = {}
    encoding: dict[str, str] = {}
    dictionary: list[str] = []
    statistics: list[str] = []
    for f in schema_:
        image = f.name in schema.IMAGE_COLUMNS
        for leaf in leaves(f.name, f.type):
            if image and leaf.endswith(".bytes"):
                # already-compressed PNG: a codec only burns CPU on every read
                # and no min/max statistics: meaningless for PNG bytes, and the
                # writer holds them for every page until the file is closed
                compression[leaf] = "none"
                encoding[leaf] = "PLAIN"
            else:
                compression[leaf] = "zstd"
                dictionary.append(leaf)
                statistics.append(leaf)
    return {
        "compression": compression,
        "column_encoding": encoding,
        "use_dictionary": dictionary,
        "write_statistics": statistics,
    }


def _sha256(path: Path) -> str:
    from tomd_datasets._io import sha256_file

    return sha256_file(path)


def _take_rows(table: pa.Table, idx: npt.NDArray[np.int64]) -> pa.Table:
    """``table.take(idx)`` that copies at most the rows taken.

    Arrow's ``take`` on a chunked column first concatenates every chunk, so on
    the memory-mapped frames table each call copied a whole image column into
    memory: peak memory grew with the bag's length. Slices are zero-copy; runs
    of consecutive indices become one slice each, and only when the result
    spans several chunks is it copied into one.
    """
    import pyarrow as pa

    if len(idx) == 0:
        return table.slice(0, 0)
    breaks = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = np.concatenate(([0], breaks))
    ends = np.concatenate((breaks, [len(idx)]))
    parts = [table.slice(int(idx[a]), int(b - a)) for a, b in zip(starts, ends, strict=True)]
    return pa.concat_tables(parts).combine_chunks()


def _write_group(
    store: _FrameStore,
    rows: npt.NDArray[np.int64],
    row_bytes: npt.NDArray[np.int64],
    config: str,
    group: str,
    staging: Path,
    tick: Callable[[int], None],
) -> list[_Written]:
    import pyarrow.parquet as pq

    feats = schema.features(config)
    arrow_schema = feats.arrow_schema
    meta = dict(arrow_schema.metadata or {})
    meta[schema.PARQUET_METADATA_KEY.encode()] = json.dumps(
        {"format_version": schema.FORMAT_VERSION, "config": config, "group": group},
        sort_keys=True,
    ).encode()
    arrow_schema = arrow_schema.with_metadata(meta)
    total = int(row_bytes[rows].sum())
    n_files = _layout(len(rows), total)
    mean = max(1, total // max(1, len(rows)))
    per_group = int(np.clip(schema.ROW_GROUP_MAX_BYTES // mean, 1, schema.ROW_GROUP_MAX_ROWS))
    opts = _writer_options(arrow_schema)
    out = []
    for i, part in enumerate(np.array_split(rows, n_files)):
        rel = schema.shard_path(config, group, i, n_files)
        path = staging / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        with pq.ParquetWriter(str(path), arrow_schema, write_page_index=True, **opts) as w:
            for start in range(0, len(part), per_group):
                idx = part[start : start + per_group]
                nbytes = int(row_bytes[idx].sum())
                chunk = store.take(list(feats), idx, nbytes).cast(arrow_schema)
                w.write_table(chunk, row_group_size=len(idx))
                tick(len(idx))
            if len(part) == 0:
                w.write_table(arrow_schema.empty_table())
        out.append(
            _Written(
                rel,
                _sha256(path),
                path.stat().st_size,
                len(part),
                config,
                group,
                int(row_bytes[part].sum()),
            )
        )
    return out


# -- splits (stage 3) ------------------------------------------------------------------------


@dataclass
class _ConfigPlan:
    groups: dict[str, npt.NDArray[np.int64]]
    splits: dict[str, list[str]]
    notes: list[str] = field(default_factory=list)


def _lux_groups(
    config: str,
    test_rows: npt.NDArray[np.int64],
    illum: npt.NDArray[np.int64],
    lux: npt.NDArray[np.float64],
    policy: EmptyPolicy,
    groups: dict[str, npt.NDArray[np.int64]],
    splits: dict[str, list[str]],
    notes: list[str],
) -> None:
    test_groups = []
    for k, level in enumerate(schema.ILLUMINATION_NAMES):
        g = schema.TEST_GROUPS[level]
        sel = test_rows[illum[test_rows] == k]
        test_groups.append(g)
        groups[g] = sel
        if len(sel):
            splits[g] = [g]
            continue
        known = lux[test_rows][np.isfinite(lux[test_rows])]
        span = f"{known.min():.1f}..{known.max():.1f} lx" if len(known) else "no lux"
        msg = (
            f"{config}: no test frame has {level} illumination, so {g} would be empty "
            f"(test lux {span})"
        )
        if policy == "error":
            raise EmptySplitError(msg + "; pass --empty-splits omit to leave the split out")
        notes.append(msg + "; split omitted")
    unknown = test_rows[illum[test_rows] < 0]
    if len(unknown):
        groups[schema.TEST_UNKNOWN] = unknown
        test_groups.append(schema.TEST_UNKNOWN)
        notes.append(
            f"{config}: {len(unknown)} test frames have no lux reading: they are in test "
            "but in no test_low/medium/high split"
        )
    splits[schema.TEST] = [g for g in test_groups if len(groups[g])]


def _plan_configs(
    table: pa.Table, opts: ConvertOptions, sequences: Sequence[str]
) -> tuple[dict[str, _ConfigPlan], dict[str, str]]:
    import pyarrow.compute as pc

    n = table.num_rows
    seq = np.asarray(table[schema.SEQUENCE].to_pylist(), dtype=object)
    illum = np.asarray(table[schema.ILLUMINATION].to_numpy(zero_copy_only=False), np.int64)
    lux = np.asarray(
        pc.fill_null(table[schema.LUX], float("nan")).to_numpy(zero_copy_only=False), np.float64
    )
    labelled = np.asarray(table[schema.MASK].is_valid().to_numpy(zero_copy_only=False), bool)
    plans: dict[str, _ConfigPlan] = {}
    omitted: dict[str, str] = {}
    all_rows = np.arange(n, dtype=np.int64)
    groups: dict[str, npt.NDArray[np.int64]]
    splits: dict[str, list[str]]
    notes: list[str]
    if schema.SEQUENCES in opts.configs:
        groups = {}
        for name in sequences:
            sel = all_rows[seq == name]
            if not len(sel):
                raise EmptySplitError(
                    f"sequences: {name} has no frame left after assembly, so its split would "
                    f"be empty (see the accounting in {schema.INFO_FILE} or run tomd inspect)"
                )
            groups[schema.split_name(name)] = sel
        plans[schema.SEQUENCES] = _ConfigPlan(groups, {g: [g] for g in groups})
    lab = all_rows[labelled]  # already in (sequence, time) order: shards are
    wants_annotated = [
        c for c in (schema.ANNOTATED, schema.ANNOTATED_BY_SEQUENCE) if c in opts.configs
    ]
    if wants_annotated and not len(lab):
        raise NoAnnotationsError(
            "no frame matched an annotation: the annotated configs need labelled frames "
            "(annotations are named by the left image's or LiDAR's timestamp in ns); "
            "pass --annotations DIR, or --configs sequences to convert without labels"
        )
    if schema.ANNOTATED in opts.configs:
        split_of = assign_random(len(lab), opts.ratios, opts.seed)
        groups, splits, notes = {}, {}, []
        for k, name in enumerate(schema.SPLITS):
            sel = lab[split_of == k]
            if not len(sel):
                need = _min_frames(opts.ratios)
                raise EmptySplitError(
                    f"annotated: {len(lab)} labelled frames leave {name} empty at "
                    f"{':'.join(f'{r:g}' for r in opts.ratios)}; "
                    f"need at least {need} labelled frames"
                )
            if name != schema.TEST:
                groups[name] = sel
                splits[name] = [name]
            else:
                _lux_groups(
                    schema.ANNOTATED, sel, illum, lux, opts.empty_splits, groups, splits, notes
                )
        plans[schema.ANNOTATED] = _ConfigPlan(groups, _ordered(splits), notes)
    if schema.ANNOTATED_BY_SEQUENCE in opts.configs:
        sizes = {s: int(np.sum(seq[lab] == s)) for s in sequences}
        assign = assign_by_sequence(sizes, opts.ratios, opts.seed)
        if assign is None:
            why = (
                f"needs labelled frames in at least 3 sequences, found "
                f"{sum(1 for v in sizes.values() if v)}"
            )
            if opts.explicit_configs:
                raise EmptySplitError(f"annotated_by_sequence: {why}")
            omitted[schema.ANNOTATED_BY_SEQUENCE] = why
        else:
            groups, splits, notes = {}, {}, []
            for k, name in enumerate(schema.SPLITS):
                members = [s for s, a in assign.items() if a == k]
                sel = lab[np.isin(seq[lab], members)]
                notes.append(f"annotated_by_sequence: {name} = {', '.join(sorted(members))}")
                if name != schema.TEST:
                    groups[name] = sel
                    splits[name] = [name]
                else:
                    # whole sequences cannot be balanced by lux: empty lux splits are omitted
                    _lux_groups(
                        schema.ANNOTATED_BY_SEQUENCE, sel, illum, lux, "omit", groups, splits, notes
                    )
            plans[schema.ANNOTATED_BY_SEQUENCE] = _ConfigPlan(groups, _ordered(splits), notes)
    return {c: plans[c] for c in schema.CONFIGS if c in plans}, omitted


def _ordered(splits: dict[str, list[str]]) -> dict[str, list[str]]:
    order = [*schema.SPLITS, *schema.TEST_GROUPS.values()]
    return {s: splits[s] for s in order if s in splits}


def _min_frames(ratios: Sequence[float]) -> int:
    n = 3
    while min(_counts(n, ratios)) == 0:
        n += 1
    return n


# -- accounting ------------------------------------------------------------------------------


def _accounting(plans: Sequence[_Plan], reports: Sequence[Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for plan in plans:
        name = plan.spec.name
        mine = [r for r in reports if r.sequence == name]
        total = FrameReport(name)
        for r in mine:
            total = total.merge(r.frames)
        total.check()
        matched = {m for r in mine for m in r.matched}
        from tomd_datasets.sources.released import parse_timestamp

        unreadable, unmatched = [], []
        for f in plan.annotations:
            if str(f) in matched:
                continue
            try:
                parse_timestamp(f.stem)
            except TomdError:
                unreadable.append(f.name)
            else:
                unmatched.append(f.name)
        entry = total.to_dict()
        entry["rows"] = sum(r.rows for r in mine)
        entry["annotations"] = {
            "read": len(plan.annotations),
            "matched": len(matched),
            "unmatched": unmatched,
            "unreadable": unreadable,
        }
        out[name] = entry
    return out


# -- the whole conversion --------------------------------------------------------------------


def _bar(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc=desc, disable=not enabled or None)


def convert(
    sources: Sequence[str | Path],
    out: str | Path = "tomd",
    options: ConvertOptions | None = None,
) -> ConvertResult:
    """Convert recordings into a Hub-ready dataset repository at ``out``.

    Args:
        sources: bags, MCAP files, ROS2 bag folders, released sequence folders,
            or folders holding them (as for ``tomd inspect``).
        out: the repository folder (default ``./tomd``, so that
            ``datasets.load_dataset("tomd")`` loads it from the same directory).
        options: see :class:`ConvertOptions`.

    Returns:
        The folder and its ``tomd_info.json`` content.

    Raises:
        SourceError: a source is missing or damaged.
        CalibrationError: a calibration is invalid or not for the images' size.
        NoAnnotationsError: the annotated configs were asked for and no frame
            has an annotation.
        EmptySplitError: a split would be empty.
        OutputExistsError: ``out`` holds something else.
    """
    with _returning_memory_pool():
        return _convert(sources, Path(out), (options or ConvertOptions()).validated())


#: Arrow's own jemalloc setting (``dirty_decay_ms``), restored after a conversion.
_JEMALLOC_DEFAULT_DECAY_MS = 1000


@contextlib.contextmanager
def _returning_memory_pool() -> Iterator[None]:
    """Arrow allocations go to a pool that gives freed memory back at once.

    Arrow's default mimalloc pool keeps freed pages, and glibc's malloc raises
    its mmap threshold after the first large free, after which 8 MiB row copies
    come from a heap that fragments: either way a bag 4x as long left the
    process 20-35 MiB larger (``benchmarks/bench_convert_memory.py``). jemalloc
    with a dirty-page decay of 0 ms returns each freed buffer to the system;
    where Arrow was built without jemalloc, the system allocator is used.
    """
    import pyarrow as pa

    previous = pa.default_memory_pool()
    try:
        pool = pa.jemalloc_memory_pool()
    except NotImplementedError:  # pyarrow built without jemalloc
        pa.set_memory_pool(pa.system_memory_pool())
        jemalloc = False
    else:
        pa.jemalloc_set_decay_ms(0)
        pa.set_memory_pool(pool)
        jemalloc = True
    try:
        yield
    finally:
        pa.set_memory_pool(previous)
        if jemalloc:
            pa.jemalloc_set_decay_ms(_JEMALLOC_DEFAULT_DECAY_MS)


def _convert(sources: Sequence[str | Path], out: Path, opts: ConvertOptions) -> ConvertResult:
    from tomd_datasets import __version__
    from tomd_datasets.dataset._card import render_card
    from tomd_datasets.dataset.builder import ShardReport

    plans = _plan(sources, opts)
    wants_labels = any(c in opts.configs for c in (schema.ANNOTATED, schema.ANNOTATED_BY_SEQUENCE))
    if wants_labels and not any(p.annotations for p in plans):
        where = ", ".join(p.spec.name for p in plans)
        raise NoAnnotationsError(
            f"no annotation files for {where}: the annotated configs need masks "
            f"(looked in {opts.annotations or 'annotations/<sequence>/ beside the sources'}); "
            "pass --annotations DIR, or --configs sequences to convert without labels"
        )
    fp = _fingerprint(plans, opts)
    if _check_out(out, fp, opts):
        info = _read_info(out)
        assert info is not None
        return ConvertResult(out, info, up_to_date=True)
    work_root = out / schema.WORK_DIR
    work = work_root / fp[:16]
    if work_root.is_dir():
        for other in work_root.iterdir():
            if other != work:
                shutil.rmtree(other, ignore_errors=True)
    work.mkdir(parents=True, exist_ok=True)

    files, shards = _run_frames(plans, opts, work)
    reports = [
        ShardReport.from_dict(
            json.loads((work / "reports" / f"shard-{s.index:05d}.json").read_text("utf-8"))
        )
        for s in shards
    ]
    store = _FrameStore(files, shards, reports, REMAP_BYTES)
    table = store.table()
    accounting = _accounting(plans, reports)
    sequences = [p.spec.name for p in plans]
    cplans, omitted = _plan_configs(table, opts, sequences)

    staging = work / "staging"
    shutil.rmtree(staging, ignore_errors=True)
    row_bytes = _row_bytes(table)
    del table
    total_rows = sum(len(r) for c in cplans.values() for r in c.groups.values())
    written: list[_Written] = []
    bar = _bar(total_rows, "write parquet", opts.progress)
    try:
        for cfg, cp in cplans.items():
            for group, rows in cp.groups.items():
                if len(rows):
                    written += _write_group(store, rows, row_bytes, cfg, group, staging, bar.update)
    finally:
        bar.close()
        store.release()

    info = _info(plans, opts, fp, accounting, cplans, omitted, written, __version__)
    card = render_card(info)
    _publish(out, staging, info, card, work_root if not opts.keep_work else None)
    return ConvertResult(out, info)


def _frame_index(table: pa.Table, shards: Sequence[Any], reports: Sequence[Any]) -> pa.Array:
    """Window-local ``frame_index`` → index in the sequence (earlier windows' sweeps added)."""
    import bisect

    import pyarrow as pa

    seq = table[schema.SEQUENCE].to_pylist()
    ts = np.asarray(table[schema.TIMESTAMP].to_numpy(), np.int64)
    local = np.asarray(table[schema.FRAME_INDEX].to_numpy(), np.int64)
    read = {r.shard: r.frames.read for r in reports}
    per_seq: dict[str, tuple[list[int], list[int]]] = {}
    for name in dict.fromkeys(s.sequence for s in shards):
        mine = [s for s in shards if s.sequence == name]
        starts = [int(s.start_ns) for s in mine[1:]]
        offsets = np.cumsum([0] + [read[s.index] for s in mine[:-1]]).tolist()
        per_seq[name] = (starts, offsets)
    out = np.empty_like(local)
    for i, (name, t) in enumerate(zip(seq, ts.tolist(), strict=True)):
        starts, offsets = per_seq[name]
        out[i] = local[i] + offsets[bisect.bisect_right(starts, t)]
    return pa.array(out.astype(np.int32))


def _info(
    plans: Sequence[_Plan],
    opts: ConvertOptions,
    fp: str,
    accounting: dict[str, Any],
    cplans: dict[str, _ConfigPlan],
    omitted: dict[str, str],
    written: Sequence[_Written],
    version: str,
) -> dict[str, Any]:
    configs: dict[str, Any] = {}
    for cfg, cp in cplans.items():
        mine = [w for w in written if w.config == cfg]
        splits = {}
        for split, groups in cp.splits.items():
            ws = [w for w in mine if w.group in groups]
            splits[split] = {
                "groups": groups,
                "num_examples": sum(w.rows for w in ws),
                "num_bytes": sum(w.num_bytes for w in ws),
            }
        configs[cfg] = {
            "splits": splits,
            "download_size": sum(w.bytes for w in mine),
            "dataset_size": sum(w.num_bytes for w in mine),
            "notes": cp.notes,
        }
    return {
        "format_version": schema.FORMAT_VERSION,
        "requires": schema.REQUIRES,
        "writer": f"tomd-datasets {version}",
        "fingerprint": fp,
        "settings": _settings(opts),
        "sources": [
            {
                "sequence": p.spec.name,
                "kind": p.spec.kind,
                "files": [q.name for q in p.spec.paths],
                "calibration": p.calib_from
                if p.calib_from.startswith("default")
                else Path(p.calib_from.split(" (")[0]).name
                + p.calib_from[len(p.calib_from.split(" (")[0]) :],
                "image_size": list(p.image_size),
                "annotations": Path(p.annotations_from).name if p.annotations_from else None,
            }
            for p in plans
        ],
        "accounting": accounting,
        "configs": configs,
        "default_config": schema.ANNOTATED if schema.ANNOTATED in configs else next(iter(configs)),
        "omitted": omitted,
        "files": {
            w.path: {
                "sha256": w.sha256,
                "bytes": w.bytes,
                "rows": w.rows,
                "config": w.config,
                "group": w.group,
            }
            for w in written
        },
    }


def _publish(
    out: Path, staging: Path, info: dict[str, Any], card: str, work_root: Path | None
) -> None:
    """Move staged data into ``out``, then the info, then the card (last: it makes the repo).

    The card is first replaced by :data:`~.schema.INCOMPLETE_CARD`: with no card
    at all, ``datasets`` would infer splits from ``data/``'s file names (every
    config's ``train-*`` as one split); with the stand-in, ``load_dataset`` fails
    cleanly until the real card lands, and a rerun knows to redo the publish.
    """
    out.mkdir(parents=True, exist_ok=True)
    trash = out / schema.WORK_DIR / "trash"
    shutil.rmtree(trash, ignore_errors=True)
    atomic_write_text(out / schema.CARD_FILE, schema.INCOMPLETE_CARD)
    data = out / schema.DATA_DIR
    if data.exists():
        trash.mkdir(parents=True, exist_ok=True)
        os.replace(data, trash / schema.DATA_DIR)
    staged = staging / schema.DATA_DIR
    if staged.exists():
        os.replace(staged, data)
    atomic_write_text(out / schema.INFO_FILE, json.dumps(info, indent=1, sort_keys=False) + "\n")
    atomic_write_text(out / schema.CARD_FILE, card)
    shutil.rmtree(trash, ignore_errors=True)
    if work_root is not None:
        shutil.rmtree(work_root, ignore_errors=True)
