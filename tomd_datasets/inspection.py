"""``tomd inspect``: what a recording holds, per stream, and how its lux would bin."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime

import numpy as np
from tqdm import tqdm

from tomd_datasets.errors import DecodeError
from tomd_datasets.labels import (
    ILLUMINATION_LEVELS,
    LuxQuantiles,
    illumination_index,
    lux_quantiles,
)
from tomd_datasets.sources import Source, SourceSpec, Stream, TopicMap, open_source

__all__ = ["SourceReport", "StreamReport", "inspect_source"]


@dataclass
class StreamReport:
    """One topic of a source: counts, rate (Hz, from the median interval) and span (ns).

    ``stream`` is the stream the topic map resolved the topic to, or ``""`` for a
    topic it does not use; ``matched_by`` names the map entry that picked it.
    ``candidate_for`` is the stream the topic is one of several candidates for
    (``stream`` is then ``""``).
    """

    stream: str
    topic: str
    msgtype: str
    count: int
    rate_hz: float
    first_ns: int
    last_ns: int
    backwards: int = 0
    matched_by: str = ""
    candidate_for: str = ""


@dataclass
class SourceReport:
    """Everything ``tomd inspect`` prints for one source.

    ``streams`` holds every topic of the source, mapped or not; ``missing`` the
    streams the topic map marks required that the source lacks (conversion
    refuses it), ``absent`` the optional ones it lacks; ``ambiguous`` the streams
    with several candidate topics, each with its candidates (conversion refuses
    those until one is chosen with ``--topic`` or the topic map). ``lux_quantiles`` is the
    spread of the lux readings within each illumination level that has any (see
    :func:`~tomd_datasets.labels.lux_quantiles`).
    """

    name: str
    kind: str
    streams: list[StreamReport] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    absent: list[str] = field(default_factory=list)
    ambiguous: dict[str, list[str]] = field(default_factory=dict)
    lux_min: float | None = None
    lux_max: float | None = None
    frames_by_level: dict[str, int] = field(default_factory=dict)
    lux_by_level: dict[str, int] = field(default_factory=dict)
    lux_quantiles: list[LuxQuantiles] = field(default_factory=list)
    undecodable_lux: int = 0
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    def render(self) -> str:
        lines = [f"{self.name}  ({self.kind})"]
        w_topic = max([len(s.topic) for s in self.streams] + [5])
        w_type = max([len(s.msgtype) for s in self.streams] + [4])
        lines.append(
            f"  {'stream':<8} {'topic':<{w_topic}} {'type':<{w_type}} {'count':>7} "
            f"{'rate Hz':>8}  time span (UTC)"
        )
        for s in self.streams:
            span = (s.last_ns - s.first_ns) / 1e9
            start = _fmt_time(s.first_ns) if s.count else "-"
            label = s.stream or (f"{s.candidate_for}?" if s.candidate_for else "-")
            lines.append(
                f"  {label:<8} {s.topic:<{w_topic}} {s.msgtype:<{w_type}} "
                f"{s.count:>7} {s.rate_hz:>8.2f}  {start} +{span:.2f} s"
                + (f"  ({s.backwards} stamps go backwards)" if s.backwards else "")
            )
        mapped = [s for s in self.streams if s.stream]
        if mapped:
            lines.append("  topic map: " + "; ".join(f"{s.matched_by}" for s in mapped))
        for stream, cands in self.ambiguous.items():
            lines.append(
                f"  {stream}: {len(cands)} candidate topics, {', '.join(cands)}; choose one "
                f"with --topic {stream}={cands[0]} (or name it in a topic map, --topics "
                "FILE); tomd convert refuses this source until then"
            )
        unmapped = [s.topic for s in self.streams if not s.stream and not s.candidate_for]
        if unmapped:
            lines.append(f"  not mapped to a stream: {', '.join(unmapped)}")
        if self.missing:
            lines.append(
                f"  missing required streams: {', '.join(self.missing)} "
                "(tomd convert refuses this source)"
            )
        if self.absent:
            lines.append(f"  optional streams not found: {', '.join(self.absent)}")
        if self.lux_min is not None:
            lines.append(f"  lux: {self.lux_min:.2f} .. {self.lux_max:.2f} lx")
            lv = ", ".join(f"{k} {v}" for k, v in self.lux_by_level.items())
            lines.append(f"  lux readings by illumination: {lv}")
            lines += [f"    {q.render()}" for q in self.lux_quantiles]
            if self.frames_by_level:
                lv = ", ".join(f"{k} {v}" for k, v in self.frames_by_level.items())
                lines.append(f"  LiDAR frames by illumination (nearest lux): {lv}")
        if self.undecodable_lux:
            lines.append(f"  lux: {self.undecodable_lux} messages did not decode")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _fmt_time(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def _rate(ts: np.ndarray) -> float:
    if len(ts) < 2:
        return 0.0
    d = np.diff(np.sort(ts))
    d = d[d > 0]
    return float(1e9 / np.median(d)) if len(d) else 0.0


def inspect_source(
    spec: SourceSpec | str,
    topic_map: TopicMap | None = None,
    *,
    progress: bool = False,
) -> SourceReport:
    """Read a source once (decoding only lux) and summarise every topic it holds.

    Any readable source is summarised, whatever streams it has; the streams it
    lacks, and those with several candidate topics, are listed in the report,
    not raised.

    Raises:
        SourceError: the source cannot be opened (see :func:`open_source`).
    """
    src: Source
    with open_source(spec, topic_map, keep_ambiguous=True) as src:
        kind = "released folder" if type(src).__name__ == "ReleasedSource" else "bag"
        report = SourceReport(name=src.name, kind=kind)
        stamps, lux = _read(src, report, progress)
        report.streams = _stream_reports(src, stamps)
        _stream_sets(src, report)
        report.notes = list(getattr(src, "notes", []))
        lidar = src.resolved.get(Stream.LIDAR)
        frames = None if lidar is None else np.asarray(stamps[lidar.topic], np.int64)
        if lux:
            _lux_summary(report, lux, frames)
    return report


def _read(
    src: Source, report: SourceReport, progress: bool
) -> tuple[dict[str, list[int]], list[tuple[int, float]]]:
    """Every topic's stamps, and the (stamp, lux) readings that decode (others are counted)."""
    stamps: dict[str, list[int]] = {t.topic: [] for t in src.topics}
    lux: list[tuple[int, float]] = []
    total = sum(i.messages for i in src.topics)
    bar = tqdm(total=total, unit="msg", desc="inspect", disable=not progress or None)
    for topic, stamp, sample in src.scan():
        stamps.setdefault(topic, []).append(stamp)
        if sample is not None and sample.stream is Stream.LUX:
            try:
                lux.append((stamp, float(sample.value())))
            except DecodeError:
                report.undecodable_lux += 1
        bar.update(1)
    bar.close()
    return stamps, lux


def _stream_reports(src: Source, stamps: dict[str, list[int]]) -> list[StreamReport]:
    """One report per topic: the resolved streams first, in stream order, then the rest."""
    stream_of = {info.topic: stream for stream, info in src.resolved.items()}
    candidate_of = {t.topic: s for s, cands in src.ambiguous.items() for t in cands}
    types = {t.topic: t.msgtype for t in src.topics}
    rank = {s: i for i, s in enumerate(Stream)}
    order = {t: rank[s] for t, s in (stream_of | candidate_of).items()}
    out: list[StreamReport] = []
    for topic in sorted(stamps, key=lambda t: (order.get(t, len(Stream)), t)):
        ts = np.asarray(stamps[topic], np.int64)
        stream = stream_of.get(topic)
        out.append(
            StreamReport(
                stream=stream.value if stream is not None else "",
                topic=topic,
                msgtype=types.get(topic, ""),
                count=len(ts),
                rate_hz=_rate(ts),
                first_ns=int(ts.min()) if len(ts) else 0,
                last_ns=int(ts.max()) if len(ts) else 0,
                backwards=int(np.sum(np.diff(ts) < 0)) if len(ts) > 1 else 0,
                matched_by=(
                    src.topic_map.matched_by(stream, src.resolved[stream]) if stream else ""
                ),
                candidate_for=candidate_of[topic].value if topic in candidate_of else "",
            )
        )
    return out


def _stream_sets(src: Source, report: SourceReport) -> None:
    """The ambiguous, missing (required) and absent (optional) streams."""
    report.ambiguous = {s.value: [t.topic for t in cands] for s, cands in src.ambiguous.items()}
    # a stream with several candidates is not missing: it is listed as ambiguous
    missing = [s for s in src.topic_map.missing(src.resolved) if s not in src.ambiguous]
    report.missing = [s.value for s in missing]
    report.absent = [
        s.value
        for s in Stream
        if s not in src.resolved and s not in missing and s not in src.ambiguous
    ]


def _lux_summary(
    report: SourceReport, lux: list[tuple[int, float]], frames: np.ndarray | None
) -> None:
    """Range, bands and quantiles of the lux readings; frames per band by nearest reading."""
    lt = np.asarray([t for t, _ in lux], np.int64)
    lv = np.asarray([v for _, v in lux], np.float64)
    o = np.argsort(lt, kind="stable")
    lt, lv = lt[o], lv[o]
    report.lux_min, report.lux_max = float(lv.min()), float(lv.max())
    report.lux_by_level = _by_level(lv)
    report.lux_quantiles = list(lux_quantiles(lv))
    if frames is not None:
        report.frames_by_level = _by_level(lv[_nearest(lt, frames)])


def _by_level(lux: np.ndarray) -> dict[str, int]:
    levels = illumination_index(lux[lux >= 0])
    return {name: int(np.sum(levels == i)) for i, name in enumerate(ILLUMINATION_LEVELS)}


def _nearest(sorted_t: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index into ``sorted_t`` of the nearest time for each query."""
    j = np.searchsorted(sorted_t, query)
    j = np.clip(j, 1, len(sorted_t) - 1) if len(sorted_t) > 1 else np.zeros_like(j)
    if len(sorted_t) > 1:
        left = sorted_t[j - 1]
        right = sorted_t[j]
        j = np.where(np.abs(query - left) <= np.abs(right - query), j - 1, j)
    return j
