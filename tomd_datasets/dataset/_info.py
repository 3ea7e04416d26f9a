"""``tomd_info.json`` as a typed record: one reader (:meth:`DatasetInfo.read`), one writer.

The file a conversion publishes beside its card: what was converted, with
which settings, the books of every sequence, the configs' splits and every
data file's size and sha256. :meth:`DatasetInfo.from_json` checks the format
version (:func:`~.loading.check_format_version`) and every field it types,
naming the file and the field; :meth:`DatasetInfo.to_json` writes the same
keys in the same order as every release of format 2, so published
repositories and their hashes stay as they are. ``settings`` stays an open
object (it records the options of the release that wrote it).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tomd_datasets._fields import Fields
from tomd_datasets._io import atomic_write_text
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import RecordError

__all__ = [
    "Accounting",
    "AnnotationCount",
    "ConfigEntry",
    "DatasetInfo",
    "DecodeTally",
    "FileEntry",
    "PassThrough",
    "SourceEntry",
    "SplitEntry",
    "file_counts",
]


@dataclass(frozen=True)
class SourceEntry:
    """One converted sequence: its files (names only), calibration and annotation folder."""

    sequence: str
    kind: str
    files: tuple[str, ...]
    calibration: str
    image_size: tuple[int, int]
    annotations: str | None

    def to_json(self) -> dict[str, Any]:
        """Keys sorted, as ``plan.json`` (where the entry comes from) holds them."""
        return {
            "annotations": self.annotations,
            "calibration": self.calibration,
            "files": list(self.files),
            "image_size": list(self.image_size),
            "kind": self.kind,
            "sequence": self.sequence,
        }

    @staticmethod
    def from_fields(f: Fields) -> SourceEntry:
        w, h = _pair(f, "image_size")
        return SourceEntry(
            f.text("sequence"),
            f.text("kind"),
            f.texts("files"),
            f.text("calibration"),
            (w, h),
            f.opt_text("annotations"),
        )


def _pair(f: Fields, key: str) -> tuple[int, int]:
    values = f.integers(key)
    if len(values) != 2:
        raise f.fail(key, f"should be [width, height], not {list(values)}")
    return values[0], values[1]


@dataclass(frozen=True)
class DecodeTally:
    """Decodes of one stream: those that worked, failed, and the first failure."""

    ok: int
    failed: int
    first: str | None

    def to_json(self) -> dict[str, Any]:
        return {"ok": self.ok, "failed": self.failed, "first": self.first}

    @staticmethod
    def from_fields(f: Fields) -> DecodeTally:
        return DecodeTally(f.integer("ok"), f.integer("failed"), f.opt_text("first"))


@dataclass(frozen=True)
class AnnotationCount:
    """A sequence's annotation files: read, matched to a frame, and the names of the rest."""

    read: int
    matched: int
    unmatched: tuple[str, ...]
    unreadable: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "read": self.read,
            "matched": self.matched,
            "unmatched": list(self.unmatched),
            "unreadable": list(self.unreadable),
        }

    @staticmethod
    def from_fields(f: Fields) -> AnnotationCount:
        return AnnotationCount(
            f.integer("read"), f.integer("matched"), f.texts("unmatched"), f.texts("unreadable")
        )


def file_counts(f: Fields, key: str) -> dict[str, dict[str, int]]:
    """A tally by reason and file (``dropped_files``, ``skipped``); empty where absent."""
    if not f.has(key):
        return {}
    books = f.obj(key)
    return {reason: books.counts(reason) for reason in books.data}


@dataclass(frozen=True)
class Accounting:
    """The books of one sequence: ``kept + sum(dropped) == lidar_read``, rows and annotations.

    ``dropped_files`` counts the dropped frames again by reason and file (a
    released folder's file relative to it, or a bag's topic); ``skipped`` the
    rows and messages left out by ``--bad-rows skip``, by reason and file. Both
    are written only where not empty, so a conversion without drops writes the
    same file as releases before them.
    """

    source: str
    lidar_read: int
    kept: int
    dropped: Mapping[str, int]
    missing_optional: Mapping[str, int]
    messages: Mapping[str, int]
    decode_errors: tuple[str, ...]
    decodes: Mapping[str, DecodeTally]
    rows: int
    annotations: AnnotationCount
    dropped_files: Mapping[str, Mapping[str, int]] = field(default_factory=dict)
    skipped: Mapping[str, Mapping[str, int]] = field(default_factory=dict)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    @property
    def balances(self) -> bool:
        return self.kept + self.dropped_total == self.lidar_read

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "source": self.source,
            "lidar_read": self.lidar_read,
            "kept": self.kept,
            "dropped": dict(self.dropped),
            "missing_optional": dict(self.missing_optional),
            "messages": dict(self.messages),
            "decode_errors": list(self.decode_errors),
            "decodes": {k: v.to_json() for k, v in self.decodes.items()},
            "rows": self.rows,
            "annotations": self.annotations.to_json(),
        }
        for key, books in (("dropped_files", self.dropped_files), ("skipped", self.skipped)):
            if books:
                out[key] = {r: dict(files) for r, files in books.items()}
        return out

    @staticmethod
    def from_fields(f: Fields) -> Accounting:
        decodes = f.obj("decodes").entries() if f.has("decodes") else []
        return Accounting(
            f.text("source"),
            f.integer("lidar_read"),
            f.integer("kept"),
            f.counts("dropped"),
            f.counts("missing_optional"),
            f.counts("messages"),
            f.texts("decode_errors"),
            {k: DecodeTally.from_fields(v) for k, v in decodes},
            f.integer("rows"),
            AnnotationCount.from_fields(f.obj("annotations")),
            file_counts(f, "dropped_files"),
            file_counts(f, "skipped"),
        )


@dataclass(frozen=True)
class FileEntry:
    """One data file: its sha256, size, rows, decoded size, and whose rows it holds."""

    sha256: str
    bytes: int
    rows: int
    num_bytes: int
    sequence: str
    window: int
    group: str

    @property
    def labelled(self) -> bool:
        return self.group != schema.UNLABELLED

    def to_json(self) -> dict[str, Any]:
        return {
            "sha256": self.sha256,
            "bytes": self.bytes,
            "rows": self.rows,
            "num_bytes": self.num_bytes,
            "sequence": self.sequence,
            "window": self.window,
            "group": self.group,
        }

    @staticmethod
    def from_fields(f: Fields) -> FileEntry:
        return FileEntry(
            f.text("sha256"),
            f.integer("bytes"),
            f.integer("rows"),
            f.integer("num_bytes"),
            f.text("sequence"),
            f.integer("window"),
            f.text("group"),
        )


@dataclass(frozen=True)
class SplitEntry:
    """A split: its ``data_files`` patterns, the files they match, rows and decoded bytes."""

    patterns: tuple[str, ...]
    files: tuple[str, ...]
    num_examples: int
    num_bytes: int

    def to_json(self) -> dict[str, Any]:
        return {
            "patterns": list(self.patterns),
            "files": list(self.files),
            "num_examples": self.num_examples,
            "num_bytes": self.num_bytes,
        }

    @staticmethod
    def from_fields(f: Fields) -> SplitEntry:
        return SplitEntry(
            f.texts("patterns"), f.texts("files"), f.integer("num_examples"), f.integer("num_bytes")
        )


@dataclass(frozen=True)
class ConfigEntry:
    """A config: its splits (in card order), notes, and sizes summed over its files."""

    splits: Mapping[str, SplitEntry]
    notes: tuple[str, ...]
    download_size: int
    dataset_size: int

    def to_json(self) -> dict[str, Any]:
        return {
            "splits": {k: v.to_json() for k, v in self.splits.items()},
            "notes": list(self.notes),
            "download_size": self.download_size,
            "dataset_size": self.dataset_size,
        }

    @staticmethod
    def from_fields(f: Fields) -> ConfigEntry:
        return ConfigEntry(
            {k: SplitEntry.from_fields(v) for k, v in f.obj("splits").entries()},
            f.texts("notes"),
            f.integer("download_size"),
            f.integer("dataset_size"),
        )


@dataclass(frozen=True)
class PassThrough:
    """Images stored (``left``, ``right``) and those stored as their own encoded bytes."""

    stored: Mapping[str, int]
    passed: Mapping[str, int]

    def to_json(self) -> dict[str, Any]:
        return {"stored": dict(self.stored), "passed": dict(self.passed)}

    @staticmethod
    def from_fields(f: Fields) -> PassThrough:
        return PassThrough(f.counts("stored"), f.counts("passed"))


@dataclass(frozen=True)
class DatasetInfo:
    """``tomd_info.json``: see the module docstring; field order is the file's key order."""

    format_version: str
    requires: str
    writer: str
    fingerprint: str
    settings: Mapping[str, Any]
    sources: tuple[SourceEntry, ...]
    accounting: Mapping[str, Accounting]
    pass_through: PassThrough | None
    configs: Mapping[str, ConfigEntry]
    default_config: str
    omitted: Mapping[str, str]
    files: Mapping[str, FileEntry]
    notes: tuple[str, ...] = field(default=())

    @property
    def sequences(self) -> list[str]:
        return [s.sequence for s in self.sources]

    @property
    def max_depth_m(self) -> float:
        """Largest dense depth written (``settings.max_depth_m``; 100 m before it was recorded)."""
        return float(self.settings.get("max_depth_m", 100.0))

    def split(self, config: str, split: str) -> SplitEntry | None:
        c = self.configs.get(config)
        return None if c is None else c.splits.get(split)

    def to_json(self) -> dict[str, Any]:
        """The file's object (the writer's only shape)."""
        out: dict[str, Any] = {
            "format_version": self.format_version,
            "requires": self.requires,
            "writer": self.writer,
            "fingerprint": self.fingerprint,
            "settings": dict(self.settings),
            "sources": [s.to_json() for s in self.sources],
            "accounting": {k: v.to_json() for k, v in self.accounting.items()},
        }
        if self.pass_through is not None:
            out["pass_through"] = self.pass_through.to_json()
        out["configs"] = {k: v.to_json() for k, v in self.configs.items()}
        out["default_config"] = self.default_config
        out["omitted"] = dict(self.omitted)
        out["files"] = {k: v.to_json() for k, v in self.files.items()}
        if self.notes:
            out["notes"] = list(self.notes)
        return out

    def dumps(self) -> str:
        """The file's text, byte for byte as every release of format 2 writes it."""
        return json.dumps(self.to_json(), indent=1) + "\n"

    def write(self, folder: Path) -> Path:
        """Write ``folder/tomd_info.json`` atomically; returns its path."""
        path = folder / schema.INFO_FILE
        atomic_write_text(path, self.dumps())
        return path

    @staticmethod
    def from_json(data: object, where: str) -> DatasetInfo:
        """The record of a parsed ``tomd_info.json``; ``where`` names it in errors.

        Raises:
            FormatVersionError: no valid format version, or one this release cannot read.
            RecordError: a field is missing or has the wrong type (naming it).
        """
        if not isinstance(data, dict):
            raise RecordError(f"{where}: {schema.INFO_FILE} is not a JSON object")
        # heavy: the loader (huggingface_hub's downloads), not for a conversion's own record
        from tomd_datasets.dataset.loading import check_format_version

        check_format_version(data, where)
        return _info_from_fields(Fields(data, f"{where} ({schema.INFO_FILE})", RecordError))

    @staticmethod
    def read(path: str | Path, *, revision: str | None = None) -> DatasetInfo:
        """The ``tomd_info.json`` of a local folder or Hub repository, checked.

        Raises:
            RepositoryNotFoundError: no such folder / repository, or no ``tomd_info.json``.
            FormatVersionError, RecordError: as :meth:`from_json`.
        """
        from tomd_datasets.dataset.loading import read_info  # heavy: as from_json

        try:
            data = read_info(path, revision=revision)
        except ValueError as err:  # json.JSONDecodeError
            raise RecordError(f"{path}: {schema.INFO_FILE} does not parse ({err})") from err
        return DatasetInfo.from_json(data, str(path))


def _info_from_fields(f: Fields) -> DatasetInfo:
    pass_through = f.opt_obj("pass_through")
    notes = f.texts("notes") if f.has("notes") else ()
    return DatasetInfo(
        format_version=f.text("format_version"),
        requires=f.text("requires"),
        writer=f.text("writer"),
        fingerprint=f.text("fingerprint"),
        settings=f.open("settings"),
        sources=tuple(SourceEntry.from_fields(s) for s in f.objects("sources")),
        accounting={k: Accounting.from_fields(v) for k, v in f.obj("accounting").entries()},
        pass_through=None if pass_through is None else PassThrough.from_fields(pass_through),
        configs={k: ConfigEntry.from_fields(v) for k, v in f.obj("configs").entries()},
        default_config=f.text("default_config"),
        omitted=f.labels("omitted"),
        files={k: FileEntry.from_fields(v) for k, v in f.obj("files").entries()},
        notes=notes,
    )
