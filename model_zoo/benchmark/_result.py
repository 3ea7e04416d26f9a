"""The result file of ``tomd evaluate``: its typed shape, one reader, one writer.

Result file (``result_version`` 1)::

    {
      "format": "tomd-result", "result_version": 1,
      "metric": {"version": "1.0", "name": ..., "resolution": ..., ...},   # METRIC_DEFINITION
      "created": ISO time, "writer": "tomd-datasets 0.1.0",
      "dataset": {"repository", "format_version", "config", "split", "groups",
                  "data_sha256", "num_examples", "frames", "frames_sha256",
                  "resolution": [W, H]},
      "submission": {"kind": "model" | "predictions", "name", "fusion", "input1",
                     "input2", "inputs", "weights", "input_size", "parameters"},
      "overall": {"frames", "pixels", "confusion": {tp, fp, fn, tn},
                  "accuracy", "precision", "recall", "iou", "f1"},        # fractions
      "by_illumination": {"low" | "medium" | "high" | "unknown": same as overall},
      "speed": {"fps", "frames_timed", "seconds", "batch_size", "device", "threads",
                "definition"} | null,
      "frames": [{"sequence", "timestamp_ns", "lux", "illumination", "confusion"}],
      "ignored": [{"what", "count", "names", "reason"}]                   # only when any
    }

``ignored`` lists what a predictions folder held beyond the frames scored (and,
scored against an annotation folder, annotations that match no frame of the
recording): ``what`` is ``"predictions"`` or ``"annotations"``, ``names`` each
one's ``<sequence>/<timestamp_ns>``. Extra predictions give no one an advantage,
so they are counted and named, never scored; a result without them has no key.

``dataset.data_sha256`` is the sha256 of the split's Parquet files (their sha256
as listed in ``tomd_info.json``, sorted by path): the dataset *version* a result
was computed on, independent of where the repository lives.

A result stays a JSON object (:class:`Result`, a ``TypedDict``): the
leaderboard site copies result files as they are, and cards, figures and
pages read them as JSON; mypy checks every key used. :func:`parse_result` is
the one reader (format, result version and every field's type, naming the
file and the field); :func:`build_result` and :func:`write_result` the one
writer.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Final, NotRequired, TypedDict

from tomd_datasets import __version__
from tomd_datasets._fields import Fields
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.illumination import ILLUMINATION_LEVELS, UNKNOWN_LEVEL

from ._errors import ResultFormatError, SubmissionError
from .metrics import METRIC_DEFINITION, METRIC_NAMES, METRIC_VERSION, Confusion

__all__ = [
    "LEVELS",
    "RESULT_FORMAT",
    "RESULT_VERSION",
    "ConfusionJSON",
    "DatasetIdentity",
    "DatasetJSON",
    "FrameJSON",
    "IgnoredJSON",
    "LevelJSON",
    "Result",
    "SpeedJSON",
    "SubmissionJSON",
    "build_result",
    "confusion_json",
    "dataset_identity",
    "parse_result",
    "read_result",
    "write_result",
]

RESULT_FORMAT: Final = "tomd-result"
#: Bumped when the result file's layout changes (the metric has its own version).
RESULT_VERSION: Final = 1
#: Illumination levels of a result, in table order; ``unknown``: frames without lux.
LEVELS: Final = (*ILLUMINATION_LEVELS, UNKNOWN_LEVEL)


class ConfusionJSON(TypedDict):
    tp: int
    fp: int
    fn: int
    tn: int


class LevelJSON(TypedDict):
    """The pooled figures of some frames (fractions; null where a denominator is 0)."""

    frames: int
    pixels: int
    confusion: ConfusionJSON
    accuracy: float | None
    precision: float | None
    recall: float | None
    iou: float | None
    f1: float | None


class DatasetIdentity(TypedDict):
    """Which dataset version and split a result is computed on (:func:`dataset_identity`)."""

    repository: str
    format_version: str | None
    config: str
    split: str
    groups: list[str]
    data_sha256: str
    num_examples: int | None


class DatasetJSON(DatasetIdentity):
    """The identity, plus the frames scored and the resolution scored at."""

    frames: int
    frames_sha256: str
    resolution: list[int]


class SubmissionJSON(TypedDict):
    kind: str
    name: str
    fusion: str | None
    input1: str | None
    input2: str | None
    inputs: list[str] | None
    weights: str | None
    input_size: list[int] | None
    parameters: int | None
    path: NotRequired[str]


class SpeedJSON(TypedDict):
    fps: float
    frames_timed: int
    seconds: float
    batch_size: int
    device: str
    threads: int
    definition: str


class FrameJSON(TypedDict):
    sequence: str
    timestamp_ns: int
    lux: float | None
    illumination: str
    confusion: ConfusionJSON


class IgnoredJSON(TypedDict):
    """Files a submission held that were not scored: which kind, how many, their names, why."""

    what: str
    count: int
    names: list[str]
    reason: str


class Result(TypedDict):
    """A result file's object (see the module docstring)."""

    format: str
    result_version: int
    metric: dict[str, str]
    created: str
    writer: str
    dataset: DatasetJSON
    submission: SubmissionJSON
    overall: LevelJSON
    by_illumination: dict[str, LevelJSON]
    speed: SpeedJSON | None
    frames: list[FrameJSON]
    ignored: NotRequired[list[IgnoredJSON]]


# -- the writer -------------------------------------------------------------------------------


def dataset_identity(data: str | Path, config: str, split: str) -> DatasetIdentity:
    """Which dataset version and split a result is computed on.

    Raises:
        RepositoryNotFoundError: not a converted repository.
        FormatVersionError, RecordError: its ``tomd_info.json`` cannot be read.
        SubmissionError: the repository has no such config or split.
    """
    info = DatasetInfo.read(data)
    if config not in info.configs:
        raise SubmissionError(f"{data}: no config {config!r}; it has {sorted(info.configs)}")
    splits = info.configs[config].splits
    if split not in splits:
        raise SubmissionError(f"{data}: config {config!r} has no split {split!r}: {sorted(splits)}")
    entry = splits[split]
    files = sorted((p, f.sha256 if (f := info.files.get(p)) else "") for p in entry.files)
    digest = hashlib.sha256("".join(f"{p}\t{h}\n" for p, h in files).encode()).hexdigest()
    return DatasetIdentity(
        repository=str(data),
        format_version=info.format_version,
        config=config,
        split=split,
        groups=[split],
        data_sha256=digest,
        num_examples=entry.num_examples,
    )


def _number(x: float) -> float | None:
    return None if math.isnan(x) else x


def confusion_json(c: Confusion) -> ConfusionJSON:
    return ConfusionJSON(tp=c.tp, fp=c.fp, fn=c.fn, tn=c.tn)


def _level(c: Confusion, frames: int) -> LevelJSON:
    m = c.metrics()
    return LevelJSON(
        frames=frames,
        pixels=c.pixels,
        confusion=confusion_json(c),
        accuracy=_number(m["accuracy"]),
        precision=_number(m["precision"]),
        recall=_number(m["recall"]),
        iou=_number(m["iou"]),
        f1=_number(m["f1"]),
    )


def _frames_sha256(keys: Iterable[tuple[str, int]]) -> str:
    text = "".join(f"{s}/{t}\n" for s, t in sorted(keys))
    return hashlib.sha256(text.encode()).hexdigest()


def build_result(
    identity: DatasetIdentity,
    submission: SubmissionJSON,
    per_frame: list[FrameJSON],
    resolution: tuple[int, int],
    speed: SpeedJSON | None,
) -> Result:
    """The result of scored frames: pooled overall and per illumination level."""
    levels: dict[str, Confusion] = {}
    counts: dict[str, int] = {}
    for f in per_frame:
        c = Confusion.from_dict(f["confusion"])
        levels[f["illumination"]] = levels.get(f["illumination"], Confusion()) + c
        counts[f["illumination"]] = counts.get(f["illumination"], 0) + 1
    overall = sum(levels.values(), Confusion())
    dataset = DatasetJSON(
        **identity,
        frames=len(per_frame),
        frames_sha256=_frames_sha256((f["sequence"], f["timestamp_ns"]) for f in per_frame),
        resolution=list(resolution),
    )
    return Result(
        format=RESULT_FORMAT,
        result_version=RESULT_VERSION,
        metric={"version": METRIC_VERSION, **METRIC_DEFINITION},
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        writer=f"tomd-datasets {__version__}",
        dataset=dataset,
        submission=submission,
        overall=_level(overall, len(per_frame)),
        by_illumination={n: _level(levels[n], counts[n]) for n in LEVELS if n in levels},
        speed=speed,
        frames=per_frame,
    )


def _clean(obj: Any) -> Any:
    """NaN → None (JSON null), recursively."""
    if isinstance(obj, float):
        return _number(obj)
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def write_result(result: Mapping[str, Any], path: str | Path) -> Path:
    """Write a result as indented JSON (NaN as null); returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(_clean(dict(result)), indent=1, allow_nan=False) + "\n", "utf-8")
    return p


# -- the reader -------------------------------------------------------------------------------


def _confusion(f: Fields) -> ConfusionJSON:
    tp, fp, fn, tn = (f.integer(k) for k in ("tp", "fp", "fn", "tn"))
    return ConfusionJSON(tp=tp, fp=fp, fn=fn, tn=tn)


def _level_of(f: Fields) -> LevelJSON:
    m = {name: f.opt_number(name) for name in METRIC_NAMES}
    return LevelJSON(
        frames=f.integer("frames"),
        pixels=f.integer("pixels"),
        confusion=_confusion(f.obj("confusion")),
        accuracy=m["accuracy"],
        precision=m["precision"],
        recall=m["recall"],
        iou=m["iou"],
        f1=m["f1"],
    )


def _dataset_of(f: Fields) -> DatasetJSON:
    return DatasetJSON(
        repository=f.text("repository"),
        format_version=f.opt_text("format_version"),
        config=f.text("config"),
        split=f.text("split"),
        groups=list(f.texts("groups")) if f.has("groups") else [f.text("split")],
        data_sha256=f.text("data_sha256"),
        num_examples=f.opt_integer("num_examples"),
        frames=f.integer("frames"),
        frames_sha256=f.text("frames_sha256"),
        resolution=list(f.integers("resolution")),
    )


def _opt_texts(f: Fields, key: str) -> list[str] | None:
    return None if f.data.get(key) is None else list(f.texts(key))


def _submission_of(f: Fields) -> SubmissionJSON:
    size = None if f.data.get("input_size") is None else list(f.integers("input_size"))
    out = SubmissionJSON(
        kind=f.text("kind"),
        name=f.text("name"),
        fusion=f.opt_text("fusion"),
        input1=f.opt_text("input1"),
        input2=f.opt_text("input2"),
        inputs=_opt_texts(f, "inputs"),
        weights=f.opt_text("weights"),
        input_size=size,
        parameters=f.opt_integer("parameters"),
    )
    if f.has("path"):
        out["path"] = f.text("path")
    return out


def _speed_of(f: Fields) -> SpeedJSON:
    return SpeedJSON(
        fps=f.number("fps"),
        frames_timed=f.integer("frames_timed"),
        seconds=f.number("seconds"),
        batch_size=f.integer("batch_size"),
        device=f.text("device"),
        threads=f.integer("threads"),
        definition=f.text("definition"),
    )


def _frame_of(f: Fields) -> FrameJSON:
    return FrameJSON(
        sequence=f.text("sequence"),
        timestamp_ns=f.integer("timestamp_ns"),
        lux=f.opt_number("lux"),
        illumination=f.text("illumination"),
        confusion=_confusion(f.obj("confusion")),
    )


def _ignored_of(f: Fields) -> IgnoredJSON:
    return IgnoredJSON(
        what=f.text("what"),
        count=f.integer("count"),
        names=list(f.texts("names")),
        reason=f.text("reason"),
    )


def _check_versions(data: Mapping[str, Any], source: str) -> None:
    if data.get("format") != RESULT_FORMAT:
        raise ResultFormatError(
            f"{source}: not a TOMD result file: format is {data.get('format')!r}, "
            f"not {RESULT_FORMAT!r}"
        )
    if data.get("result_version") != RESULT_VERSION:
        raise ResultFormatError(
            f"{source}: not a TOMD result file: result version {data.get('result_version')!r}; "
            f"this release reads {RESULT_VERSION}"
        )


def parse_result(data: object, source: str = "result") -> Result:
    """A result object checked and typed; ``source`` names it in errors.

    Raises:
        ResultFormatError: not a TOMD result, another result version, or a field
            missing or of the wrong type (naming the field).
    """
    f = Fields.of(data, f"{source}: not a TOMD result file", ResultFormatError)
    _check_versions(f.data, source)
    speed = f.opt_obj("speed")
    metric = f.obj("metric")
    frames = f.objects("frames") if f.has("frames") else []
    out = Result(
        format=f.text("format"),
        result_version=f.integer("result_version"),
        metric=_metric(metric),
        created=f.text("created"),
        writer=f.text("writer"),
        dataset=_dataset_of(f.obj("dataset")),
        submission=_submission_of(f.obj("submission")),
        overall=_level_of(f.obj("overall")),
        by_illumination={k: _level_of(v) for k, v in f.obj("by_illumination").entries()},
        speed=None if speed is None else _speed_of(speed),
        frames=[_frame_of(x) for x in frames],
    )
    if f.has("ignored"):
        out["ignored"] = [_ignored_of(x) for x in f.objects("ignored")]
    return out


def _metric(f: Fields) -> dict[str, str]:
    """The metric's version (checked) and its definition (open text)."""
    version = f.text("version")
    return {**{str(k): str(v) for k, v in f.data.items()}, "version": version}


def read_result(path: str | Path) -> Result:
    """Read and type a result file (:func:`parse_result`).

    Raises:
        SubmissionError: missing, unreadable, or not JSON.
        ResultFormatError: not a TOMD result of this result version, or malformed.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise SubmissionError(f"{p}: no such result file") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SubmissionError(f"{p}: not a readable JSON result ({err})") from err
    if not isinstance(data, dict):
        raise SubmissionError(f"{p}: a result must be a JSON object")
    return parse_result(data, str(p))
