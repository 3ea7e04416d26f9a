"""The leaderboard as a self-contained static web site (``tomd leaderboard --html DIR``).

:func:`write_leaderboard_site` writes::

    DIR/index.html               the page: every number is in its HTML; CSS, script and
                                 charts (SVG, drawn here) inline; nothing is fetched
    DIR/README.md                front matter of a Hugging Face static Space (sdk: static)
    DIR/results/NN-<name>.json   each result file, copied as is (linked from its rows)
    DIR/cards/<name>/README.md   the model card of a result whose weights are a local folder

The page shows Table III (model vs model, FPS and device) and Table IV per
illumination level (low / medium / high / overall, switchable), with the paper's
reference rows marked as such; best **bold** and second underlined among the
submitted results (not the paper's rows), as in the paper. Any column sorts
(header buttons, ``aria-sort``), rows filter by fusion setting. Without
JavaScript all levels' tables are shown one after another, sorted by IoU,
marks included; the script only sorts, switches, filters and re-marks.

The page is the autoescaped Jinja2 template ``model_zoo/templates/leaderboard.html``
(its style and script are the ``.css`` and ``.js`` files beside it): everything
that comes from a result (names, paths, devices, repository) is escaped by
the template; only the SVG charts (``_svg.py``, which escapes its own text)
go in as markup. A Content-Security-Policy with the script's and style's
hashes lets nothing else run and nothing load.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import math
import re
import shlex
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import jinja2
import yaml
from markupsafe import Markup

import model_zoo
from tomd_datasets import __version__
from tomd_datasets.dataset._repoid import is_repo_id
from tomd_datasets.inputs import INPUT_LABELS

from ..fusion import BASELINE, FUSION_LABELS
from ._errors import SubmissionError
from ._svg import IOU_LUX_TITLE, PALETTE, Series, frame_points, iou_lux_svg, level_bars_svg
from .evaluate import LEVELS, PREDICTIONS_MANIFEST, RESULT_VERSION
from .leaderboard import LEVEL_TITLES, load_results
from .metrics import METRIC_DEFINITION, METRIC_VERSION

__all__ = ["SITE_LEVELS", "render_site", "write_leaderboard_site"]

#: Levels of the switch, in order (``unknown`` only where a result has it).
SITE_LEVELS: Final = (*LEVELS, "overall")
_FUSION_LABEL: Final = {**FUSION_LABELS, "unknown": "-"}
#: Filter labels where the table's label would not say enough.
_FILTER_LABEL: Final = {"unknown": "unknown (results submitted as masks)"}
_PAPER_URL: Final = "https://github.com/yyyxs1125/TMOD"
_METRICS: Final = ("accuracy", "precision", "recall", "iou", "f1")


@dataclass
class _Row:
    key: str
    name: str
    source: str  # "result" | "paper"
    fusion: str
    input1: str
    input2: str
    levels: dict[str, dict[str, float]]  # level → metric → per cent (NaN: undefined)
    frames: dict[str, int] = field(default_factory=dict)
    fps: float = math.nan
    device: str = "-"
    result_href: str | None = None
    card_href: str | None = None
    note: str = ""


def _pct(x: Any) -> float:
    return math.nan if x is None else 100.0 * float(x)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "result"


def _result_row(index: int, result: Mapping[str, Any]) -> _Row:
    sub = result.get("submission") or {}
    entries = {"overall": result["overall"], **result["by_illumination"]}
    speed = result.get("speed") or {}
    fusion = sub.get("fusion")
    return _Row(
        key=f"r{index}",
        name=str(sub.get("name") or "?"),
        source="result",
        fusion=str(fusion) if fusion in _FUSION_LABEL else "unknown",
        input1=INPUT_LABELS.get(str(sub.get("input1")), "-"),
        input2=INPUT_LABELS.get(str(sub.get("input2")), "-"),
        levels={
            lv: {m: _pct(e.get(m)) for m in ("accuracy", "precision", "recall", "iou", "f1")}
            for lv, e in entries.items()
        },
        frames={lv: int(e.get("frames", 0)) for lv, e in entries.items()},
        fps=math.nan if speed.get("fps") is None else float(speed["fps"]),
        device=str(speed.get("device", "-")),
    )


def _paper_rows() -> list[_Row]:
    """The paper's rows, from the registry (Tables III and IV as printed)."""
    rows = []
    for name in model_zoo.list_models():
        spec = model_zoo.get_model_spec(name)
        if not spec.paper:
            continue
        input1, input2 = spec.input1, spec.input2
        if spec.family == "offnet":
            input1, input2 = "rgb", "dense_depth"
        levels = {
            lv: {
                m: float(v.get(m, math.nan))
                for m in ("accuracy", "precision", "recall", "iou", "f1")
            }
            for lv, v in spec.paper.items()
        }
        fps = float(spec.paper.get("overall", {}).get("fps", math.nan))
        rows.append(
            _Row(
                key=f"p-{name}",
                name=name,
                source="paper",
                fusion=spec.fusion if spec.fusion in _FUSION_LABEL else "unknown",
                input1=INPUT_LABELS.get(str(input1), "-"),
                input2=INPUT_LABELS.get(str(input2), "-"),
                levels=levels,
                fps=fps,
                device="A100 (paper)" if not math.isnan(fps) else "-",
                card_href=f"https://huggingface.co/{spec.hub_id}" if spec.hub_id else None,
            )
        )
    return rows


def _card_href(result: Mapping[str, Any], out: Path, slug: str) -> str | None:
    """Copy a local model card next to the page, or link a Hub one."""
    weights = (result.get("submission") or {}).get("weights")
    if not weights:
        return None
    folder = Path(str(weights))
    if folder.is_dir():
        card = folder / "README.md"
        if not card.is_file():
            return None
        dest = out / "cards" / slug / "README.md"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(card, dest)
        return f"cards/{slug}/README.md"
    if is_repo_id(str(weights)):
        return f"https://huggingface.co/{weights}"
    return None


# -- the page's model: what the template draws -------------------------------------------------


def _fmt(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.2f}"


def _marks(rows: Sequence[_Row], level: str, metric: str) -> dict[str, str]:
    """Row key → 'best' / 'second' among the submitted results (on the printed value)."""
    printed = {r.key: _fmt(r.levels[level][metric]) for r in rows if r.source == "result"}
    distinct = sorted({float(t) for t in printed.values() if t != "-"}, reverse=True)
    out = {}
    for key, text in printed.items():
        if text == "-":
            continue
        if float(text) == distinct[0]:
            out[key] = "best"
        elif len(distinct) > 1 and float(text) == distinct[1]:
            out[key] = "second"
    return out


@dataclass(frozen=True)
class _Col:
    key: str
    title: str
    kind: str  # "text" | "num"
    mark: bool = False


@dataclass(frozen=True)
class _Link:
    cls: str  # "" for none
    href: str
    label: str


@dataclass(frozen=True)
class _Cell:
    """One table cell: ``data-value`` sorts (absent: missing), ``data-text`` is the mark's text."""

    col: str
    text: str = "-"
    value: str | None = None
    data_text: str | None = None
    mark: str = ""  # "best" | "second" | ""
    tag: str = "td"  # "th": the row's header (the model)
    badge: bool = False
    links: tuple[_Link, ...] = ()


@dataclass(frozen=True)
class _TableRow:
    key: str
    source: str
    fusion: str
    cells: tuple[_Cell, ...]


@dataclass(frozen=True)
class _Table:
    id: str
    caption: str
    level: str
    cols: tuple[_Col, ...]
    rows: tuple[_TableRow, ...]
    sorted_by: str = "iou"


def _num_cell(value: float, mark: str, col: str) -> _Cell:
    text = _fmt(value)
    return _Cell(col, text, None if math.isnan(value) else repr(value), text, mark)


def _links(row: _Row) -> tuple[_Link, ...]:
    links = []
    if row.result_href:
        links.append(_Link("result-link", row.result_href, "result"))
    if row.card_href:
        links.append(_Link("card-link", row.card_href, "model card"))
    if row.source == "paper":
        links.append(_Link("", _PAPER_URL, "paper"))
    return tuple(links)


def _text_cell(text: str, col: str) -> _Cell:
    return _Cell(col, text, text.lower())


def _by_iou(rows: Sequence[_Row], level: str) -> list[_Row]:
    def key(r: _Row) -> tuple[float, int]:
        v = r.levels[level]["iou"]
        return (-v if not math.isnan(v) else math.inf, 0 if r.source == "result" else 1)

    return sorted(rows, key=key)


_T3_COLS: Final = (
    _Col("model", "Model", "text"),
    _Col("input1", "Input 1", "text"),
    _Col("input2", "Input 2", "text"),
    _Col("accuracy", "Accuracy (%)", "num", mark=True),
    _Col("iou", "IoU (%)", "num", mark=True),
    _Col("f1", "F1 score (%)", "num", mark=True),
    _Col("fps", "FPS", "num"),
    _Col("device", "Device", "text"),
    _Col("links", "Files", "text"),
)
_T4_COLS: Final = (
    _Col("fusion", "Data fusion", "text"),
    _Col("input1", "Input 1", "text"),
    _Col("input2", "Input 2", "text"),
    _Col("model", "Model", "text"),
    _Col("accuracy", "Accuracy (%)", "num", mark=True),
    _Col("precision", "Precision (%)", "num", mark=True),
    _Col("recall", "Recall (%)", "num", mark=True),
    _Col("iou", "IoU (%)", "num", mark=True),
    _Col("f1", "F1 score (%)", "num", mark=True),
    _Col("frames", "Frames", "num"),
    _Col("links", "Files", "text"),
)


def _cell(row: _Row, col: _Col, level: str, marks: Mapping[str, Mapping[str, str]]) -> _Cell:
    if col.key == "model":
        return _Cell("model", row.name, row.name.lower(), tag="th", badge=row.source == "paper")
    if col.key == "links":
        return _Cell("links", links=_links(row))
    if col.key == "fusion":
        return _text_cell(_FUSION_LABEL[row.fusion], "fusion")
    if col.key in ("input1", "input2", "device"):
        return _text_cell(str(getattr(row, col.key)), col.key)
    if col.key == "fps":
        return _num_cell(row.fps, "", "fps")
    if col.key == "frames":
        n = row.frames.get(level)
        if n is None:
            return _Cell("frames", data_text="-")
        return _Cell("frames", str(n), str(n), str(n))
    return _num_cell(row.levels[level][col.key], marks[col.key].get(row.key, ""), col.key)


def _table(
    table_id: str, caption: str, cols: Sequence[_Col], rows: Sequence[_Row], level: str
) -> _Table:
    marks = {c.key: _marks(rows, level, c.key) for c in cols if c.mark}
    body = tuple(
        _TableRow(r.key, r.source, r.fusion, tuple(_cell(r, c, level, marks) for c in cols))
        for r in _by_iou(rows, level)
    )
    return _Table(table_id, caption, level, tuple(cols), body)


def _tables(rows: Sequence[_Row], paper: Sequence[_Row], levels: Sequence[str]) -> dict[str, Any]:
    """Table III (overall, with FPS) and one Table IV per level."""
    t3_rows = [*rows, *(p for p in paper if not math.isnan(p.fps))]
    table3 = _table(
        "table3",
        "Table III: models (overall test figures, FPS on the device named)",
        _T3_COLS,
        t3_rows,
        "overall",
    )
    table4 = []
    for lv in levels:
        t4_rows = [*rows, *(p for p in paper if lv in p.levels and p.fusion != BASELINE)]
        t4_rows = [r for r in t4_rows if lv in r.levels]
        caption = f"Table IV {LEVEL_TITLES[lv]}"
        table4.append(_table(f"table4-{lv}", caption, _T4_COLS, t4_rows, lv))
    return {"table3": table3, "table4": table4}


def _charts(
    rows: Sequence[_Row], results: Sequence[Mapping[str, Any]], levels: Sequence[str]
) -> dict[str, Any]:
    """The two SVG charts (markup drawn by ``_svg``) and how many frames they draw."""
    series = []
    skipped = 0
    for i, (row, r) in enumerate(zip(rows, results, strict=True)):
        points, n_skip = frame_points(r)
        skipped += n_skip
        series.append(
            Series(
                key=row.key,
                name=row.name,
                colour=PALETTE[i % len(PALETTE)],
                points=points,
                levels={lv: row.levels[lv]["iou"] for lv in levels if lv in row.levels},
            )
        )
    return {
        "plot": iou_lux_svg(series, title=IOU_LUX_TITLE),
        "bars": level_bars_svg(series, levels, title="Pooled IoU per illumination level"),
        "n_points": sum(len(s.points) for s in series),
        "skipped": skipped,
    }


def _dataset(ds: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """What the page's text and commands say of the dataset, and its definition list."""
    width, height = (ds.get("resolution") or ["W", "H"])[:2]
    frames = ds.get("num_examples", ds.get("frames"))
    text = {
        "repository": str(ds.get("repository", "DATA")),
        "config": str(ds.get("config")),
        "split": str(ds.get("split")),
        "frames": frames,
        "width": width,
        "height": height,
    }
    items = {
        "repository": ds.get("repository"),
        "format version": ds.get("format_version"),
        "config": ds.get("config"),
        "split": ds.get("split"),
        "frames in the split": frames,
        "mask resolution": "×".join(str(x) for x in ds.get("resolution") or []),
        "data_sha256 (the dataset version)": ds.get("data_sha256"),
    }
    return text, items


def _example(results: Sequence[Mapping[str, Any]]) -> str | None:
    """``sequence/timestamp_ns`` of the first frame any result scored (the layout's example)."""
    for r in results:
        if r.get("frames"):
            f = r["frames"][0]
            return f"{f['sequence']}/{f['timestamp_ns']}"
    return None


@functools.cache
def _env() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("model_zoo", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
    )
    env.filters["shell_quote"] = shlex.quote
    env.filters["repr"] = repr
    return env


def _static(name: str) -> str:
    """A file of the templates folder, as it is (the page's style and script)."""
    loader = _env().loader
    assert loader is not None  # set above
    text, _, _ = loader.get_source(_env(), name)
    return text


def _csp_hash(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"


def _fps_note(rows: Sequence[_Row]) -> str:
    """Where the FPS column was measured, in words (results scored from masks have none)."""
    devices = sorted({r.device for r in rows if r.device != "-"})
    untimed = any(r.device == "-" for r in rows)
    if not devices:
        return "No FPS here: every result was submitted as masks, not as a model to time."
    where = devices[0] if len(devices) == 1 else ", ".join(devices[:-1]) + " and " + devices[-1]
    note = f"FPS was measured on {where}; FPS from different machines cannot be compared."
    return note + (" Results submitted as masks have no FPS." if untimed else "")


def render_site(
    results: Sequence[Mapping[str, Any]],
    *,
    result_hrefs: Sequence[str | None] | None = None,
    card_hrefs: Sequence[str | None] | None = None,
    title: str = "TOMD leaderboard",
    paper_rows: bool = True,
) -> str:
    """The page's HTML for validated ``results`` (see :func:`write_leaderboard_site`)."""
    rows = [_result_row(i, r) for i, r in enumerate(results)]
    for i, row in enumerate(rows):
        row.result_href = (result_hrefs or [None] * len(rows))[i]
        row.card_href = (card_hrefs or [None] * len(rows))[i]
    paper = _paper_rows() if paper_rows else []
    levels = [lv for lv in SITE_LEVELS if any(lv in r.levels for r in rows)]
    fusions = [f for f in _FUSION_LABEL if any(r.fusion == f for r in rows + paper)]
    ds, dataset_items = _dataset(results[0]["dataset"])
    style, script = _static("leaderboard.css"), _static("leaderboard.js")
    csp = (
        f"default-src 'none'; style-src {_csp_hash(style)}; script-src {_csp_hash(script)}; "
        "img-src data:; base-uri 'none'; form-action 'none'"
    )
    page = _env().get_template("leaderboard.html")
    return page.render(
        title=title,
        csp=csp,
        style=Markup(style),  # our own file, hashed into the CSP as it is
        script=Markup(script),
        ds=ds,
        n_results=len(rows),
        fps_note=_fps_note(rows),
        levels=levels,
        fusion_filters=[(f, _FILTER_LABEL.get(f, _FUSION_LABEL[f])) for f in fusions],
        **_tables(rows, paper, levels),
        **_charts(rows, results, levels),
        metric_version=METRIC_VERSION,
        metric_items={"version": METRIC_VERSION, **METRIC_DEFINITION},
        dataset_items=dataset_items,
        manifest=PREDICTIONS_MANIFEST,
        result_version=RESULT_VERSION,
        example=_example(results),
        version=__version__,
    )


def _space_readme(title: str, results: Sequence[Mapping[str, Any]]) -> str:
    meta = {
        "title": title[:60],
        "emoji": "🥾",
        "colorFrom": "green",
        "colorTo": "gray",
        "sdk": "static",
        "app_file": "index.html",
        "pinned": False,
        "license": "mit",
        "short_description": "TOMD traversable-path segmentation leaderboard",
        "tags": ["leaderboard", "tomd", "semantic-segmentation", "off-road"],
    }
    front = yaml.safe_dump(meta, sort_keys=False, allow_unicode=True)
    names = ", ".join(str((r.get("submission") or {}).get("name")) for r in results)
    return (
        f"---\n{front}---\n\n# {title}\n\nA static page (`index.html`, no build step, nothing "
        "fetched) written by `tomd leaderboard --html` from the result files in `results/`: "
        f"{names}.\n"
    )


def write_leaderboard_site(
    results: Sequence[str | Path],
    out: str | Path,
    *,
    split: str = "test",
    dataset: Mapping[str, Any] | None = None,
    title: str = "TOMD leaderboard",
    paper_rows: bool = True,
) -> Path:
    """Validate result files and write the leaderboard site into ``out``.

    Args:
        results: result JSON files (``tomd evaluate --out``).
        out: the site's folder (created; files of the same names are overwritten,
            nothing else is removed).
        split, dataset: the board's split and reference dataset identity, as for
            :func:`~model_zoo.benchmark.leaderboard.load_results`.
        title: the page's and the Space's title.
        paper_rows: also show the paper's reference rows.

    Returns:
        The path of ``index.html``.

    Raises:
        SubmissionError / ResultFormatError: a result is rejected (the file and why).
    """
    if not results:
        raise SubmissionError("no results to put on the page")
    loaded = load_results(results, split=split, dataset=dataset)
    # read first: an input may be one of the files written below (a rerun on the copies).
    # Nothing else in `out` is removed: it may be a folder the user keeps other files in.
    raw = [Path(p).read_bytes() for p in results]
    root = Path(out)
    (root / "results").mkdir(parents=True, exist_ok=True)
    result_hrefs: list[str | None] = []
    card_hrefs: list[str | None] = []
    for i, (data, r) in enumerate(zip(raw, loaded, strict=True)):
        slug = f"{i:02d}-{_slug(str((r.get('submission') or {}).get('name', 'result')))}"
        (root / "results" / f"{slug}.json").write_bytes(data)
        result_hrefs.append(f"results/{slug}.json")
        card_hrefs.append(_card_href(r, root, slug))
    page = render_site(
        loaded,
        result_hrefs=result_hrefs,
        card_hrefs=card_hrefs,
        title=title,
        paper_rows=paper_rows,
    )
    index = root / "index.html"
    index.write_text(page, encoding="utf-8")
    (root / "README.md").write_text(_space_readme(title, loaded), encoding="utf-8")
    return index
