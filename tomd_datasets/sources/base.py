"""What every source offers, and how paths on the command line become sources."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal, Protocol

from tomd_datasets.errors import SourceError, SourceNotFoundError
from tomd_datasets.sources._ros1 import is_ros1_bag
from tomd_datasets.sources.records import BadRows, Sample, Stream
from tomd_datasets.sources.topicmap import TopicInfo, TopicMap

__all__ = ["Source", "SourceSpec", "check_unique_names", "discover_sources", "open_source"]

_BAG_SUFFIXES = {".bag", ".mcap", ".db3"}


class Source(Protocol):
    """A recording opened for reading (a context manager; see BagSource, ReleasedSource).

    ``topics`` is everything the recording holds; ``resolved`` the streams the
    topic map found among them, however few; ``ambiguous`` the streams with
    several candidate topics (empty unless opened with ``keep_ambiguous``,
    which only bags can need). Opening asks for no stream:
    :meth:`check_required` is for callers that need the map's required ones.
    ``skipped_rows``: per file, the unreadable rows a released folder opened
    with ``bad_rows="skip"`` left out, and the first one's cause (a bag's
    damaged messages are left out by frame assembly instead: always empty).
    """

    name: str
    topic_map: TopicMap
    topics: list[TopicInfo]
    resolved: dict[Stream, TopicInfo]
    ambiguous: dict[Stream, tuple[TopicInfo, ...]]
    skipped_rows: dict[str, tuple[int, str]]

    def __enter__(self) -> Source: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def check_required(self) -> None: ...

    def time_span(self) -> tuple[int, int]: ...

    def scan(self) -> Iterator[tuple[str, int, Sample | None]]: ...

    def samples(
        self,
        streams: Sequence[Stream] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[Sample]: ...


@dataclass(frozen=True)
class SourceSpec:
    """One sequence to read: its kind, its path(s) and its name.

    ``paths`` has several entries only for a ROS1 recording split into parts.
    """

    kind: Literal["bag", "released"]
    paths: tuple[Path, ...]
    name: str


def _is_ros2_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def discover_sources(
    paths: Sequence[str | Path], topic_map: TopicMap | None = None
) -> list[SourceSpec]:
    """Expand command-line paths into sequences.

    A path may be a bag (``.bag``, ``.mcap``, ``.db3``), a ROS2 bag folder (with
    ``metadata.yaml``), a released sequence folder, or a folder holding any of
    these (searched one and two levels deep, e.g. ``TOMD/`` or ``OUT/bags``).

    Raises:
        SourceNotFoundError: a path does not exist or holds no recording.
    """
    out: list[SourceSpec] = []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise SourceNotFoundError(f"{p}: no such file or folder")
        found = _classify(p, topic_map)
        if not found:
            for child in sorted(p.iterdir()) if p.is_dir() else []:
                found += _classify(child, topic_map)
                if child.is_dir() and not _classify(child, topic_map):
                    for grand in sorted(child.iterdir()):
                        found += _classify(grand, topic_map)
        if not found:
            raise SourceNotFoundError(
                f"{p}: holds no bag (.bag, .mcap, ROS2 folder) and no released sequence folder "
                "(with Images/ or Pointclouds/)"
            )
        out += found
    return out


def check_unique_names(specs: Sequence[SourceSpec]) -> None:
    """Refuse two sources of one sequence name (a bag and its released copy, say).

    Conversion calls this: the same sequence twice would duplicate every frame.

    Raises:
        SourceError: naming the sequence and both paths.
    """
    seen: dict[str, SourceSpec] = {}
    for s in specs:
        if s.name in seen:
            raise SourceError(
                f"two sources share the sequence name {s.name!r} ({seen[s.name].paths[0]} and "
                f"{s.paths[0]}); convert one of them, or rename one"
            )
        seen[s.name] = s


def _classify(p: Path, topic_map: TopicMap | None) -> list[SourceSpec]:
    # heavy: cv2 and rosbags (the readers), not for code that only needs Stream or TopicMap
    from tomd_datasets.sources.released import is_released_sequence

    if p.is_file() and p.suffix.lower() in _BAG_SUFFIXES:
        return [SourceSpec("bag", (p,), p.stem)]
    if p.is_file() and p.name.endswith(".bag.active") and is_ros1_bag(p):
        # a recording that was never closed: readable after salvage
        return [SourceSpec("bag", (p,), p.name[: -len(".bag.active")])]
    if _is_ros2_dir(p):
        return [SourceSpec("bag", (p,), p.name)]
    if is_released_sequence(p, topic_map):
        return [SourceSpec("released", (p,), p.name)]
    return []


def open_source(
    spec: SourceSpec | str | Path,
    topic_map: TopicMap | None = None,
    *,
    streams: Sequence[Stream] | None = None,
    keep_ambiguous: bool = False,
    bad_rows: BadRows = "error",
) -> Source:
    """An unopened source for ``spec`` (use it in a ``with`` block).

    Any readable recording opens, whatever streams it has (a LiDAR-only bag, an
    IMU + GNSS bag); ``source.check_required()`` refuses one without the streams
    the topic map marks required. A bag with several candidate topics for one
    stream is refused on enter unless ``keep_ambiguous`` (see :class:`BagSource`).
    ``bad_rows="skip"``: a released folder's unreadable CSV rows are left out
    (``skipped_rows``), not refused.

    Raises:
        SourceNotFoundError: ``spec`` is a path that holds no single recording.
    """
    if not isinstance(spec, SourceSpec):
        specs = discover_sources([spec], topic_map)
        if len(specs) != 1:
            raise SourceNotFoundError(f"{spec}: holds {len(specs)} sequences; name one of them")
        spec = specs[0]
    # heavy: each reader imports its own (rosbags for bags, cv2 for both), only when used
    if spec.kind == "bag":
        from tomd_datasets.sources.rosbag import BagSource

        return BagSource(spec.paths, topic_map, streams=streams, keep_ambiguous=keep_ambiguous)
    from tomd_datasets.sources.released import ReleasedSource

    return ReleasedSource(spec.paths[0], topic_map, streams=streams, bad_rows=bad_rows)
