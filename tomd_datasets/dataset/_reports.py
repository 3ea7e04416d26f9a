"""The work folder's records, typed: ``plan.json`` and the shard reports (one reader, one writer).

``tomd convert`` writes the plan (:class:`PlanRecord`) before any shard runs
and each shard's report (:class:`ShardRecord`) when the shard is finished;
``tomd convert --publish`` reads nothing else. Both are JSON written with
sorted keys; their readers check the format version (the plan) and every
field, naming the file: a damaged record is an error with a cause, never a
traceback. A shard report that does not parse is the mark of an unfinished
shard (:func:`~.shard.read_report` returns ``None`` for it).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tomd_datasets._fields import Fields, load_json_object
from tomd_datasets._io import atomic_write_text
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import FormatVersionError, RecordError
from tomd_datasets.dataset._info import FileEntry, SourceEntry, file_counts
from tomd_datasets.frames import FrameReport

__all__ = ["PLAN_FILE", "Piece", "PlanRecord", "PlanShard", "PlanSource", "ShardRecord"]

#: File of the plan inside the work folder.
PLAN_FILE = "plan.json"


def _dumps(data: Mapping[str, Any]) -> str:
    return json.dumps(data, indent=1, sort_keys=True) + "\n"


@dataclass(frozen=True)
class PlanSource:
    """A planned sequence as ``tomd_info.json`` records it, plus its annotation files."""

    entry: SourceEntry
    annotation_files: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {**self.entry.to_json(), "annotation_files": list(self.annotation_files)}

    @staticmethod
    def from_fields(f: Fields) -> PlanSource:
        return PlanSource(SourceEntry.from_fields(f), f.texts("annotation_files"))


@dataclass(frozen=True)
class PlanShard:
    """A planned shard: its number, sequence, window and LiDAR frames."""

    index: int
    sequence: str
    window: int
    frames: int

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "sequence": self.sequence,
            "window": self.window,
            "frames": self.frames,
        }

    @staticmethod
    def from_fields(f: Fields) -> PlanShard:
        return PlanShard(
            f.integer("index"), f.text("sequence"), f.integer("window"), f.integer("frames")
        )


@dataclass(frozen=True)
class PlanRecord:
    """``plan.json``: what the publish step needs of the plan (see :mod:`.plan`)."""

    format_version: str
    fingerprint: str
    settings: Mapping[str, Any]
    configs: tuple[str, ...]
    explicit_configs: bool
    empty_splits: str
    by_sequence: Mapping[str, int] | None
    omitted: Mapping[str, str]
    sources: tuple[PlanSource, ...]
    shards: tuple[PlanShard, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "format_version": self.format_version,
            "fingerprint": self.fingerprint,
            "settings": dict(self.settings),
            "configs": list(self.configs),
            "explicit_configs": self.explicit_configs,
            "empty_splits": self.empty_splits,
            "by_sequence": None if self.by_sequence is None else dict(self.by_sequence),
            "omitted": dict(self.omitted),
            "sources": [s.to_json() for s in self.sources],
            "shards": [s.to_json() for s in self.shards],
        }

    def dumps(self) -> str:
        return _dumps(self.to_json())

    def write(self, work: Path) -> Path:
        """Write ``work/plan.json`` (atomically, and only when its text changes)."""
        path = work / PLAN_FILE
        text = self.dumps()
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            atomic_write_text(path, text)
        return path

    @staticmethod
    def read(work: Path) -> PlanRecord:
        """The ``plan.json`` of a work folder.

        Raises:
            DatasetError: it is missing or does not parse (naming the file).
            FormatVersionError: written by a release of another format version.
            RecordError: a field is missing or malformed (naming it).
        """
        path = work / PLAN_FILE
        hint = " (run tomd convert SOURCES first)"
        data = load_json_object(path, "conversion plan", RecordError, hint)
        if data.get("format_version") != schema.FORMAT_VERSION:
            raise FormatVersionError(
                f"{path}: plan of another format version ({data.get('format_version')!r}); "
                "rerun tomd convert with this release"
            )
        return _plan_from_fields(Fields(data, str(path), RecordError))


def _plan_from_fields(f: Fields) -> PlanRecord:
    assign = f.data.get("by_sequence")
    return PlanRecord(
        format_version=f.text("format_version"),
        fingerprint=f.text("fingerprint"),
        settings=f.open("settings"),
        configs=f.texts("configs"),
        explicit_configs=f.flag("explicit_configs"),
        empty_splits=f.text("empty_splits"),
        by_sequence=None if assign is None else f.counts("by_sequence"),
        omitted=f.labels("omitted"),
        sources=tuple(PlanSource.from_fields(s) for s in f.objects("sources")),
        shards=tuple(PlanShard.from_fields(s) for s in f.objects("shards")),
    )


@dataclass(frozen=True)
class Piece:
    """One Parquet file a shard wrote: where, its sha256 and size, rows, and whose rows."""

    path: str
    entry: FileEntry

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, **self.entry.to_json()}

    @staticmethod
    def from_fields(f: Fields) -> Piece:
        return Piece(f.text("path"), FileEntry.from_fields(f))


def _frames_from_fields(f: Fields) -> FrameReport:
    decodes: dict[str, dict[str, Any]] = {}
    for k, d in f.obj("decodes").entries() if f.has("decodes") else []:
        decodes[k] = {"ok": d.integer("ok"), "failed": d.integer("failed")}
        decodes[k]["first"] = d.opt_text("first")
    return FrameReport(
        f.text("source"),
        read=f.integer("lidar_read"),
        kept=f.integer("kept"),
        dropped=f.counts("dropped"),
        missing=f.counts("missing_optional"),
        messages=f.counts("messages"),
        decode_errors=list(f.texts("decode_errors")),
        decodes=decodes,
        dropped_files=file_counts(f, "dropped_files"),
        skipped=file_counts(f, "skipped"),
    )


@dataclass(frozen=True)
class ShardRecord:
    """A finished shard's report: its books, the annotations it matched, and its files."""

    shard: int
    sequence: str
    window: int
    rows: int
    frames: FrameReport
    matched_annotations: tuple[str, ...]
    pieces: tuple[Piece, ...]
    pass_through: Mapping[str, int]

    def to_json(self) -> dict[str, Any]:
        return {
            "shard": self.shard,
            "sequence": self.sequence,
            "rows": self.rows,
            "frames": self.frames.to_dict(),
            "matched_annotations": sorted(self.matched_annotations),
            "pieces": [p.to_json() for p in self.pieces],
            "pass_through": dict(sorted(self.pass_through.items())),
            "window": self.window,
        }

    def write(self, path: Path) -> None:
        """Write the report atomically (its existence marks the shard finished)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, _dumps(self.to_json()))

    @staticmethod
    def read(path: Path) -> ShardRecord:
        """A shard report.

        Raises:
            RecordError: it is missing, does not parse, or a field is malformed.
        """
        f = Fields(load_json_object(path, "shard report", RecordError), str(path), RecordError)
        return ShardRecord(
            shard=f.integer("shard"),
            sequence=f.text("sequence"),
            window=f.integer("window"),
            rows=f.integer("rows"),
            frames=_frames_from_fields(f.obj("frames")),
            matched_annotations=f.texts("matched_annotations"),
            pieces=tuple(Piece.from_fields(p) for p in f.objects("pieces")),
            pass_through=f.counts("pass_through"),
        )
