"""The paper's tables from result files, and the checks a submission must pass.

:func:`validate_result` rejects, with the reason, a result that is not a TOMD
result or of another result/metric version, that was computed on another split
or another version of the dataset, that misses frames of its split, or whose
numbers do not follow from its own confusion matrices. :class:`Leaderboard`
renders Table III (model vs model, with FPS), Table IV (per illumination level,
per fusion setting; best **bold**, second <u>underlined</u>) and a ranking, as
Markdown and CSV.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from tomd_datasets._markdown import markdown_table
from tomd_datasets.illumination import ILLUMINATION_LEVELS, level_range
from tomd_datasets.inputs import INPUT_LABELS

from ..fusion import FUSION_LABELS
from ._errors import BenchmarkError, ResultFormatError, SubmissionError
from ._result import (
    LEVELS,
    ConfusionJSON,
    DatasetJSON,
    LevelJSON,
    Result,
    parse_result,
    read_result,
)
from .metrics import METRIC_NAMES, METRIC_VERSION, Confusion

__all__ = ["LEVEL_TITLES", "Leaderboard", "load_results", "validate_result"]

#: Captions of Table IV's parts.
LEVEL_TITLES: Final = {
    **{
        lv: f"({part}) {lv} ({level_range(lv, 'lux')})"
        for part, lv in zip("abc", ILLUMINATION_LEVELS, strict=True)
    },
    "unknown": "(-) lux unknown",
    "overall": "(d) summary",
}
_TOL: Final = 1e-9


def _matrix(c: ConfusionJSON, where: str) -> Confusion:
    try:
        return Confusion.from_dict(c)
    except BenchmarkError as err:  # a negative count
        raise SubmissionError(f"{where}: bad confusion matrix ({err})") from err


def _check_level(entry: LevelJSON, where: str) -> Confusion:
    """The level's matrix, once its figures are checked to follow from it."""
    c = _matrix(entry["confusion"], where)
    got_of = {
        "accuracy": entry["accuracy"],
        "precision": entry["precision"],
        "recall": entry["recall"],
        "iou": entry["iou"],
        "f1": entry["f1"],
    }
    for name, want in c.metrics().items():
        got = got_of[name]
        same = (got is None and math.isnan(want)) or (
            got is not None and not math.isnan(want) and abs(got - want) <= _TOL
        )
        if not same:
            raise SubmissionError(
                f"{where}: {name} = {got!r} does not follow from its confusion matrix "
                f"({want:.6g}); the file was edited or is corrupt"
            )
    return c


def _check_dataset(
    ds: DatasetJSON, source: str, split: str, dataset: Mapping[str, Any] | None
) -> None:
    """The result is of the leaderboard's split, config and dataset version, all frames scored."""
    if ds["split"] != split:
        raise SubmissionError(
            f"{source}: computed on split {ds['split']!r}, the leaderboard is for {split!r} "
            "(wrong split)"
        )
    if dataset is not None:
        for key in ("config", "data_sha256"):
            got = ds["config"] if key == "config" else ds["data_sha256"]
            if got != dataset.get(key):
                what = "dataset version" if key == "data_sha256" else "config"
                raise SubmissionError(
                    f"{source}: computed on another {what} ({key} {got[:16]!r} "
                    f"vs {str(dataset.get(key))[:16]!r})"
                )
    expected = (dataset or {}).get("num_examples", ds["num_examples"])
    if expected is not None and ds["frames"] != int(expected):
        raise SubmissionError(
            f"{source}: scored {ds['frames']} of the {expected} frames of split {split!r} "
            "(missing frames)"
        )


def _check_sums(result: Result, source: str) -> None:
    """Levels and frames add up to the overall matrix, and every figure follows from its matrix."""
    frames = result["dataset"]["frames"]
    overall = _check_level(result["overall"], f"{source} overall")
    total = Confusion()
    counted = 0
    for name, entry in result["by_illumination"].items():
        if name not in LEVELS:
            raise SubmissionError(f"{source}: unknown illumination level {name!r}")
        total = total + _check_level(entry, f"{source} {name}")
        counted += entry["frames"]
    if total != overall or counted != frames:
        raise SubmissionError(
            f"{source}: the illumination levels ({total.to_dict()}, {counted} frames) do not "
            f"add up to the overall matrix ({overall.to_dict()}, {frames} frames)"
        )
    per_frame = result["frames"]
    if per_frame:
        where = f"{source} frames"
        summed = sum((_matrix(f["confusion"], where) for f in per_frame), Confusion())
        if summed != overall or len(per_frame) != frames:
            raise SubmissionError(f"{source}: the per-frame matrices do not add up to overall")


def validate_result(
    result: Mapping[str, Any],
    *,
    source: str = "result",
    split: str = "test",
    dataset: Mapping[str, Any] | None = None,
) -> Result:
    """The typed result, once it is known it can go on the leaderboard; else why not.

    Args:
        result: a result object (as a result file holds it).
        source: its name in messages (the file).
        split: the split the leaderboard is for.
        dataset: the reference dataset identity (``dataset_identity`` of the
            repository the leaderboard is for, or another result's ``dataset``);
            ``None`` skips the version check.

    Raises:
        ResultFormatError: not a TOMD result, another result / metric version,
            or a field missing or malformed (:func:`~._result.parse_result`).
        SubmissionError: wrong split; another dataset version or config; frames
            missing; figures that do not follow from the confusion matrices, or
            illumination levels / frames that do not add up to the overall matrix.
    """
    typed = parse_result(result, source)
    version = typed["metric"]["version"]
    if version != METRIC_VERSION:
        raise ResultFormatError(
            f"{source}: computed with metric version {version!r}; the leaderboard uses "
            f"{METRIC_VERSION!r} (numbers would not compare)"
        )
    _check_dataset(typed["dataset"], source, split, dataset)
    _check_sums(typed, source)
    return typed


def load_results(
    paths: Sequence[str | Path],
    *,
    split: str = "test",
    dataset: Mapping[str, Any] | None = None,
) -> list[Result]:
    """Read and validate result files; all must share one dataset version.

    Args:
        paths: result JSON files.
        split: the leaderboard's split.
        dataset: reference identity; default: the first result's dataset.

    Raises:
        SubmissionError / ResultFormatError: the first file rejected, with the reason.
    """
    results: list[Result] = []
    reference = dataset
    for p in paths:
        r = validate_result(read_result(p), source=str(p), split=split, dataset=reference)
        if reference is None:
            reference = r["dataset"]
        results.append(r)
    return results


# -- tables -----------------------------------------------------------------------------------


def _pct(x: Any) -> float:
    return math.nan if x is None else 100.0 * float(x)


@dataclass(frozen=True)
class _Row:
    name: str
    fusion: str
    input1: str
    input2: str
    levels: Mapping[str, Mapping[str, float]]  # level → metric → per cent
    fps: float
    device: str


def _figures(entry: LevelJSON) -> dict[str, float]:
    got = {
        "accuracy": entry["accuracy"],
        "precision": entry["precision"],
        "recall": entry["recall"],
        "iou": entry["iou"],
        "f1": entry["f1"],
    }
    return {m: _pct(got[m]) for m in METRIC_NAMES}


def _row(result: Result) -> _Row:
    sub = result["submission"]
    levels = {"overall": _figures(result["overall"])}
    for name, entry in result["by_illumination"].items():
        levels[name] = _figures(entry)
    speed = result["speed"]
    return _Row(
        name=sub["name"],
        fusion=FUSION_LABELS.get(str(sub["fusion"]), "-"),
        input1=INPUT_LABELS.get(str(sub["input1"]), "-"),
        input2=INPUT_LABELS.get(str(sub["input2"]), "-"),
        levels=levels,
        fps=math.nan if speed is None else speed["fps"],
        device="-" if speed is None else speed["device"],
    )


def _fmt(x: float, digits: int = 2) -> str:
    return "-" if math.isnan(x) else f"{x:.{digits}f}"


def _marks(values: Sequence[float]) -> list[str]:
    """'best' / 'second' / '' per value (ties share a mark; NaN never marked)."""
    distinct = sorted({round(v, 2) for v in values if not math.isnan(v)}, reverse=True)
    out = []
    for v in values:
        r = None if math.isnan(v) else round(v, 2)
        if distinct and r == distinct[0]:
            out.append("best")
        elif len(distinct) > 1 and r == distinct[1]:
            out.append("second")
        else:
            out.append("")
    return out


def _decorate(text: str, mark: str) -> str:
    return f"**{text}**" if mark == "best" else f"<u>{text}</u>" if mark == "second" else text


def _csv(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


class Leaderboard:
    """Tables III and IV and a ranking over validated results.

    Args:
        results: validated results (:func:`load_results`).
    """

    _METRICS: Final = ("accuracy", "iou", "f1")
    _TITLES: Final = {"accuracy": "Accuracy (%)", "iou": "IoU (%)", "f1": "F1 score (%)"}

    def __init__(self, results: Sequence[Result]) -> None:
        if not results:
            raise SubmissionError("no results to rank")
        self.rows = [_row(r) for r in results]
        self.levels = [
            lv for lv in (*LEVELS, "overall") if any(lv in row.levels for row in self.rows)
        ]

    # Table III: one line per model, overall figures and speed
    def table3(self, markdown: bool = True) -> str:
        """Model vs model (overall accuracy, IoU, F1 and FPS), as Markdown or CSV."""
        header = ["Model", "Input 1", "Input 2", *(self._TITLES[m] for m in self._METRICS), "FPS"]
        cols = {m: [r.levels["overall"][m] for r in self.rows] for m in self._METRICS}
        marks = {m: _marks(v) for m, v in cols.items()}
        if not markdown:
            return _csv(
                [*header, "device"],
                [
                    [
                        r.name,
                        r.input1,
                        r.input2,
                        *(r.levels["overall"][m] for m in self._METRICS),
                        r.fps,
                        r.device,
                    ]
                    for r in self.rows
                ],
            )
        rows = [
            [r.name, r.input1, r.input2]
            + [_decorate(_fmt(r.levels["overall"][m]), marks[m][i]) for m in self._METRICS]
            + [_fmt(r.fps)]
            for i, r in enumerate(self.rows)
        ]
        devices = sorted({r.device for r in self.rows})
        note = f"\n\nFPS measured on {', '.join(devices)} (not comparable across devices)."
        return markdown_table(header, rows) + note

    def table4_level(self, level: str) -> str:
        """One part of Table IV (Markdown): the rows that have ``level``."""
        rows = [r for r in self.rows if level in r.levels]
        header = ["Data fusion", "Input 1", "Input 2", "Model"]
        header += [self._TITLES[m] for m in self._METRICS]
        marks = {m: _marks([r.levels[level][m] for r in rows]) for m in self._METRICS}
        body = [
            [r.fusion, r.input1, r.input2, r.name]
            + [_decorate(_fmt(r.levels[level][m]), marks[m][i]) for m in self._METRICS]
            for i, r in enumerate(rows)
        ]
        return f"{LEVEL_TITLES[level]}\n\n" + markdown_table(header, body)

    def table4(self, markdown: bool = True) -> str:
        """Table IV: every illumination level present, then the summary."""
        if markdown:
            return "\n\n".join(self.table4_level(lv) for lv in self.levels)
        header = ["level", "data fusion", "input 1", "input 2", "model", *self._METRICS]
        rows = [
            [lv, r.fusion, r.input1, r.input2, r.name, *(r.levels[lv][m] for m in self._METRICS)]
            for lv in self.levels
            for r in self.rows
            if lv in r.levels
        ]
        return _csv(header, rows)

    def ranking(self, markdown: bool = True) -> str:
        """Submissions by overall IoU (then F1), best first."""
        order = sorted(
            self.rows,
            key=lambda r: (
                -_nan_low(r.levels["overall"]["iou"]),
                -_nan_low(r.levels["overall"]["f1"]),
            ),
        )
        header = ["Rank", "Model", "Data fusion", "Inputs", "IoU (%)", "F1 score (%)", "FPS"]
        rows = [
            [
                str(i + 1),
                r.name,
                r.fusion,
                f"{r.input1}/{r.input2}",
                _fmt(r.levels["overall"]["iou"]),
                _fmt(r.levels["overall"]["f1"]),
                _fmt(r.fps),
            ]
            for i, r in enumerate(order)
        ]
        return markdown_table(header, rows) if markdown else _csv(header, rows)

    def markdown(self) -> str:
        """The whole leaderboard as one Markdown document."""
        return (
            "## Table III: models\n\n"
            + self.table3()
            + "\n\n## Table IV: by illumination level\n\n"
            + self.table4()
            + "\n\n## Ranking (overall IoU)\n\n"
            + self.ranking()
            + f"\n\nMetric version {METRIC_VERSION}: one confusion matrix over all pixels at "
            "the stored resolution (ORFD convention); per cent.\n"
        )

    def write(self, out: str | Path) -> list[Path]:
        """``leaderboard.md``, ``table3.csv``, ``table4.csv``, ``ranking.csv`` into ``out``."""
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        files = {
            "leaderboard.md": self.markdown(),
            "table3.csv": self.table3(markdown=False),
            "table4.csv": self.table4(markdown=False),
            "ranking.csv": self.ranking(markdown=False),
        }
        written = []
        for name, text in files.items():
            (d / name).write_text(text, encoding="utf-8")
            written.append(d / name)
        return written


def _nan_low(x: float) -> float:
    return -math.inf if math.isnan(x) else x
