"""``tomd convert``, step 2: one shard → its final Parquet files and its report, once.

:func:`run_shard` is a pure function of its :class:`~.builder.ShardSpec`: it
reads the shard's time window, builds the rows with the builder
(:func:`~.builder.generate_rows`, typed by :func:`~.schema.arrow_schema`)
and streams each row into the file of its group (``unlabelled`` or
``<split>-<level>``, see :mod:`.schema`). The same spec gives the same bytes
on any machine and in any process, so engines only decide where it runs.

Crash safety: files are written in a private temporary folder, moved into
the work folder's ``data/`` tree, and the shard's report (accounting, files,
sizes, sha256) is written last, atomically. A shard is finished when its
report is there *and* its files are, staged or already published, with the
recorded sizes and sha256: it is never redone. Anything else (killed before
its report, a report whose files are missing, short or corrupt: written by
another node, copied in part, damaged) is redone from scratch.

Memory stays flat: at most :data:`~.schema.ROW_GROUP_MAX_ROWS` rows (and
:data:`~.schema.ROW_GROUP_MAX_BYTES` of images) are buffered over all open
files together before a row group is written.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tomd_datasets._io import sha256_file
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import RecordError
from tomd_datasets.dataset._info import FileEntry
from tomd_datasets.dataset._integrity import Recorded, contained, find_mismatches
from tomd_datasets.dataset._reports import Piece, ShardRecord
from tomd_datasets.frames import FrameReport

if TYPE_CHECKING:
    import pyarrow as pa

    from tomd_datasets.dataset.builder import ShardReport, ShardSpec

__all__ = [
    "DATA_STAGE",
    "REPORTS",
    "TMP",
    "ShardRun",
    "read_report",
    "report_path",
    "repository",
    "run_shard",
    "shard_done",
    "shard_files",
]

#: Folders of the work folder: finished files, shard reports, unfinished shards.
DATA_STAGE = schema.DATA_DIR
REPORTS = "reports"
TMP = "tmp"


def report_path(work: Path, index: int) -> Path:
    """The report of shard ``index``: its existence marks the shard finished."""
    return work / REPORTS / f"shard-{index:05d}.json"


def repository(work: Path) -> Path:
    """The repository a work folder publishes into (``OUT/.tomd-work/ID`` → ``OUT``)."""
    return work.parent.parent


def read_report(work: Path, index: int) -> ShardRecord | None:
    """Shard ``index``'s report, or None when it is absent or does not parse (unfinished)."""
    try:
        return ShardRecord.read(report_path(work, index))
    except RecordError:  # absent; or cut short by a copy between nodes
        return None


def shard_files(work: Path, pieces: Sequence[Piece]) -> list[Recorded]:
    """A report's files as recorded, each where it is now: staged, else published, else None.

    Publishing moves the staged files into the repository one by one, so an
    interrupted publish leaves some in each place.
    """
    out = []
    for piece in pieces:
        path = contained(work, piece.path)
        if path is None or not path.is_file():
            path = contained(repository(work), piece.path)
        out.append(Recorded(piece.path, path, piece.entry.bytes, piece.entry.sha256))
    return out


def shard_done(work: Path, index: int, *, digest: bool = False) -> bool:
    """Whether shard ``index`` is finished: its report and its files as the report records.

    Sizes are always checked (a missing or short file is an unfinished shard,
    such as one whose report reached shared storage before its files did);
    ``digest`` checks the sha256 of every file too.
    """
    report = read_report(work, index)
    if report is None:
        return False
    files = shard_files(work, report.pieces)
    return not find_mismatches(files, digest=digest, workers=1)


def cdc_supported() -> bool:
    """Whether the installed pyarrow writes Parquet with content-defined chunking."""
    import inspect

    import pyarrow.parquet as pq

    try:
        return "use_content_defined_chunking" in inspect.signature(pq.ParquetWriter).parameters
    except (TypeError, ValueError):  # pragma: no cover - a signature pyarrow hides
        return False


def writer_options(arrow_schema: pa.Schema) -> dict[str, Any]:
    """Per-column Parquet options: image bytes plain, no statistics; the rest zstd + dictionary.

    Content-defined chunking (where pyarrow has it) cuts pages where the content
    says, so a re-push of a changed dataset uploads only the changed chunks
    (the Hub deduplicates by content).
    """
    import pyarrow as pa

    def leaves(prefix: str, t: pa.DataType) -> list[str]:
        if pa.types.is_struct(t):
            return [leaf for f in t for leaf in leaves(f"{prefix}.{f.name}", f.type)]
        return [prefix]

    compression: dict[str, str] = {}
    encoding: dict[str, str] = {}
    dictionary: list[str] = []
    statistics: list[str] = []
    for f in arrow_schema:
        image = f.name in schema.IMAGE_COLUMNS
        for leaf in leaves(f.name, f.type):
            if image and leaf.endswith(".bytes"):
                # already-compressed PNG/JPEG: a codec only burns CPU on every read,
                # and min/max statistics are meaningless for image bytes
                compression[leaf] = "none"
                encoding[leaf] = "PLAIN"
            else:
                compression[leaf] = "zstd"
                dictionary.append(leaf)
                statistics.append(leaf)
    out: dict[str, Any] = {
        "compression": compression,
        "column_encoding": encoding,
        "use_dictionary": dictionary,
        "write_statistics": statistics,
        "write_page_index": True,
    }
    if cdc_supported():
        out["use_content_defined_chunking"] = True
    return out


def _row_bytes(row: dict[str, Any]) -> int:
    n = 256
    for col in schema.IMAGE_COLUMNS:
        v = row.get(col)
        if v is not None and v.get("bytes") is not None:
            n += len(v["bytes"])
    return n


@dataclass
class _Written:
    """A file of a piece as written so far: its path, rows and decoded bytes."""

    path: str
    rows: int = 0
    num_bytes: int = 0


class _Piece:
    """One group's open file(s) of a shard, rolling over at :data:`~.schema.SHARD_MAX_BYTES`."""

    def __init__(self, spec: ShardSpec, group: str, tmp: Path, base: pa.Schema) -> None:
        self.spec, self.group, self.tmp, self.base = spec, group, tmp, base
        self.rows: list[dict[str, Any]] = []
        self.buffered = 0
        self.part = 0
        self.written = 0
        self.writer: Any = None
        self.done: list[_Written] = []
        self.current: _Written | None = None

    def _open(self) -> None:
        import pyarrow.parquet as pq

        rel = schema.piece_path(self.spec.sequence, self.spec.window, self.group, self.part)
        meta = dict(self.base.metadata or {})
        meta[schema.PARQUET_METADATA_KEY.encode()] = json.dumps(
            {
                "format_version": schema.FORMAT_VERSION,
                "sequence": self.spec.sequence,
                "window": self.spec.window,
                "group": self.group,
            },
            sort_keys=True,
        ).encode()
        arrow_schema = self.base.with_metadata(meta)
        path = self.tmp / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = pq.ParquetWriter(str(path), arrow_schema, **writer_options(arrow_schema))
        self.current = _Written(rel)
        self.written = 0

    def add(self, row: dict[str, Any], nbytes: int) -> None:
        self.rows.append(row)
        self.buffered += nbytes

    def flush(self) -> None:
        """Write the buffered rows as one row group."""
        from tomd_datasets.dataset._arrow import table_from_rows

        if not self.rows:
            return
        if self.writer is None:
            self._open()
        assert self.current is not None
        table = table_from_rows(self.rows, self.writer.schema)
        self.writer.write_table(table, row_group_size=len(self.rows))
        self.current.rows += len(self.rows)
        self.current.num_bytes += self.buffered
        self.written += self.buffered
        self.rows, self.buffered = [], 0
        if self.written >= schema.SHARD_MAX_BYTES:
            self.close()
            self.part += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            assert self.current is not None
            self.done.append(self.current)
            self.writer, self.current = None, None

    def record(self, written: _Written, tmp: Path) -> Piece:
        """The report's entry of a closed file (its sha256 and size read from ``tmp``)."""
        src = tmp / written.path
        entry = FileEntry(
            sha256=sha256_file(src),
            bytes=src.stat().st_size,
            rows=written.rows,
            num_bytes=written.num_bytes,
            sequence=self.spec.sequence,
            window=self.spec.window,
            group=self.group,
        )
        return Piece(written.path, entry)


def _group(spec: ShardSpec, mask_path: Path | None, illumination: int) -> str:
    if mask_path is None:
        return schema.UNLABELLED
    split = schema.SPLITS[dict(spec.labels)[str(mask_path)]]
    level = schema.ILLUMINATION_NAMES[illumination] if illumination >= 0 else schema.UNKNOWN_LEVEL
    return schema.labelled_group(split, level)


@dataclass(frozen=True)
class ShardRun:
    """What :func:`run_shard` did: the shard's report, and whether it was finished before."""

    report: ShardRecord
    skipped: bool


class _Rows:
    """A shard's groups being written: rows buffered per group, all buffers capped together."""

    def __init__(self, spec: ShardSpec, tmp: Path, base: pa.Schema) -> None:
        self.spec, self.tmp, self.base = spec, tmp, base
        self.pieces: dict[str, _Piece] = {}
        self.order: list[str] = []
        self.buffered = 0

    def add(self, group: str, encoded: dict[str, Any], nbytes: int) -> None:
        piece = self.pieces.get(group)
        if piece is None:
            piece = self.pieces[group] = _Piece(self.spec, group, self.tmp, self.base)
            self.order.append(group)
        piece.add(encoded, nbytes)
        self.buffered += nbytes
        if len(piece.rows) >= schema.ROW_GROUP_MAX_ROWS or (
            piece.buffered >= schema.ROW_GROUP_MAX_BYTES
        ):
            self.buffered -= piece.buffered
            piece.flush()
        elif self.buffered >= schema.ROW_GROUP_MAX_BYTES:
            # the buffers of all groups together are capped: flush the fullest
            # (ties: the first opened), so memory stays flat and choices repeat
            order = self.order
            big = max(order, key=lambda g: (self.pieces[g].buffered, -order.index(g)))
            self.buffered -= self.pieces[big].buffered
            self.pieces[big].flush()

    def finish(self) -> list[Piece]:
        """Flush and close every file; their report entries, sorted by path."""
        for g in self.order:
            self.pieces[g].flush()
            self.pieces[g].close()
        out = [p.record(w, self.tmp) for g in self.order for p in [self.pieces[g]] for w in p.done]
        return sorted(out, key=lambda piece: piece.path)

    def abandon(self) -> None:
        for p in self.pieces.values():
            if p.writer is not None:
                p.writer.close()


def _build(
    spec: ShardSpec, rep: ShardReport, rows: _Rows, tick: Callable[[int], None] | None
) -> list[Piece]:
    """Stream the shard's rows into their groups' files; their entries once all are closed."""
    from tomd_datasets.dataset.builder import generate_rows

    seen = 0
    for _key, row, mask_path in generate_rows(spec, rep):
        group = _group(spec, mask_path, int(row[schema.ILLUMINATION]))
        rows.add(group, row, _row_bytes(row))
        if tick is not None and rep.frames.read > seen:
            tick(rep.frames.read - seen)
            seen = rep.frames.read
    pieces = rows.finish()
    if tick is not None and rep.frames.read > seen:
        tick(rep.frames.read - seen)
    return pieces


def _record(spec: ShardSpec, rep: ShardReport, pieces: list[Piece]) -> ShardRecord:
    return ShardRecord(
        shard=rep.shard,
        sequence=rep.sequence,
        window=spec.window,
        rows=rep.rows,
        frames=rep.frames,
        matched_annotations=tuple(sorted(rep.matched)),
        pieces=tuple(pieces),
        pass_through=dict(rep.pass_through),
    )


@contextlib.contextmanager
def _one_opencv_thread() -> Iterator[None]:
    """OpenCV on one thread while a shard is built (its previous setting after).

    A conversion runs in parallel by shard (``--num-proc``, Ray, a scheduler's
    ``--shard``), one per core; OpenCV's own threads inside each shard would
    only contend with the others. Alone (``--num-proc 1``) they cost CPU time
    too: on 2 cores a full-size shard took 7–13 % more CPU-seconds for 4–10 %
    less wall time.
    """
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def run_shard(
    spec: ShardSpec, work: str | Path, tick: Callable[[int], None] | None = None
) -> ShardRun:
    """Build shard ``spec`` into ``work`` (once); its report, and whether it was done before.

    A finished shard (:func:`shard_done`, sha256 included) is not redone: its
    report is returned as it is.
    ``tick(n)`` is called with the LiDAR sweeps handled so far (progress).

    Raises:
        SourceError, CalibrationError, AnnotationError, GeometryError: bad input,
            naming the file (as :func:`~.builder.generate_rows` raises them).
    """
    from tomd_datasets.dataset.builder import ShardReport

    work = Path(work)
    done = report_path(work, spec.index)
    if shard_done(work, spec.index, digest=True):
        return ShardRun(ShardRecord.read(done), skipped=True)
    (work / TMP).mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"shard-{spec.index:05d}-", dir=work / TMP))
    rep = ShardReport(spec.index, spec.sequence, FrameReport(spec.sequence))
    rows = _Rows(spec, tmp, schema.arrow_schema())
    try:
        with _one_opencv_thread():
            pieces = _build(spec, rep, rows, tick)
        for piece in pieces:
            dst = work / piece.path
            dst.parent.mkdir(parents=True, exist_ok=True)
            # a rerun of a shard killed after this move writes the same bytes again
            os.replace(tmp / piece.path, dst)
        report = _record(spec, rep, pieces)
        report.write(done)
    finally:
        rows.abandon()
        shutil.rmtree(tmp, ignore_errors=True)
    return ShardRun(report, skipped=False)
