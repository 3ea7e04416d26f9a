"""``tomd convert``, step 3: gather the shard reports and publish the repository.

Publishing reads only the work folder (``plan.json``, the shard reports and
the staged ``data/`` tree), so ``tomd convert --publish DIR`` can finish a
conversion whose shards ran anywhere. It

1. checks that every planned shard is finished: its report is there and so
   are its files, with the recorded sizes (a report whose files are missing or
   short, as when a node's report reached shared storage before its files,
   is an unfinished shard);
2. verifies every file's sha256 against its report: a file that differs
   names its shard and the ``--shard I/N`` that redoes it, and nothing is
   published;
3. sums the accounting per sequence (kept + dropped = read, checked) and the
   annotations matched;
4. builds every config's splits as sets of the same files (see
   :mod:`.schema`), refusing or omitting empty splits as asked;
5. replaces the card by :data:`~.schema.INCOMPLETE_CARD`, moves the staged
   files into ``data/`` one by one and removes what else is there (an
   earlier conversion's), then writes ``tomd_info.json``, ``croissant.json``
   and, last, the card.
   ``datasets`` reads nothing until the card exists, so an interrupted
   publish leaves nothing half-readable, and a rerun finishes it (each file
   is found staged or already moved, and verified where it is).

Nothing written depends on the engine, the number of processes or the
order in which shards finished: the output is byte-identical.
"""

from __future__ import annotations

import fnmatch
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tomd_datasets._io import atomic_write_text
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import EmptySplitError, IntegrityError, NoAnnotationsError
from tomd_datasets.dataset._info import (
    Accounting,
    AnnotationCount,
    ConfigEntry,
    DatasetInfo,
    DecodeTally,
    FileEntry,
    PassThrough,
    SplitEntry,
)
from tomd_datasets.dataset._integrity import Mismatch, Recorded, find_mismatches
from tomd_datasets.dataset._reports import PLAN_FILE, PlanRecord, PlanSource, ShardRecord
from tomd_datasets.dataset.shard import read_report, report_path, shard_files
from tomd_datasets.errors import DatasetError, TomdError
from tomd_datasets.frames import FrameReport
from tomd_datasets.timestamps import parse_timestamp

__all__ = ["build_info", "find_work", "publish", "read_plan"]

Files = Mapping[str, FileEntry]


def read_plan(work: Path) -> PlanRecord:
    """The ``plan.json`` of a work folder (:meth:`PlanRecord.read`).

    Raises:
        DatasetError: it is missing, does not parse, is of another format
            version or has a malformed field, naming the file.
    """
    return PlanRecord.read(work)


def find_work(out: Path) -> Path:
    """The one work folder under ``out/.tomd-work`` that holds a plan.

    Raises:
        DatasetError: none, or several (naming them).
    """
    root = out / schema.WORK_DIR
    found = sorted(p.parent for p in root.glob(f"*/{PLAN_FILE}")) if root.is_dir() else []
    if not found:
        raise DatasetError(
            f"{out}: no conversion to publish (no {schema.WORK_DIR}/*/{PLAN_FILE}); run "
            "tomd convert SOURCES --out DIR [--shard I/N] first"
        )
    if len(found) > 1:
        raise DatasetError(
            f"{out}: several conversions in {schema.WORK_DIR} "
            f"({', '.join(p.name for p in found)}); remove all but one"
        )
    return found[0]


def _annotation_count(src: PlanSource, matched: set[str]) -> AnnotationCount:
    unreadable, unmatched = [], []
    for f in src.annotation_files:
        if f in matched:
            continue
        try:
            parse_timestamp(Path(f).stem)
        except TomdError:
            unreadable.append(Path(f).name)
        else:
            unmatched.append(Path(f).name)
    return AnnotationCount(
        len(src.annotation_files), len(matched), tuple(unmatched), tuple(unreadable)
    )


def _books(total: FrameReport, rows: int, annotations: AnnotationCount) -> Accounting:
    return Accounting(
        source=total.source,
        lidar_read=total.read,
        kept=total.kept,
        dropped=dict(sorted(total.dropped.items())),
        missing_optional=dict(sorted(total.missing.items())),
        messages=dict(sorted(total.messages.items())),
        decode_errors=tuple(total.decode_errors),
        decodes={
            k: DecodeTally(int(v["ok"]), int(v["failed"]), v["first"])
            for k, v in sorted(total.decodes.items())
        },
        rows=rows,
        annotations=annotations,
        dropped_files=total.dropped_files,
        skipped=total.skipped,
    )


def _accounting(plan: PlanRecord, reports: Sequence[ShardRecord]) -> dict[str, Accounting]:
    out: dict[str, Accounting] = {}
    for src in plan.sources:
        name = src.entry.sequence
        mine = [r for r in reports if r.sequence == name]
        total = FrameReport(name)
        for r in mine:
            total = total.merge(r.frames)
        total.check()
        matched = {m for r in mine for m in r.matched_annotations}
        out[name] = _books(total, sum(r.rows for r in mine), _annotation_count(src, matched))
    return out


def _split(files: Files, patterns: list[str]) -> SplitEntry:
    """A split over the files matching ``patterns`` (the card's ``data_files``)."""
    mine = sorted(p for p in files if any(fnmatch.fnmatchcase(p, g) for g in patterns))
    return SplitEntry(
        patterns=tuple(patterns),
        files=tuple(mine),
        num_examples=sum(files[p].rows for p in mine),
        num_bytes=sum(files[p].num_bytes for p in mine),
    )


def _nonempty(files: Files, candidates: list[str]) -> list[str]:
    """The patterns that match at least one file (datasets refuses empty ones)."""
    return [g for g in candidates if any(fnmatch.fnmatchcase(p, g) for p in files)]


@dataclass
class _Config:
    """A config being built: its splits in card order and its notes."""

    splits: dict[str, SplitEntry] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def entry(self, files: Files) -> ConfigEntry:
        mine = sorted({p for s in self.splits.values() for p in s.files})
        return ConfigEntry(
            splits=dict(self.splits),
            notes=tuple(self.notes),
            download_size=sum(files[p].bytes for p in mine),
            dataset_size=sum(files[p].num_bytes for p in mine),
        )


def _lux_splits(
    config: str, files: Files, sequences: list[str] | None, policy: str, c: _Config
) -> None:
    """``test_low`` / ``test_medium`` / ``test_high`` of a config (and the unknown note)."""

    def globs(level: str) -> list[str]:
        if sequences is None:
            return [schema.piece_glob(None, schema.labelled_group(schema.TEST, level))]
        return [schema.piece_glob(s, level) for s in sequences]

    for level in schema.ILLUMINATION_NAMES:
        name = schema.TEST_GROUPS[level]
        pats = _nonempty(files, globs(level))
        if pats:
            c.splits[name] = _split(files, pats)
            continue
        msg = f"{config}: no test frame has {level} illumination, so {name} would be empty"
        if policy == "error":
            raise EmptySplitError(msg + "; pass --empty-splits omit to leave the split out")
        c.notes.append(msg + "; split omitted")
    unknown = _split(files, _nonempty(files, globs(schema.UNKNOWN_LEVEL)))
    if unknown.num_examples:
        c.notes.append(
            f"{config}: {unknown.num_examples} test frames have no lux reading: they are in "
            "test but in no test_low/medium/high split"
        )


def _annotated(plan: PlanRecord, files: Files) -> _Config:
    c = _Config()
    for split in schema.SPLITS:
        sp = _split(files, _nonempty(files, [schema.piece_glob(None, split)]))
        if not sp.num_examples:
            raise EmptySplitError(
                f"annotated: {split} has no frame left after assembly (its labelled frames "
                f"were dropped; see the accounting in {schema.INFO_FILE})"
            )
        c.splits[split] = sp
    _lux_splits(schema.ANNOTATED, files, None, plan.empty_splits, c)
    return c


def _annotated_by_sequence(assign: Mapping[str, int], files: Files) -> _Config:
    c = _Config()
    for k, split in enumerate(schema.SPLITS):
        members = sorted(s for s, a in assign.items() if a == k)
        c.notes.append(f"annotated_by_sequence: {split} = {', '.join(members)}")
        pats = _nonempty(files, [schema.piece_glob(s, r) for s in members for r in schema.SPLITS])
        sp = _split(files, pats)
        if not sp.num_examples:
            raise EmptySplitError(
                f"annotated_by_sequence: {split} ({', '.join(members)}) has no frame left "
                f"after assembly (see the accounting in {schema.INFO_FILE})"
            )
        c.splits[split] = sp
    test = sorted(s for s, a in assign.items() if a == 2)
    # whole sequences cannot be balanced by lux: empty lux splits are omitted
    _lux_splits(schema.ANNOTATED_BY_SEQUENCE, files, test, "omit", c)
    return c


def _sequences(plan: PlanRecord, files: Files) -> _Config:
    c = _Config()
    for src in plan.sources:
        name = src.entry.sequence
        pats = _nonempty(files, [schema.piece_glob(name, "")])
        if not pats:
            raise EmptySplitError(
                f"sequences: {name} has no frame left after assembly, so its split would "
                f"be empty (see the accounting in {schema.INFO_FILE} or run tomd inspect)"
            )
        c.splits[schema.split_name(name)] = _split(files, pats)
    return c


def _configs(plan: PlanRecord, files: Files) -> dict[str, ConfigEntry]:
    wanted = plan.configs
    labelled = [p for p, f in files.items() if f.labelled]
    if any(c in wanted for c in (schema.ANNOTATED, schema.ANNOTATED_BY_SEQUENCE)) and not labelled:
        raise NoAnnotationsError(
            "no frame matched an annotation: the annotated configs need labelled frames "
            "(annotations are named by the left image's or LiDAR's timestamp in ns); "
            "pass --annotations DIR, or --configs sequences to convert without labels"
        )
    configs: dict[str, _Config] = {}
    if schema.ANNOTATED in wanted:
        configs[schema.ANNOTATED] = _annotated(plan, files)
    if schema.ANNOTATED_BY_SEQUENCE in wanted and plan.by_sequence is not None:
        configs[schema.ANNOTATED_BY_SEQUENCE] = _annotated_by_sequence(plan.by_sequence, files)
    if schema.SEQUENCES in wanted:
        configs[schema.SEQUENCES] = _sequences(plan, files)
    return {c: configs[c].entry(files) for c in schema.CONFIGS if c in configs}


def _pass_through(reports: Sequence[ShardRecord]) -> PassThrough:
    stored = {schema.LEFT: sum(r.rows for r in reports), schema.RIGHT: 0}
    passed = {schema.LEFT: 0, schema.RIGHT: 0}
    for r in reports:
        for col in (schema.LEFT, schema.RIGHT):
            passed[col] += int(r.pass_through.get(col, 0))
        stored[schema.RIGHT] += int(r.pass_through.get(f"{schema.RIGHT}_stored", 0))
    return PassThrough(stored, passed)


def build_info(plan: PlanRecord, reports: Sequence[ShardRecord], version: str) -> DatasetInfo:
    """``tomd_info.json`` of a finished conversion, from its plan and shard reports."""
    files = dict(sorted((p.path, p.entry) for r in reports for p in r.pieces))
    configs = _configs(plan, files)
    return DatasetInfo(
        format_version=schema.FORMAT_VERSION,
        requires=schema.REQUIRES,
        writer=f"tomd-datasets {version}",
        fingerprint=plan.fingerprint,
        settings=plan.settings,
        sources=tuple(s.entry for s in plan.sources),
        accounting=_accounting(plan, reports),
        pass_through=_pass_through(reports),
        configs=configs,
        default_config=schema.ANNOTATED if schema.ANNOTATED in configs else next(iter(configs)),
        omitted=dict(plan.omitted),
        files=files,
    )


def _rerun(out: Path, shards: list[int], total: int) -> str:
    """How to run exactly ``shards`` (sorted) again: ``--shard I/N`` with N the shard count."""
    cmd = f"tomd convert SOURCES --out {out} --shard"
    if len(shards) == 1:
        return f"rerun that shard ({cmd} {shards[0]}/{total})"
    listed = ", ".join(map(str, shards[:8])) + ("..." if len(shards) > 8 else "")
    return f"rerun those shards ({cmd} I/{total} for I in {listed})"


def _finished(out: Path, work: Path, plan: PlanRecord) -> list[tuple[ShardRecord, list[Recorded]]]:
    """Every planned shard's report and files; raises unless all are there at their sizes."""
    shards = [s.index for s in plan.shards]
    found: list[tuple[ShardRecord, list[Recorded]]] = []
    unfinished: dict[int, str] = {}
    for i in shards:
        report = read_report(work, i)
        if report is None:
            exists = report_path(work, i).exists()
            unfinished[i] = f"shard {i}'s report {'does not parse' if exists else 'is missing'}"
            continue
        files = shard_files(work, report.pieces)
        short = [m for m in find_mismatches(files, digest=False) if m.unfinished]
        if short:
            unfinished[i] = f"shard {i}'s {short[0].file.rel} {short[0].cause('its report')}"
            continue
        found.append((report, files))
    if unfinished:
        first = min(unfinished)
        raise DatasetError(
            f"{out}: {len(unfinished)} of {len(shards)} shards are not finished (first: "
            f"{unfinished[first]}); nothing was published: "
            f"{_rerun(out, sorted(unfinished), len(shards))}, then tomd convert --publish {out}"
        )
    return found


def _verify(
    out: Path, shards: list[tuple[ShardRecord, list[Recorded]]], total: int, progress: bool
) -> None:
    """Raise :class:`IntegrityError` unless every file has the size and sha256 of its report."""
    from tqdm import tqdm

    owner = {f.rel: r.shard for r, files in shards for f in files}
    everything = [f for _, files in shards for f in files]
    nbytes = sum(f.size for f in everything)
    with tqdm(
        total=nbytes, unit="B", unit_scale=True, desc="verify", disable=not progress or None
    ) as bar:
        bad: list[Mismatch] = find_mismatches(everything, tick=bar.update)
    if not bad:
        return
    first, i = bad[0], owner[bad[0].file.rel]
    where = f"{out}: shard {i}'s {first.file.rel} {first.cause('its report')}"
    affected = sorted({owner[m.file.rel] for m in bad})
    if len(affected) > 1:
        where += f" (and files of {len(affected) - 1} more shards)"
    raise IntegrityError(
        f"{where}; nothing was published: {_rerun(out, affected, total)}, "
        f"then tomd convert --publish {out}"
    )


def _move_into_place(out: Path, work: Path, rels: list[str]) -> None:
    """Move each staged file to ``out``; remove whatever else is under ``out/data``."""
    for rel in rels:
        src = work / rel
        if src.is_file():
            dst = out / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    data = out / schema.DATA_DIR
    if not data.is_dir():
        return
    keep = set(rels)
    # deepest first, so a folder is emptied before it is removed
    for p in sorted(data.rglob("*"), reverse=True):
        if p.is_dir() and not p.is_symlink():
            if not any(p.iterdir()):
                p.rmdir()
        elif p.relative_to(out).as_posix() not in keep:
            p.unlink()


def publish(
    out: Path, work: Path, *, keep_work: bool = False, progress: bool = False
) -> DatasetInfo:
    """Publish the finished shards of ``work`` as the repository ``out``; returns the info.

    Every file is verified against its shard's report (size, then sha256)
    before anything in ``out`` changes. ``progress`` shows a bar over the
    bytes verified.

    Raises:
        DatasetError: a planned shard is not finished: no report, or a file of
            its report missing or short (naming the first and how to run them).
        IntegrityError: a file differs from its report (another size or
            sha256), naming the shard, the file and the ``--shard I/N`` to rerun.
        EmptySplitError, NoAnnotationsError: a split would be empty.
    """
    from tomd_datasets import __version__
    from tomd_datasets.dataset._card import render_card
    from tomd_datasets.dataset._croissant import render_croissant

    plan = read_plan(work)
    shards = _finished(out, work, plan)
    _verify(out, shards, len(plan.shards), progress)
    info = build_info(plan, [r for r, _ in shards], __version__)
    card = render_card(info.to_json())
    croissant = render_croissant(info)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / schema.CARD_FILE, schema.INCOMPLETE_CARD)
    _move_into_place(out, work, sorted(info.files))
    info.write(out)
    atomic_write_text(out / schema.CROISSANT_FILE, croissant)
    atomic_write_text(out / schema.CARD_FILE, card)
    if not keep_work:
        shutil.rmtree(out / schema.WORK_DIR, ignore_errors=True)
    return info
