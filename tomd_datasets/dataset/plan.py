"""``tomd convert``, step 1: the plan (one process, cheap).

The plan fixes everything a shard needs before any frame is built: the
sources, their calibration (checked against the first left image), their
annotation files, the time windows (with each window's first LiDAR index) and
the split of every labelled frame. Splits are decided here, from the
annotation keys alone (seeded), by one rule whatever engine runs the shards:

- ``annotated``: a seeded permutation of the sorted (sequence, annotation
  stamp) keys, cut 8:1:1 (largest-remainder rounding); or, with a split file
  (``--splits FILE``, :func:`read_split_file`), by time ranges of each
  sequence, e.g. places along the route for a split without leaks;
- ``annotated_by_sequence``: whole sequences, sized by their annotation
  keys, as close to the ratios as whole sequences allow.

A labelled frame that later fails to assemble is a counted drop of its shard;
its split is one row smaller. The plan is written as ``plan.json`` in the
work folder: ``tomd convert --publish DIR`` needs nothing else.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import EmptySplitError, NoAnnotationsError
from tomd_datasets.dataset._info import SourceEntry
from tomd_datasets.dataset._reports import PLAN_FILE, PlanRecord, PlanShard, PlanSource
from tomd_datasets.dataset._splits import (
    SKIP,
    SPLIT_NAMES,
    assign_by_sequence,
    assign_from_ranges,
    assign_random,
    min_frames,
    read_split_file,
)
from tomd_datasets.errors import CalibrationError, ConfigError, DatasetError, DecodeError
from tomd_datasets.frames import FrameTolerances
from tomd_datasets.rig import Calibration, default_calibration, load_calibration
from tomd_datasets.sources.base import SourceSpec
from tomd_datasets.sources.records import BAD_ROWS, BadRows
from tomd_datasets.sources.topicmap import TopicMap

if TYPE_CHECKING:
    from tomd_datasets.dataset.builder import ShardSpec

__all__ = [
    "PLAN_FILE",
    "SPLIT_NAMES",
    "ConvertOptions",
    "ConvertPlan",
    "SourcePlan",
    "assign_by_sequence",
    "assign_from_ranges",
    "assign_random",
    "find_annotations",
    "find_calibration",
    "fit_calibration",
    "make_plan",
    "min_frames",
    "read_split_file",
]

_SEC = 1_000_000_000
_ANNOTATION_EXT = {".png", ".bmp", ".tif", ".tiff"}
EmptyPolicy = Literal["error", "omit"]
Engine = Literal["local", "ray"]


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
        splits: a split file (CSV ``sequence,start_ns,end_ns,split``, see
            :func:`read_split_file`) that assigns the labelled frames of
            ``annotated`` by time range instead of the seeded ratios.
        completion: IP_Basic variant for D_d: ``fast`` (default) or ``multiscale``.
        window_s: length of a shard's time window in seconds (default 30);
            the files are cut per window, so it is part of the output's identity.
        num_proc: local worker processes (``engine="local"``).
        engine: ``local`` processes (default) or ``ray`` tasks.
        address: the Ray cluster to join (``ray start --head`` prints it);
            ``None`` starts a private local one.
        shard: ``(I, N)``: run only shards ``I, I+N, I+2N, ...`` and do not
            publish (``tomd convert --shard I/N``; ``--publish DIR`` finishes).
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
        keep_work: keep the work folder ``DIR/.tomd-work`` afterwards.
        license: the card's licence field (Hub licence id).
        pass_through: store images that arrive encoded as their own bytes.
        bad_rows: ``error`` (default): an unreadable CSV row refuses its sequence;
            ``skip``: it is left out, and so is a bag's message that fails to
            decode (counted by reason and file in ``tomd_info.json``; a frame that
            loses a stream it needs is dropped with that stream's reason).
        progress: show progress bars.
    """

    configs: tuple[str, ...] = schema.CONFIGS
    explicit_configs: bool = False
    seed: int = 0
    ratios: tuple[float, float, float] = (8.0, 1.0, 1.0)
    splits: Path | None = None
    completion: Literal["fast", "multiscale"] = "fast"
    window_s: float = 30.0
    num_proc: int = 1
    engine: Engine = "local"
    address: str | None = None
    shard: tuple[int, int] | None = None
    annotations: Path | None = None
    calibration: Path | None = None
    scale_calibration: bool = False
    tolerances: FrameTolerances = field(default_factory=FrameTolerances)
    topic_map: TopicMap | None = None
    empty_splits: EmptyPolicy = "error"
    overwrite: bool = False
    keep_work: bool = False
    license: str = "unknown"
    pass_through: bool = True
    bad_rows: BadRows = "error"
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
        if self.engine not in ("local", "ray"):
            raise ConfigError(f"engine must be local or ray, not {self.engine!r}")
        if self.shard is not None:
            i, n = self.shard
            if not (n >= 1 and 0 <= i < n):
                raise ConfigError(f"--shard I/N needs 0 <= I < N, got {i}/{n}")
        if self.empty_splits not in ("error", "omit"):
            raise ConfigError(f"empty_splits must be error or omit, not {self.empty_splits!r}")
        if self.bad_rows not in BAD_ROWS:
            raise ConfigError(f"bad_rows must be error or skip, not {self.bad_rows!r}")
        self.tolerances.validated()
        return self


# -- sources ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SourcePlan:
    """One sequence as planned: where its calibration and annotations come from."""

    spec: SourceSpec
    calib: Calibration
    calib_from: str
    image_size: tuple[int, int]
    annotations: tuple[Path, ...]
    annotations_from: str | None
    lidar_stamps: tuple[int, ...]
    span: tuple[int, int]


def find_calibration(spec: SourceSpec, calibration: Path | None = None) -> tuple[Calibration, str]:
    """A source's calibration and where it came from, as ``tomd convert`` finds it.

    ``calibration`` (``--calib``) wins; else a released folder's
    ``calibration.txt``, a ``calibration.txt`` in a ROS2 bag folder or beside or
    above a bag; else the published rig.

    Raises:
        CalibrationError: the file found does not parse or is not a valid rig.
    """
    if calibration is not None:
        return load_calibration(calibration), str(calibration)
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


def fit_calibration(
    calib: Calibration, calib_from: str, image_size: tuple[int, int], *, scale: bool, where: Path
) -> tuple[Calibration, str]:
    """``calib`` for images of ``image_size``: as it is, or rescaled when ``scale``.

    Raises:
        CalibrationError: the sizes differ and ``scale`` is off (naming ``where``).
    """
    w, h = image_size
    if calib.image_size == (w, h):
        return calib, calib_from
    if not scale:
        raise CalibrationError(
            f"{where}: images are {w}x{h} but the calibration ({calib_from}) "
            f"is for {calib.image_size[0]}x{calib.image_size[1]}; pass --calib with the "
            "right file, or --scale-calib to rescale K to the images"
        )
    return calib.scaled(w, h), calib_from + f" (scaled to {w}x{h})"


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


def find_annotations(spec: SourceSpec, folder: Path | None = None) -> tuple[list[Path], str | None]:
    """A source's annotation files and the folder they came from, as ``tomd convert`` finds them.

    ``folder`` (``--annotations``): its ``<sequence>/`` subfolder, else the
    folder itself (flat); default: ``annotations/<sequence>/`` beside or above
    the source. No annotations: ``([], None)``.

    Raises:
        NoAnnotationsError: ``folder`` is given but does not exist.
    """
    return _find_annotations(spec, ConvertOptions(annotations=folder))


def _scan(
    spec: SourceSpec, topic_map: TopicMap | None, bad_rows: BadRows = "error"
) -> tuple[tuple[int, int], tuple[int, ...], tuple[int, int]]:
    """(image size of the first left image, every LiDAR stamp, the time span).

    The LiDAR stamps give each window its first ``frame_index``. A released
    folder lists them from file names; a bag is read for them (message
    headers only, no cloud is decoded).
    """
    from tomd_datasets.sources.base import open_source
    from tomd_datasets.sources.records import Stream

    size: tuple[int, int] | None = None
    with open_source(spec, topic_map, bad_rows=bad_rows) as src:
        src.check_required()
        span = src.time_span()
        for sample in src.samples([Stream.LEFT]):
            img = sample.image()  # a sound 8-bit RGB PNG gives its size undecoded
            size = (img.width, img.height)
            break
        if size is None:
            raise DatasetError(f"{spec.paths[0]}: no left image to convert")
        stamps = tuple(s.timestamp_ns for s in src.samples([Stream.LIDAR]))
    return size, stamps, span


def _plan_source(spec: SourceSpec, opts: ConvertOptions) -> SourcePlan:
    calib, calib_from = find_calibration(spec, opts.calibration)
    (w, h), stamps, span = _scan(spec, opts.topic_map, opts.bad_rows)
    calib, calib_from = fit_calibration(
        calib, calib_from, (w, h), scale=opts.scale_calibration, where=spec.paths[0]
    )
    files, ann_from = _find_annotations(spec, opts)
    return SourcePlan(spec, calib, calib_from, (w, h), tuple(files), ann_from, stamps, span)


# -- the plan --------------------------------------------------------------------------------


@dataclass
class ConvertPlan:
    """Everything the shards and the publish step need, decided up front.

    Attributes:
        sources: the sequences, in command-line order.
        shards: the work, numbered in order.
        fingerprint: sha256 of inputs and settings; names the work folder.
        settings: the settings recorded in ``tomd_info.json``.
        by_sequence: sequence → split id for ``annotated_by_sequence``
            (``None`` when it cannot be built).
        omitted: config → why it is left out.
    """

    sources: list[SourcePlan]
    shards: list[ShardSpec]
    fingerprint: str
    settings: dict[str, Any]
    by_sequence: dict[str, int] | None
    omitted: dict[str, str]
    options: ConvertOptions

    def work_dir(self, out: Path) -> Path:
        return out / schema.WORK_DIR / self.fingerprint[:16]

    def to_publish(self) -> PlanRecord:
        """The part the publish step reads (``plan.json``)."""
        opts = self.options
        return PlanRecord(
            format_version=schema.FORMAT_VERSION,
            fingerprint=self.fingerprint,
            settings=self.settings,
            configs=tuple(opts.configs),
            explicit_configs=opts.explicit_configs,
            empty_splits=opts.empty_splits,
            by_sequence=self.by_sequence,
            omitted=self.omitted,
            sources=tuple(_planned_source(p) for p in self.sources),
            shards=tuple(PlanShard(s.index, s.sequence, s.window, s.frames) for s in self.shards),
        )


def _planned_source(p: SourcePlan) -> PlanSource:
    entry = SourceEntry(
        sequence=p.spec.name,
        kind=p.spec.kind,
        files=tuple(q.name for q in p.spec.paths),
        calibration=_calibration_label(p.calib_from),
        image_size=p.image_size,
        annotations=Path(p.annotations_from).name if p.annotations_from else None,
    )
    return PlanSource(entry, tuple(str(f) for f in p.annotations))


def _calibration_label(calib_from: str) -> str:
    """The calibration's file name (not its full path), with any ``(scaled ...)`` note."""
    if calib_from.startswith("default"):
        return calib_from
    path, sep, rest = calib_from.partition(" (")
    return Path(path).name + (sep + rest if sep else "")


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


def _settings(opts: ConvertOptions) -> dict[str, Any]:
    from tomd_datasets.dataset.builder import PNG_SETTINGS

    tol = asdict(opts.tolerances)
    tol["require"] = sorted(str(s) for s in opts.tolerances.require)
    out = {
        "configs": list(opts.configs),
        "seed": opts.seed,
        "ratios": list(opts.ratios),
        "splits": _split_file_id(opts.splits),
        "completion": f"IP_Basic fill_in_{opts.completion}",
        "max_depth_m": 100.0,
        "window_s": opts.window_s,
        "tolerances": tol,
        "empty_splits": opts.empty_splits,
        "png": {k: v.to_dict() for k, v in PNG_SETTINGS.items()},
        "pass_through": opts.pass_through,
        "license": opts.license,
        "depth_encoding": f"uint16 PNG, metres x {schema.DEPTH_SCALE:g}, 0 = no depth",
        "projection": "paper: round(K p'/z') - (1, 1), nearest point kept",
    }
    if opts.bad_rows != "error":  # recorded where it is not the default: older files unchanged
        out["bad_rows"] = opts.bad_rows
    return out


def _split_file_id(path: Path | None) -> str | None:
    """``NAME sha256:HEX`` of a split file (its content decides the splits), or ``None``."""
    if path is None:
        return None
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the split file ({err.strerror})") from err
    return f"{path.name} sha256:{digest}"


def _fingerprint(plans: Sequence[SourcePlan], opts: ConvertOptions) -> str:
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


def _annotation_keys(plans: Sequence[SourcePlan]) -> list[tuple[str, int, str]]:
    """(sequence, stamp, path) of every annotation file whose name is a timestamp, sorted."""
    from tomd_datasets.timestamps import parse_timestamp

    keys = []
    for p in plans:
        for f in p.annotations:
            try:
                keys.append((p.spec.name, parse_timestamp(f.stem), str(f)))
            except DecodeError:
                continue  # reported as unreadable by the accounting
    return sorted(keys)


def _discover(sources: Sequence[str | Path], opts: ConvertOptions) -> list[SourceSpec]:
    """The sources, each with a name of its own and a folder of its own."""
    from tomd_datasets.sources.base import check_unique_names, discover_sources

    specs = discover_sources(sources, opts.topic_map)
    check_unique_names(specs)
    folders: dict[str, str] = {}
    for spec in specs:
        other = folders.setdefault(schema.split_name(spec.name), spec.name)
        if other != spec.name:
            raise ConfigError(
                f"{spec.paths[0]}: sequences {other!r} and {spec.name!r} would share the folder "
                f"{schema.sequence_dir(spec.name)}/; rename one of them"
            )
    return specs


def _split_ids(
    keys: list[tuple[str, int, str]], plans: Sequence[SourcePlan], opts: ConvertOptions
) -> list[int]:
    """The split id (0/1/2, :data:`SKIP`) of every annotation key, by the file or the ratios."""
    wants_labels = any(c in opts.configs for c in (schema.ANNOTATED, schema.ANNOTATED_BY_SEQUENCE))
    if wants_labels and not keys:
        where = ", ".join(p.spec.name for p in plans)
        raise NoAnnotationsError(
            f"no annotation files for {where}: the annotated configs need masks "
            f"(looked in {opts.annotations or 'annotations/<sequence>/ beside the sources'}); "
            "pass --annotations DIR, or --configs sequences to convert without labels"
        )
    if opts.splits is not None:
        ids = assign_from_ranges(keys, read_split_file(opts.splits), opts.splits)
        return [int(k) for k in ids.tolist()]
    if schema.ANNOTATED in opts.configs and len(keys) < min_frames(opts.ratios):
        raise EmptySplitError(
            f"annotated: {len(keys)} annotation files leave a split empty at "
            f"{':'.join(f'{r:g}' for r in opts.ratios)}; need at least "
            f"{min_frames(opts.ratios)} labelled frames"
        )
    return [int(k) for k in assign_random(len(keys), opts.ratios, opts.seed).tolist()]


def _by_sequence(
    plans: Sequence[SourcePlan], labels: dict[str, list[tuple[str, int]]], opts: ConvertOptions
) -> tuple[dict[str, int] | None, dict[str, str]]:
    """``annotated_by_sequence``'s sequence → split id, or why the config is omitted."""
    if schema.ANNOTATED_BY_SEQUENCE not in opts.configs:
        return None, {}
    sizes = {p.spec.name: len(labels.get(p.spec.name, [])) for p in plans}
    by_sequence = assign_by_sequence(sizes, opts.ratios, opts.seed)
    if by_sequence is not None:
        return by_sequence, {}
    found = sum(1 for v in sizes.values() if v)
    why = f"needs labelled frames in at least 3 sequences, found {found}"
    if opts.explicit_configs:
        raise EmptySplitError(f"annotated_by_sequence: {why}")
    return None, {schema.ANNOTATED_BY_SEQUENCE: why}


def _shards(
    plans: Sequence[SourcePlan],
    opts: ConvertOptions,
    labels: dict[str, list[tuple[str, int]]],
    skipped: set[str],
) -> list[ShardSpec]:
    """Every source's windows as shards, numbered across the sources in order."""
    from tomd_datasets.dataset.builder import FrameSettings, plan_shards

    keep: Literal["all", "annotated"] = "all" if schema.SEQUENCES in opts.configs else "annotated"
    shards: list[ShardSpec] = []
    for p in plans:
        settings = FrameSettings(
            calibration=p.calib.to_dict(),
            completion=opts.completion,
            annotations=tuple(str(f) for f in p.annotations if str(f) not in skipped),
            keep=keep,
            right=schema.SEQUENCES in opts.configs,
            pass_through=opts.pass_through,
            tolerances=opts.tolerances,
            bad_rows=opts.bad_rows,
        )
        shards += plan_shards(
            p.spec,
            p.span,
            int(opts.window_s * _SEC),
            settings,
            first_shard=len(shards),
            topic_map=opts.topic_map,
            lidar_stamps=p.lidar_stamps,
            labels=tuple(labels.get(p.spec.name, [])),
        )
    return shards


def make_plan(sources: Sequence[str | Path], opts: ConvertOptions) -> ConvertPlan:
    """Step 1 of ``tomd convert``: sources, calibration, annotations, windows, splits.

    Raises:
        SourceError: a source is missing or damaged.
        CalibrationError: a calibration is invalid or not for the images' size.
        NoAnnotationsError: the annotated configs were asked for and no
            annotation file was found.
        EmptySplitError: too few annotation keys for every random split.
    """
    from tqdm import tqdm

    specs = _discover(sources, opts)
    # a bag is read once for its LiDAR stamps: show it on long recordings
    plans = [
        _plan_source(spec, opts)
        for spec in tqdm(specs, desc="plan", unit="sequence", disable=not opts.progress or None)
    ]
    keys = _annotation_keys(plans)
    labels: dict[str, list[tuple[str, int]]] = {}
    skipped: set[str] = set()
    for (seq, _, path), k in zip(keys, _split_ids(keys, plans, opts), strict=True):
        if k == SKIP:
            skipped.add(path)  # the split file leaves it out: its frame is unlabelled
        else:
            labels.setdefault(seq, []).append((path, k))
    by_sequence, omitted = _by_sequence(plans, labels, opts)
    return ConvertPlan(
        plans,
        _shards(plans, opts, labels, skipped),
        _fingerprint(plans, opts),
        _settings(opts),
        by_sequence,
        omitted,
        opts,
    )
