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
import itertools
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import EmptySplitError, NoAnnotationsError
from tomd_datasets.errors import CalibrationError, ConfigError, DatasetError, DecodeError
from tomd_datasets.frames import FrameTolerances
from tomd_datasets.rig import Calibration, default_calibration, load_calibration
from tomd_datasets.sources.base import SourceSpec
from tomd_datasets.sources.topicmap import TopicMap

__all__ = [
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
    "read_split_file",
]

_SEC = 1_000_000_000
_ANNOTATION_EXT = {".png", ".bmp", ".tif", ".tiff"}
EmptyPolicy = Literal["error", "omit"]
Engine = Literal["local", "ray"]
#: File of the plan inside the work folder.
PLAN_FILE = "plan.json"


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
        self.tolerances.validated()
        return self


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


#: Split names of a split file, by split id; ``skip`` leaves a frame out.
SPLIT_NAMES: tuple[str, ...] = ("train", "validation", "test", "skip")
_SKIP = 3


def read_split_file(path: Path) -> list[tuple[str, int, int, int]]:
    """``(sequence, start_ns, end_ns, split id)`` ranges of a split file.

    The file is CSV with the header ``sequence,start_ns,end_ns,split``: a
    labelled frame of ``sequence`` whose annotation stamp ``t`` has
    ``start_ns <= t < end_ns`` goes to ``split`` (``train``, ``validation``,
    ``test``, or ``skip`` to leave it out). Raises :class:`ConfigError` naming
    the file and line on a malformed row or overlapping ranges.
    """
    import csv

    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the split file ({err.strerror})") from err
    rows = list(csv.reader(text.splitlines()))
    want = ["sequence", "start_ns", "end_ns", "split"]
    if not rows or [c.strip() for c in rows[0]] != want:
        raise ConfigError(f"{path}: a split file starts with the header {','.join(want)}")
    out: list[tuple[str, int, int, int]] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        try:
            seq, a, b, name = (c.strip() for c in row)
            start, end = int(a), int(b)
        except ValueError:
            raise ConfigError(
                f"{path}:{line}: expected sequence,start_ns,end_ns,split (integers in ns), "
                f"got {','.join(row)!r}"
            ) from None
        if name not in SPLIT_NAMES:
            choices = ", ".join(SPLIT_NAMES)
            raise ConfigError(f"{path}:{line}: split {name!r} is not one of {choices}")
        if end <= start:
            raise ConfigError(f"{path}:{line}: end_ns {end} is not after start_ns {start}")
        out.append((seq, start, end, SPLIT_NAMES.index(name)))
    ordered = sorted(out)
    for (s1, _, e1, _), (s2, b2, _, _) in itertools.pairwise(ordered):
        if s1 == s2 and b2 < e1:
            raise ConfigError(f"{path}: ranges of sequence {s1!r} overlap at {b2} ns")
    return out


def assign_from_ranges(
    keys: Sequence[tuple[str, int, str]], ranges: Sequence[tuple[str, int, int, int]], where: Path
) -> npt.NDArray[np.int8]:
    """Split ids (0/1/2, 3 = skip) of ``(sequence, stamp, path)`` keys from time ranges.

    Raises :class:`EmptySplitError` when a labelled frame falls in no range
    (named, with the count), or when train, validation or test gets no frame.
    """
    by_seq: dict[str, list[tuple[int, int, int]]] = {}
    for seq, a, b, k in ranges:
        by_seq.setdefault(seq, []).append((a, b, k))
    out = np.full(len(keys), -1, np.int8)
    for i, (seq, stamp, _) in enumerate(keys):
        for a, b, k in by_seq.get(seq, ()):
            if a <= stamp < b:
                out[i] = k
                break
    missing = np.flatnonzero(out < 0)
    if missing.size:
        seq, stamp, path = keys[int(missing[0])]
        raise EmptySplitError(
            f"{where}: {missing.size} labelled frames fall in no range, the first {path} "
            f"({seq} at {stamp} ns); cover them, or give them the split 'skip'"
        )
    for k in range(3):
        if not (out == k).any():
            raise EmptySplitError(f"{where}: no labelled frame falls in a {SPLIT_NAMES[k]} range")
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


def min_frames(ratios: Sequence[float]) -> int:
    """Fewest labelled frames that leave no random split empty."""
    n = 3
    while min(_counts(n, ratios)) == 0:
        n += 1
    return n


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
    spec: SourceSpec, topic_map: TopicMap | None
) -> tuple[tuple[int, int], tuple[int, ...], tuple[int, int]]:
    """(image size of the first left image, every LiDAR stamp, the time span).

    The LiDAR stamps give each window its first ``frame_index``. A released
    folder lists them from file names; a bag is read for them (message
    headers only, no cloud is decoded).
    """
    from tomd_datasets.sources.base import open_source
    from tomd_datasets.sources.records import Stream

    size: tuple[int, int] | None = None
    with open_source(spec, topic_map) as src:
        src.check_required()
        span = src.time_span()
        for sample in src.samples([Stream.LEFT]):
            img = sample.value()
            size = (int(img.shape[1]), int(img.shape[0]))
            break
        if size is None:
            raise DatasetError(f"{spec.paths[0]}: no left image to convert")
        stamps = tuple(s.timestamp_ns for s in src.samples([Stream.LIDAR]))
    return size, stamps, span


def _plan_source(spec: SourceSpec, opts: ConvertOptions) -> SourcePlan:
    calib, calib_from = find_calibration(spec, opts.calibration)
    (w, h), stamps, span = _scan(spec, opts.topic_map)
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
        shards: the work (``ShardSpec``), numbered in order.
        fingerprint: sha256 of inputs and settings; names the work folder.
        settings: the settings recorded in ``tomd_info.json``.
        by_sequence: sequence → split id for ``annotated_by_sequence``
            (``None`` when it cannot be built).
        omitted: config → why it is left out.
    """

    sources: list[SourcePlan]
    shards: list[Any]
    fingerprint: str
    settings: dict[str, Any]
    by_sequence: dict[str, int] | None
    omitted: dict[str, str]
    options: ConvertOptions

    def work_dir(self, out: Path) -> Path:
        return out / schema.WORK_DIR / self.fingerprint[:16]

    def to_publish(self) -> dict[str, Any]:
        """The JSON-ready part the publish step reads (``plan.json``)."""
        opts = self.options
        return {
            "format_version": schema.FORMAT_VERSION,
            "fingerprint": self.fingerprint,
            "settings": self.settings,
            "configs": list(opts.configs),
            "explicit_configs": opts.explicit_configs,
            "empty_splits": opts.empty_splits,
            "by_sequence": self.by_sequence,
            "omitted": self.omitted,
            "sources": [
                {
                    "sequence": p.spec.name,
                    "kind": p.spec.kind,
                    "files": [q.name for q in p.spec.paths],
                    "calibration": _calibration_label(p.calib_from),
                    "image_size": list(p.image_size),
                    "annotations": Path(p.annotations_from).name if p.annotations_from else None,
                    "annotation_files": [str(f) for f in p.annotations],
                }
                for p in self.sources
            ],
            "shards": [
                {
                    "index": s.index,
                    "sequence": s.sequence,
                    "window": s.window,
                    "frames": s.frames,
                }
                for s in self.shards
            ],
        }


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
    return {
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


def make_plan(sources: Sequence[str | Path], opts: ConvertOptions) -> ConvertPlan:
    """Step 1 of ``tomd convert``: sources, calibration, annotations, windows, splits.

    Raises:
        SourceError: a source is missing or damaged.
        CalibrationError: a calibration is invalid or not for the images' size.
        NoAnnotationsError: the annotated configs were asked for and no
            annotation file was found.
        EmptySplitError: too few annotation keys for every random split.
    """
    from tomd_datasets.dataset.builder import FrameSettings, plan_shards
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
    from tqdm import tqdm

    # a bag is read once for its LiDAR stamps: show it on long recordings
    plans = [
        _plan_source(spec, opts)
        for spec in tqdm(specs, desc="plan", unit="sequence", disable=not opts.progress or None)
    ]
    wants_labels = any(c in opts.configs for c in (schema.ANNOTATED, schema.ANNOTATED_BY_SEQUENCE))
    keys = _annotation_keys(plans)
    if wants_labels and not keys:
        where = ", ".join(p.spec.name for p in plans)
        raise NoAnnotationsError(
            f"no annotation files for {where}: the annotated configs need masks "
            f"(looked in {opts.annotations or 'annotations/<sequence>/ beside the sources'}); "
            "pass --annotations DIR, or --configs sequences to convert without labels"
        )
    if opts.splits is not None:
        split_of = assign_from_ranges(keys, read_split_file(opts.splits), opts.splits)
    else:
        if schema.ANNOTATED in opts.configs and len(keys) < min_frames(opts.ratios):
            raise EmptySplitError(
                f"annotated: {len(keys)} annotation files leave a split empty at "
                f"{':'.join(f'{r:g}' for r in opts.ratios)}; need at least "
                f"{min_frames(opts.ratios)} labelled frames"
            )
        split_of = assign_random(len(keys), opts.ratios, opts.seed)
    labels: dict[str, list[tuple[str, int]]] = {}
    skipped: set[str] = set()
    for (seq, _, path), k in zip(keys, split_of.tolist(), strict=True):
        if k == _SKIP:
            skipped.add(path)  # the split file leaves it out: its frame is unlabelled
        else:
            labels.setdefault(seq, []).append((path, int(k)))
    omitted: dict[str, str] = {}
    by_sequence: dict[str, int] | None = None
    if schema.ANNOTATED_BY_SEQUENCE in opts.configs:
        sizes = {p.spec.name: len(labels.get(p.spec.name, [])) for p in plans}
        by_sequence = assign_by_sequence(sizes, opts.ratios, opts.seed)
        if by_sequence is None:
            why = (
                f"needs labelled frames in at least 3 sequences, found "
                f"{sum(1 for v in sizes.values() if v)}"
            )
            if opts.explicit_configs:
                raise EmptySplitError(f"annotated_by_sequence: {why}")
            omitted[schema.ANNOTATED_BY_SEQUENCE] = why
    keep: Literal["all", "annotated"] = "all" if schema.SEQUENCES in opts.configs else "annotated"
    shards: list[Any] = []
    for p in plans:
        settings = FrameSettings(
            calibration=p.calib.to_dict(),
            completion=opts.completion,
            annotations=tuple(str(f) for f in p.annotations if str(f) not in skipped),
            keep=keep,
            right=schema.SEQUENCES in opts.configs,
            pass_through=opts.pass_through,
            tolerances=opts.tolerances,
        )
        for s in plan_shards(
            p.spec,
            p.span,
            int(opts.window_s * _SEC),
            settings,
            first_shard=len(shards),
            topic_map=opts.topic_map,
            lidar_stamps=p.lidar_stamps,
            labels=tuple(labels.get(p.spec.name, [])),
        ):
            shards.append(s)
    return ConvertPlan(
        plans,
        shards,
        _fingerprint(plans, opts),
        _settings(opts),
        by_sequence,
        omitted,
        opts,
    )
