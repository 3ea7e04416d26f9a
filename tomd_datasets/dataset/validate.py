"""``tomd validate``: check a converted or downloaded repository, file by file.

Checks, in order (each failure is one :class:`Problem` naming the file):

1. ``tomd_info.json`` is present and in a format this release reads;
2. the card exists, its YAML parses, carries the same format version, and its
   ``configs:`` / ``dataset_info:`` agree with ``tomd_info.json``; so does
   ``croissant.json`` (files, sha256, file sets, record sets and splits);
3. the accounting is present for every source and balances
   (kept + dropped = LiDAR sweeps read);
4. every data file listed exists with the recorded size and sha256, and no
   unlisted Parquet file lies under ``data/``;
5. every file's schema and ``huggingface`` features metadata are the
   format's, and its ``tomd`` metadata names its sequence, window and group;
6. every row: images decode, depth and masks are the left image's size, depth
   lies within the sensor's range, masks are binary, illumination matches lux
   and the file's level, labelled files hold masks and unlabelled ones none,
   the row belongs to its file's sequence;
7. each split's files are exactly those its ``data_files`` patterns match,
   a frame is stored once, train / validation / test are disjoint, no
   sequence is in two splits of ``annotated_by_sequence``, and split sizes
   are the recorded ones.
"""

from __future__ import annotations

import fnmatch
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import datasets
import numpy as np
import pyarrow.parquet as pq
import yaml
from tqdm import tqdm

from tomd_datasets._io import sha256_file
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._card import card_yaml
from tomd_datasets.dataset._croissant import croissant_mismatch
from tomd_datasets.dataset._errors import FormatVersionError, RecordError, RepositoryNotFoundError
from tomd_datasets.dataset._info import DatasetInfo, FileEntry, SplitEntry
from tomd_datasets.dataset._integrity import contained
from tomd_datasets.dataset.loading import decode_depth, decode_image, decode_mask_png
from tomd_datasets.errors import DatasetError
from tomd_datasets.labels import illumination_index

__all__ = ["SENSOR_MAX_RANGE_M", "Problem", "ValidationReport", "validate_repository"]

#: Largest range the OS1-128 reports (datasheet: 200 m); D_s beyond it is corrupt.
SENSOR_MAX_RANGE_M = 200.0


@dataclass(frozen=True)
class Problem:
    """One thing wrong: the file (repository-relative) and what."""

    file: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.message}"


@dataclass
class ValidationReport:
    """The result of :func:`validate_repository`."""

    root: Path
    problems: list[Problem] = field(default_factory=list)
    files: int = 0
    rows: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, file: str, message: str) -> None:
        self.problems.append(Problem(file, message))

    def render(self) -> str:
        if self.ok:
            return f"{self.root}: OK ({self.files} files, {self.rows} rows checked)"
        lines = [str(p) for p in self.problems]
        lines.append(
            f"{self.root}: {len(self.problems)} problem(s) in {self.files} files, {self.rows} rows"
        )
        return "\n".join(lines)


def _card_yaml(path: Path) -> dict[str, Any]:

    text = path.read_text(encoding="utf-8")
    if not text.startswith("---"):
        raise ValueError("no YAML front matter")
    end = text.find("\n---", 3)
    if end < 0:
        raise ValueError("YAML front matter is not closed by ---")
    data = yaml.safe_load(text[3:end])
    if not isinstance(data, dict):
        raise ValueError("YAML front matter is not a mapping")
    return data


def _check_card(root: Path, info: DatasetInfo, rep: ValidationReport) -> None:
    card = root / schema.CARD_FILE
    if not card.is_file():
        rep.add(schema.CARD_FILE, "missing: datasets cannot load the repository without its card")
        return
    try:
        meta = _card_yaml(card)
    except (ValueError, OSError, yaml.YAMLError) as err:
        rep.add(schema.CARD_FILE, f"front matter does not parse ({err})")
        return
    if str(meta.get("tomd_format_version")) != info.format_version:
        rep.add(
            schema.CARD_FILE,
            f"format version {meta.get('tomd_format_version')!r} differs from "
            f"{schema.INFO_FILE}'s {info.format_version!r}",
        )
    want = card_yaml(info.to_json())
    for key in ("configs", "dataset_info"):
        if meta.get(key) != want[key]:
            rep.add(schema.CARD_FILE, f"{key}: does not match {schema.INFO_FILE} (edited by hand?)")


def _check_croissant(root: Path, info: DatasetInfo, rep: ValidationReport) -> None:
    path = root / schema.CROISSANT_FILE
    if not path.is_file():
        rep.add(schema.CROISSANT_FILE, "missing: tomd convert writes it beside the card")
        return
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        rep.add(schema.CROISSANT_FILE, f"does not parse ({err})")
        return
    found = croissant_mismatch(doc, info)
    if found:
        rep.add(schema.CROISSANT_FILE, f"{found}: does not match {schema.INFO_FILE}")


def _check_accounting(info: DatasetInfo, rep: ValidationReport) -> None:
    for name in info.sequences:
        entry = info.accounting.get(name)
        if entry is None:
            rep.add(schema.INFO_FILE, f"accounting: no report for {name}")
        elif not entry.balances:
            rep.add(
                schema.INFO_FILE,
                f"accounting of {name} does not balance: kept {entry.kept} + dropped "
                f"{entry.dropped_total} != read {entry.lidar_read}",
            )


def _check_row_meta(
    rel: str,
    row: dict[str, Any],
    entry: FileEntry,
    keys: set[tuple[str, int]],
    rep: ValidationReport,
) -> str:
    """Checks of a row's keys, lux and mask against its file; returns the row's name."""
    key = (str(row[schema.SEQUENCE]), int(row[schema.FRAME_INDEX]))
    where = f"row {key[0]}/{key[1]}"
    if key in keys:
        rep.add(rel, f"{where}: stored twice")
    keys.add(key)
    if key[0] != entry.sequence:
        rep.add(rel, f"{where}: belongs to sequence {key[0]}, not {entry.sequence}")
    group = entry.group
    level = group.rsplit("-", 1)[-1] if entry.labelled else None
    lux, illum = row[schema.LUX], row[schema.ILLUMINATION]
    expect = -1 if lux is None else int(illumination_index(lux))
    if illum != expect:
        rep.add(rel, f"{where}: illumination {illum} but lux {lux} gives {expect}")
    if level in schema.ILLUMINATION_NAMES and illum != schema.ILLUMINATION_NAMES.index(level):
        rep.add(rel, f"{where}: in {group} but illumination is {illum}")
    if level == schema.UNKNOWN_LEVEL and lux is not None:
        rep.add(rel, f"{where}: in {group} but lux is {lux}")
    if entry.labelled and row[schema.MASK] is None:
        rep.add(rel, f"{where}: labelled file row without a mask")
    if not entry.labelled and row[schema.MASK] is not None:
        rep.add(rel, f"{where}: unlabelled file row with a mask")
    return where


def _check_mask(
    rel: str, where: str, raw: dict[str, Any], hw: tuple[int, int], rep: ValidationReport
) -> None:
    h, w = hw
    m = cv2.imdecode(np.frombuffer(raw["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
    if m is None:
        rep.add(rel, f"{where}: mask does not decode")
    elif m.shape[:2] != (h, w):
        rep.add(rel, f"{where}: mask is {m.shape[1]}x{m.shape[0]}, left {w}x{h}")
    elif not np.isin(m, (0, 1)).all():
        rep.add(rel, f"{where}: mask is not binary (values {np.unique(m)[:6].tolist()})")
    decode_mask_png(raw, where)


def _check_pixels(
    rel: str, where: str, row: dict[str, Any], max_dense: float, rep: ValidationReport
) -> None:
    """Images decode; depth and mask are the left image's size; depth within range."""
    left = decode_image(row[schema.LEFT], where)
    h, w = left.shape[:2]
    for col, top in ((schema.SPARSE_DEPTH, SENSOR_MAX_RANGE_M), (schema.DENSE_DEPTH, max_dense)):
        d = decode_depth(row[col], f"{where} {col}")
        if d.shape != (h, w):
            rep.add(rel, f"{where}: {col} is {d.shape[1]}x{d.shape[0]}, left {w}x{h}")
        elif float(d.max(initial=0.0)) > top:
            rep.add(rel, f"{where}: {col} reaches {d.max():.2f} m, beyond {top:g} m")
    if row[schema.MASK] is not None:
        _check_mask(rel, where, row[schema.MASK], (h, w), rep)
    if schema.RIGHT in row and row[schema.RIGHT] is not None:
        r = decode_image(row[schema.RIGHT], f"{where} right")
        if r.shape != left.shape:
            rep.add(rel, f"{where}: right image is not the left image's size")


@dataclass
class _Seen:
    """What the file checks found, for the split checks: frames, rows and sequence per file."""

    keys: set[tuple[str, int]] = field(default_factory=set)
    rows: dict[str, int] = field(default_factory=dict)
    sequence: dict[str, str] = field(default_factory=dict)


def _check_rows(
    rel: str,
    pf: Any,
    entry: FileEntry,
    max_dense: float,
    rep: ValidationReport,
    seen: _Seen,
    tick: Callable[[int], None],
    decode: bool,
) -> None:
    cols = list(pf.schema_arrow.names)
    for rg in range(pf.num_row_groups):
        rows = pf.read_row_group(rg, columns=cols).to_pylist()
        for row in rows:
            where = _check_row_meta(rel, row, entry, seen.keys, rep)
            if not decode:
                continue
            try:
                _check_pixels(rel, where, row, max_dense, rep)
            except DatasetError as err:
                rep.add(rel, str(err))
        rep.rows += len(rows)
        tick(len(rows))


def _read_checked(root: Path, rep: ValidationReport) -> DatasetInfo | None:
    """``tomd_info.json`` as a record, or None with the problem added."""
    info_path = root / schema.INFO_FILE
    if not info_path.is_file():
        rep.add(schema.INFO_FILE, "missing: not a converted TOMD repository (or an incomplete one)")
        return None
    try:
        data = json.loads(info_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        rep.add(schema.INFO_FILE, f"does not parse ({err})")
        return None
    try:
        return DatasetInfo.from_json(data, str(root))
    except (FormatVersionError, RecordError) as err:
        rep.add(schema.INFO_FILE, str(err))
        return None


def _open_checked(root: Path, rel: str, entry: FileEntry, rep: ValidationReport) -> Any | None:
    """A listed file, opened as Parquet once its place, size and sha256 are checked."""
    p = contained(root, rel)
    if p is None:
        rep.add(rel, f"listed in {schema.INFO_FILE} but not a path under {schema.DATA_DIR}/")
        return None
    if not p.is_file():
        rep.add(rel, "missing")
        return None
    if p.stat().st_size != entry.bytes:
        rep.add(rel, f"size {p.stat().st_size} != recorded {entry.bytes}")
    if sha256_file(p) != entry.sha256:
        rep.add(rel, "sha256 differs from the one recorded at conversion (corrupt or changed)")
    try:
        return pq.ParquetFile(str(p))
    except Exception as err:  # pyarrow raises ArrowInvalid / OSError
        rep.add(rel, f"not a readable Parquet file ({err})")
        return None


def _check_files(
    root: Path, info: DatasetInfo, rep: ValidationReport, decode: bool, progress: bool
) -> _Seen:
    data = root / schema.DATA_DIR
    on_disk = (
        {p.relative_to(root).as_posix() for p in data.rglob("*.parquet")}
        if data.is_dir()
        else set()
    )
    for extra in sorted(on_disk - set(info.files)):
        rep.add(extra, f"not listed in {schema.INFO_FILE} (a leftover of another conversion?)")
    max_dense = info.max_depth_m + 1.0 / schema.DEPTH_SCALE
    seen = _Seen()
    total = sum(v.rows for v in info.files.values())
    with tqdm(total=total, unit="row", desc="validate", disable=not progress or None) as bar:
        for rel in sorted(info.files):
            entry = info.files[rel]
            rep.files += 1
            pf = _open_checked(root, rel, entry, rep)
            if pf is None:
                continue
            _check_schema(rel, pf, entry, rep)
            if pf.metadata.num_rows != entry.rows:
                rep.add(rel, f"{pf.metadata.num_rows} rows != recorded {entry.rows}")
            seen.rows[rel] = pf.metadata.num_rows
            seen.sequence[rel] = entry.sequence
            _check_rows(rel, pf, entry, max_dense, rep, seen, bar.update, decode)
    return seen


def validate_repository(
    path: str | Path, *, decode: bool = True, progress: bool = False
) -> ValidationReport:
    """Check a repository folder (see the module docstring); never raises on bad content.

    Args:
        path: the repository folder (as written by ``tomd convert`` or downloaded).
        decode: decode every image (the slow part); off checks all but pixels.
        progress: show a progress bar over rows.

    Raises:
        RepositoryNotFoundError: ``path`` is not a folder.
    """
    root = Path(path)
    if not root.is_dir():
        raise RepositoryNotFoundError(f"{root}: no such folder")
    rep = ValidationReport(root)
    info = _read_checked(root, rep)
    if info is None:
        return rep
    _check_card(root, info, rep)
    _check_croissant(root, info, rep)
    _check_accounting(info, rep)
    seen = _check_files(root, info, rep, decode, progress)
    _check_splits(info, seen, rep)
    return rep


def _check_split(
    where: str, split: SplitEntry, info: DatasetInfo, seen: _Seen, rep: ValidationReport
) -> None:
    """A split's files are what its patterns match; its size is the recorded one."""
    pats = split.patterns
    matched = sorted(p for p in info.files if any(fnmatch.fnmatchcase(p, g) for g in pats))
    if matched != sorted(split.files):
        rep.add(
            schema.INFO_FILE,
            f"{where}: its data_files patterns match {len(matched)} files, "
            f"{len(split.files)} recorded",
        )
    got = sum(seen.rows.get(p, 0) for p in split.files)
    if got != split.num_examples:
        rep.add(
            schema.INFO_FILE, f"{where}: {got} rows in its files, {split.num_examples} recorded"
        )
    if not got:
        rep.add(schema.INFO_FILE, f"{where}: empty split")


def _check_splits(info: DatasetInfo, seen: _Seen, rep: ValidationReport) -> None:
    """Split files = what their patterns match; sizes as recorded; splits disjoint."""
    for cfg, c in info.configs.items():
        owner: dict[str, str] = {}
        seq_split: dict[str, str] = {}
        for split, s in c.splits.items():
            _check_split(f"{cfg}/{split}", s, info, seen, rep)
            if split not in schema.SPLITS and cfg != schema.SEQUENCES:
                continue  # the lux splits divide test
            for p in s.files:
                if owner.setdefault(p, split) != split:
                    rep.add(p, f"{cfg}: in both {owner[p]} and {split}")
                if cfg == schema.ANNOTATED_BY_SEQUENCE:
                    seq = seen.sequence.get(p, "")
                    if seq_split.setdefault(seq, split) != split:
                        rep.add(p, f"sequence {seq} is in both {seq_split[seq]} and {split}")


def _check_schema(rel: str, pf: Any, entry: FileEntry, rep: ValidationReport) -> None:
    want = schema.features(schema.SEQUENCES)
    got = pf.schema_arrow
    if got.names != list(want):
        rep.add(rel, f"columns {got.names} != {list(want)}")
        return
    if not got.remove_metadata().equals(want.arrow_schema.remove_metadata()):
        rep.add(rel, "column types differ from the format's schema")
    meta = got.metadata or {}
    hf = meta.get(b"huggingface")
    if hf is None:
        rep.add(rel, "no huggingface features metadata: datasets would not decode the images")
    else:
        try:
            feats = datasets.Features.from_dict(json.loads(hf)["info"]["features"])
        except (KeyError, ValueError, TypeError) as err:
            rep.add(rel, f"huggingface metadata does not parse ({err})")
        else:
            if feats != want:
                rep.add(rel, "huggingface features metadata differs from the format's features")
    _check_tomd_metadata(rel, meta.get(schema.PARQUET_METADATA_KEY.encode()), entry, rep)


def _check_tomd_metadata(
    rel: str, raw: bytes | None, entry: FileEntry, rep: ValidationReport
) -> None:
    try:
        t = json.loads(raw) if raw else {}
    except ValueError:
        t = {}
    recorded = {"sequence": entry.sequence, "window": entry.window, "group": entry.group}
    for k, v in recorded.items():
        if t.get(k) != v:
            rep.add(rel, f"tomd metadata {k} {t.get(k)!r} != recorded {v!r}")
    if str(t.get("format_version")) and t.get("format_version") != schema.FORMAT_VERSION:
        major = str(t.get("format_version", "")).split(".")[0]
        if major != str(schema.FORMAT_MAJOR):
            rep.add(rel, f"written in format {t.get('format_version')}")
