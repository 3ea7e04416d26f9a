"""Inline SVG charts for the leaderboard page, drawn in Python (no JavaScript, no library).

Markup is built with :class:`markupsafe.Markup` templates: every value that
fills one is escaped by ``Markup.format`` (text and attribute values alike),
and the charts are returned as ``Markup`` for the page's autoescaping
template to insert as they are. Numbers are formatted here. Marks carry
``data-*`` attributes with their values, so a test (or a reader of the
source) can check what is drawn.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

from markupsafe import Markup

from tomd_datasets.illumination import ILLUMINATION_LEVELS, LOW_MAX_LUX, MEDIUM_MAX_LUX

from .metrics import Confusion

__all__ = ["IOU_LUX_TITLE", "PALETTE", "Series", "frame_points", "iou_lux_svg", "level_bars_svg"]

#: Okabe-Ito colours (distinguishable with the common colour-vision deficiencies).
PALETTE: Final = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#D55E00",
    "#CC79A7",
    "#56B4E9",
    "#F0E442",
    "#000000",
)
#: The IoU-lux chart's title (page and file).
IOU_LUX_TITLE: Final = "IoU per frame against the frame's illuminance"
_LUX_MIN, _LUX_MAX = 0.1, 100_000.0  # x range of the lux plot (log scale), lux
_BANDS: Final = tuple(
    zip(
        ILLUMINATION_LEVELS,
        (_LUX_MIN, LOW_MAX_LUX, MEDIUM_MAX_LUX),
        (LOW_MAX_LUX, MEDIUM_MAX_LUX, _LUX_MAX),
        strict=True,
    )
)
_BAND_FILL: Final = dict(zip(ILLUMINATION_LEVELS, ("#e8e8f4", "#f4f4e8", "#fbf3e4"), strict=True))
_LINE: Final = Markup('<line x1="{}" x2="{}" y1="{}" y2="{}" stroke="{}"/>')
_TEXT: Final = Markup('<text x="{}" y="{}" text-anchor="{}">{}</text>')
_OPEN: Final = Markup(
    '<svg xmlns="http://www.w3.org/2000/svg" id="{id}" class="chart" role="img" '
    'aria-labelledby="{id}-title" viewBox="0 0 {w} {h}" width="{w}" height="{h}" '
    'font-family="sans-serif" font-size="12">\n<title id="{id}-title">{title}</title>'
)
_Y_LABEL: Final = Markup(
    '<text transform="translate(14 {}) rotate(-90)" text-anchor="middle">{}</text>'
)


def _n(x: float) -> str:
    return f"{x:.1f}"


@dataclass(frozen=True)
class Series:
    """One submission in a chart.

    Attributes:
        key: its row key on the page (``data-result`` of its marks).
        name: shown in the legend and tooltips.
        colour: fill colour.
        points: ``(lux, IoU %, label)`` per frame (IoU vs lux).
        levels: ``{level: IoU %}`` (bars); NaN where undefined.
    """

    key: str
    name: str
    colour: str
    points: Sequence[tuple[float, float, str]] = ()
    levels: Mapping[str, float] | None = None


def frame_points(result: Mapping[str, Any]) -> tuple[list[tuple[float, float, str]], int]:
    """A result's ``(lux, IoU %, "sequence/timestamp")`` per frame, and how many were left out.

    Frames without lux or without a defined IoU (no traversable pixel in truth
    or prediction) have no point.
    """
    points, skipped = [], 0
    for f in result.get("frames") or []:
        iou = Confusion.from_dict(f["confusion"]).iou
        if f.get("lux") is None or math.isnan(iou):
            skipped += 1
            continue
        points.append((float(f["lux"]), 100.0 * iou, f"{f['sequence']}/{f['timestamp_ns']}"))
    return points, skipped


def _legend(series: Sequence[Series], x: float, y: float) -> list[Markup]:
    out = [Markup('<g class="legend">')]
    for i, s in enumerate(series):
        yy = y + 16 * i
        out.append(
            Markup('<rect x="{}" y="{}" width="10" height="10" fill="{}"/>').format(
                _n(x), _n(yy - 9), s.colour
            )
            + Markup('<text x="{}" y="{}">{}</text>').format(_n(x + 14), _n(yy), s.name)
        )
    out.append(Markup("</g>"))
    return out


def _y_grid(left: float, right: float, fy: Callable[[float], float]) -> list[Markup]:
    """Horizontal lines and labels at 0, 20, ..., 100 %."""
    return [
        _LINE.format(_n(left), _n(right), _n(fy(tick)), _n(fy(tick)), "#ccc")
        + _TEXT.format(_n(left - 6), _n(fy(tick) + 4), "end", tick)
        for tick in range(0, 101, 20)
    ]


def _lux_bands(fx: Callable[[float], float], top: float, bottom: float) -> list[Markup]:
    """The illumination levels' bands of the IoU-lux chart, named above it."""
    out = []
    for name, lo, hi in _BANDS:
        x0, x1 = fx(lo), fx(hi)
        out.append(
            Markup(
                '<rect class="band" data-level="{}" x="{}" y="{}" width="{}" height="{}" '
                'fill="{}"/>'
            ).format(name, _n(x0), _n(top), _n(x1 - x0), _n(bottom - top), _BAND_FILL[name])
            + _TEXT.format(_n((x0 + x1) / 2), _n(top - 8), "middle", name)
        )
    return out


def _lux_ticks(fx: Callable[[float], float], bottom: float) -> list[Markup]:
    """A tick and label per decade of lux under the IoU-lux chart."""
    out = []
    for exp in range(-1, 6):
        x = fx(10.0**exp)
        label = f"{10.0**exp:g}" if exp < 4 else f"1e{exp}"
        out.append(
            _LINE.format(_n(x), _n(x), _n(bottom), _n(bottom + 4), "#333")
            + _TEXT.format(_n(x), _n(bottom + 16), "middle", label)
        )
    return out


def iou_lux_svg(series: Sequence[Series], *, title: str, width: int = 720) -> Markup:
    """Per-frame IoU (%) against the frame's lux (log scale), one circle per frame.

    Frames below 0.1 lx sit on the left edge; frames without lux or without a
    defined IoU are not drawn (the caller says how many).
    """
    left, right, top, bottom = 56.0, width - 16.0, 24.0, 260.0
    height = int(bottom + 56 + 16 * len(series))

    def fx(lux: float) -> float:
        lo, hi = math.log10(_LUX_MIN), math.log10(_LUX_MAX)
        v = math.log10(min(max(lux, _LUX_MIN), _LUX_MAX))
        return left + (v - lo) / (hi - lo) * (right - left)

    def fy(iou: float) -> float:
        return bottom - iou / 100.0 * (bottom - top)

    out = [_OPEN.format(id="iou-lux", w=width, h=height, title=title)]
    out += _lux_bands(fx, top, bottom)
    out += _y_grid(left, right, fy)
    out += _lux_ticks(fx, bottom)
    out.append(
        _LINE.format(_n(left), _n(right), _n(bottom), _n(bottom), "#333")
        + _TEXT.format(
            _n((left + right) / 2), _n(bottom + 32), "middle", "illuminance (lux, log scale)"
        )
        + _Y_LABEL.format(_n((top + bottom) / 2), "IoU per frame (%)")
    )
    mark = Markup(
        '<circle class="mark" data-result="{key}" data-lux="{lux!r}" data-iou="{iou!r}" '
        'cx="{x}" cy="{y}" r="3.5" fill="{colour}" fill-opacity="0.75">'
        "<title>{name}: {label}, {lux:.1f} lx, IoU {iou:.2f} %</title></circle>"
    )
    for s in series:
        out.append(Markup('<g class="series" data-result="{}">').format(s.key))
        out += [
            mark.format(
                key=s.key,
                lux=lux,
                iou=iou,
                x=_n(fx(lux)),
                y=_n(fy(iou)),
                colour=s.colour,
                name=s.name,
                label=label,
            )
            for lux, iou, label in s.points
        ]
        out.append(Markup("</g>"))
    out += _legend(series, left, bottom + 56)
    out.append(Markup("</svg>"))
    return Markup("\n").join(out)


def level_bars_svg(
    series: Sequence[Series], levels: Sequence[str], *, title: str, width: int = 720
) -> Markup:
    """Pooled IoU (%) per illumination level, one bar per submission and level."""
    left, right, top, bottom = 56.0, width - 16.0, 16.0, 240.0
    height = int(bottom + 40 + 16 * len(series))
    group_w = (right - left) / max(len(levels), 1)
    bar_w = min(40.0, (group_w - 16.0) / max(len(series), 1))

    def fy(iou: float) -> float:
        return bottom - iou / 100.0 * (bottom - top)

    bar = Markup(
        '<rect class="bar" data-result="{key}" data-level="{level}" data-value="{v!r}" x="{x}" '
        'y="{y}" width="{w}" height="{h}" fill="{colour}"><title>{name}, {level}: IoU {v:.2f} %'
        "</title></rect>"
    )
    out = [_OPEN.format(id="level-bars", w=width, h=height, title=title)]
    out += _y_grid(left, right, fy)
    for g, level in enumerate(levels):
        x0 = left + g * group_w + (group_w - bar_w * len(series)) / 2
        out.append(_TEXT.format(_n(left + (g + 0.5) * group_w), _n(bottom + 16), "middle", level))
        for i, s in enumerate(series):
            value = (s.levels or {}).get(level, math.nan)
            if math.isnan(value):
                continue
            x, y = x0 + i * bar_w, fy(value)
            out.append(
                bar.format(
                    key=s.key,
                    level=level,
                    v=value,
                    x=_n(x),
                    y=_n(y),
                    w=_n(bar_w - 2),
                    h=_n(bottom - y),
                    colour=s.colour,
                    name=s.name,
                )
            )
    out.append(
        _LINE.format(_n(left), _n(right), _n(bottom), _n(bottom), "#333")
        + _Y_LABEL.format(_n((top + bottom) / 2), "IoU, pooled (%)")
    )
    out += _legend(series, left, bottom + 40)
    out.append(Markup("</svg>"))
    return Markup("\n").join(out)
