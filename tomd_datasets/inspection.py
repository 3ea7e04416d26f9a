"""``tomd inspect``: what a recording holds, per stream, and how its lux would bin."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime

import numpy as np

from tomd_datasets.errors import DecodeError
from tomd_datasets.sources import Source, SourceSpec, Stream, TopicInfo, TopicMap, open_source

__all__ = ["SourceReport", "StreamReport", "inspect_source"]


@dataclass
class StreamReport:
    """One stream of a source: counts, rate (Hz, from the median interval) and span (ns)."""

    stream: str
    topic: str
    msgtype: str
    count: int
    rate_hz: float
    first_ns: int
    last_ns: int
    backwards: int = 0


@dataclass
class SourceReport:
    """Everything ``tomd inspect`` prints for one source."""

    name: str
    kind: str
    streams: list[StreamReport] = field(default_factory=list)
    other_topics: list[TopicInfo] = field(default_factory=list)
    lux_min: float | None = None
    lux_max: float | None = None
    frames_by_level: dict[str, int] = field(default_factory=dict)
    undecodable_lux: int = 0
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> str:
        d = asdict(self)
        d["other_topics"] = [t._asdict() for t in self.other_topics]
        return json.dumps(d, indent=2)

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
            start = _fmt_time(s.first_ns)
            lines.append(
                f"  {s.stream:<8} {s.topic:<{w_topic}} {s.msgtype:<{w_type}} {s.count:>7} "
                f"{s.rate_hz:>8.2f}  {start} +{span:.2f} s"
                + (f"  ({s.backwards} stamps go backwards)" if s.backwards else "")
            )
        if self.lux_min is not None:
            lv = ", ".join(f"{k} {v}" for k, v in self.frames_by_level.items())
            lines.append(
                f"  lux: {self.lux_min:.2f} .. {self.lux_max:.2f} lx; LiDAR frames by "
                f"illumination (nearest lux): {lv}"
            )
        if self.undecodable_lux:
            lines.append(f"  lux: {self.undecodable_lux} messages did not decode")
        if self.other_topics:
            others = ", ".join(f"{t.topic} ({t.msgtype}, {t.messages})" for t in self.other_topics)
            lines.append(f"  not mapped: {others}")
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
    """Read a source once (decoding only lux) and summarise it.

    Raises:
        SourceError: the source cannot be opened (see :func:`open_source`).
    """
    from tqdm import tqdm

    from tomd_datasets.labels import ILLUMINATION_LEVELS, illumination_index

    src: Source
    with open_source(spec, topic_map) as src:
        kind = "released folder" if type(src).__name__ == "ReleasedSource" else "bag"
        report = SourceReport(name=src.name, kind=kind)
        stamps: dict[Stream, list[int]] = {s: [] for s in src.resolved}
        lux_t: list[int] = []
        lux_v: list[float] = []
        total = sum(i.messages for i in src.resolved.values())
        bar = tqdm(total=total, unit="msg", desc="inspect", disable=not progress or None)
        for sample in src.samples():
            stamps[sample.stream].append(sample.timestamp_ns)
            if sample.stream is Stream.LUX:
                try:
                    lux_v.append(float(sample.value()))
                    lux_t.append(sample.timestamp_ns)
                except DecodeError:
                    report.undecodable_lux += 1
            bar.update(1)
        bar.close()
        for stream, info in src.resolved.items():
            ts = np.asarray(stamps[stream], np.int64)
            report.streams.append(
                StreamReport(
                    stream=stream.value,
                    topic=info.topic,
                    msgtype=info.msgtype,
                    count=len(ts),
                    rate_hz=_rate(ts),
                    first_ns=int(ts.min()) if len(ts) else 0,
                    last_ns=int(ts.max()) if len(ts) else 0,
                    backwards=int(np.sum(np.diff(ts) < 0)) if len(ts) > 1 else 0,
                )
            )
        order = {s: i for i, s in enumerate(Stream)}
        report.streams.sort(key=lambda r: order[Stream(r.stream)])
        used = {i.topic for i in src.resolved.values()}
        report.other_topics = [t for t in src.topics if t.topic not in used]
        report.notes = list(getattr(src, "notes", []))
        if lux_v:
            lt = np.asarray(lux_t, np.int64)
            lv = np.asarray(lux_v, np.float64)
            o = np.argsort(lt, kind="stable")
            lt, lv = lt[o], lv[o]
            report.lux_min, report.lux_max = float(lv.min()), float(lv.max())
            frames = np.asarray(stamps.get(Stream.LIDAR, []), np.int64)
            idx = _nearest(lt, frames)
            valid = lv[idx] >= 0
            levels = illumination_index(np.clip(lv[idx][valid], 0, None))
            report.frames_by_level = {
                name: int(np.sum(levels == i)) for i, name in enumerate(ILLUMINATION_LEVELS)
            }
    return report


def _nearest(sorted_t: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index into ``sorted_t`` of the nearest time for each query."""
    j = np.searchsorted(sorted_t, query)
    j = np.clip(j, 1, len(sorted_t) - 1) if len(sorted_t) > 1 else np.zeros_like(j)
    if len(sorted_t) > 1:
        left = sorted_t[j - 1]
        right = sorted_t[j]
        j = np.where(np.abs(query - left) <= np.abs(right - query), j - 1, j)
    return j


def inspect_many(
    specs: Sequence[SourceSpec], topic_map: TopicMap | None, *, progress: bool
) -> list[SourceReport]:
    """:func:`inspect_source` over several sources."""
    return [inspect_source(s, topic_map, progress=progress) for s in specs]
