"""``tomd convert``: recordings → a Hub-ready dataset repository (Parquet + card).

Three steps, each in its own module:

1. :mod:`.plan` (one process, cheap): sources, calibration, annotations,
   time windows and the split of every labelled frame;
2. :mod:`.shard` via :mod:`.engines`: every shard, a pure function of its
   spec, writes its final Parquet files and its report into the work folder
   ``DIR/.tomd-work/<fingerprint>/``, once; finished shards are never redone;
3. :mod:`.publish`: the reports gathered, every file verified against its
   report (size, sha256), the files moved into ``data/``, then
   ``tomd_info.json`` and, last, the card.

``--shard I/N`` runs step 2 for a slice of the shards only (any scheduler can
run the slices); ``--publish DIR`` runs step 3 alone. The output is
byte-identical whatever engine and process count ran the shards.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tomd_datasets._frame_report import drop_lines, named_books
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import OutputExistsError
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.dataset.plan import (
    ConvertOptions,
    ConvertPlan,
    assign_by_sequence,
    assign_random,
    make_plan,
)
from tomd_datasets.errors import TomdError

if TYPE_CHECKING:
    from tomd_datasets.dataset.shard import ShardRun

__all__ = [
    "ConvertOptions",
    "ConvertResult",
    "assign_by_sequence",
    "assign_random",
    "convert",
    "publish_only",
]


@dataclass
class ConvertResult:
    """What a conversion wrote: the repository folder and its ``tomd_info.json``.

    ``shards_run`` / ``shards_skipped``: shards built by this call, and those
    found finished by an earlier (interrupted or parallel) run. ``info`` is
    ``None`` after a ``--shard I/N`` run, which publishes nothing.
    """

    out: Path
    info: DatasetInfo | None
    up_to_date: bool = False
    shards_run: int = 0
    shards_skipped: int = 0
    published: bool = True

    def summary(self) -> str:
        if self.info is None:
            return (
                f"ran {self.shards_run} shards ({self.shards_skipped} were already done) into "
                f"{self.out}; publish with: tomd convert --publish {self.out}"
            )
        lines = []
        for cfg, c in self.info.configs.items():
            sizes = ", ".join(f"{s} {v.num_examples}" for s, v in c.splits.items())
            lines.append(f"{cfg}: {sizes}")
        for cfg, why in self.info.omitted.items():
            lines.append(f"{cfg}: omitted ({why})")
        for note in self.info.notes:
            lines.append(f"note: {note}")
        lines += drop_summary(self.info)
        state = "up to date" if self.up_to_date else "wrote"
        return "\n".join([*lines, f"{state} {self.out}"])


def drop_summary(info: DatasetInfo) -> list[str]:
    """Every drop of a conversion, said: one line per reason over all sequences, with how
    many frames (rows, messages) and the first file (``tomd_info.json`` names them all).
    A sequence whose books name no files (an older release's) is named itself."""
    dropped: dict[str, dict[str, int]] = {}
    skipped: dict[str, dict[str, int]] = {}
    for seq, books in sorted(info.accounting.items()):
        named = {r: books.dropped_files.get(r) or {"": n} for r, n in books.dropped.items() if n}
        named_books(seq, named, dropped)
        named_books(seq, books.skipped, skipped)
    return drop_lines(dropped, skipped)


def _read_info(out: Path) -> DatasetInfo | None:
    """The ``tomd_info.json`` in ``out``; None when there is none or it is not a readable one."""
    if not (out / schema.INFO_FILE).is_file():
        return None
    try:
        return DatasetInfo.read(out)
    except (OSError, TomdError):
        return None


def _publishing(out: Path) -> bool:
    """True when ``out``'s card is the stand-in of an unfinished publish."""
    card = out / schema.CARD_FILE
    try:
        with card.open(encoding="utf-8", errors="replace") as f:
            return schema.is_incomplete_card(f.read(512))
    except OSError:
        return False


def _check_out(out: Path, fingerprint: str, opts: ConvertOptions) -> bool:
    """True when ``out`` already holds this very conversion (nothing to do)."""
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out}: exists and is not a folder")
    if not out.exists():
        return False
    entries = sorted(p.name for p in out.iterdir() if p.name != schema.WORK_DIR)
    if _publishing(out):
        # a conversion killed while publishing: its data/ may be old, new or absent,
        # and load_dataset refuses the folder; redo the publish
        return False
    if not (out / schema.INFO_FILE).is_file():
        if entries:
            raise OutputExistsError(
                f"{out}: holds files that are not a TOMD conversion ({', '.join(entries[:3])}"
                f"{'...' if len(entries) > 3 else ''}); choose an empty or new --out"
            )
        return False
    info = _read_info(out)  # None: a conversion of another format (or a damaged one)
    same = info is not None and info.fingerprint == fingerprint
    if same and (out / schema.CARD_FILE).is_file():
        return True
    if not same and not opts.overwrite:
        names = ", ".join(info.sequences) if info is not None else ""
        raise OutputExistsError(
            f"{out}: holds a different TOMD conversion (of {names or 'other sources'}, "
            "or with other settings); pass --overwrite to replace it, or choose another --out"
        )
    return False


def _prepare_work(plan: ConvertPlan, out: Path) -> Path:
    """The plan's work folder, with ``plan.json``; work folders of other plans removed."""
    work_root = out / schema.WORK_DIR
    work = plan.work_dir(out)
    if work_root.is_dir():
        for other in work_root.iterdir():
            if other != work and other.name != "trash":
                shutil.rmtree(other, ignore_errors=True)
    (work / schema.DATA_DIR).mkdir(parents=True, exist_ok=True)
    plan.to_publish().write(work)
    return work


def _run(plan: ConvertPlan, work: Path, opts: ConvertOptions) -> list[ShardRun]:
    from tomd_datasets.dataset.engines import run_local, run_ray

    shards = plan.shards
    if opts.shard is not None:
        i, n = opts.shard
        shards = [s for s in shards if s.index % n == i]
    if opts.engine == "ray":
        return run_ray(shards, work, opts.address, opts.num_proc, opts.progress)
    return run_local(shards, work, opts.num_proc, opts.progress)


def convert(
    sources: Sequence[str | Path],
    out: str | Path = "tomd",
    options: ConvertOptions | None = None,
) -> ConvertResult:
    """Convert recordings into a Hub-ready dataset repository at ``out``.

    Args:
        sources: bags, MCAP files, ROS2 bag folders, released sequence folders,
            or folders holding them (as for ``tomd inspect``).
        out: the repository folder (default ``./tomd``, so that
            ``datasets.load_dataset("tomd")`` loads it from the same directory).
        options: see :class:`ConvertOptions`.

    Returns:
        The folder and its ``tomd_info.json`` content.

    Raises:
        SourceError: a source is missing or damaged.
        CalibrationError: a calibration is invalid or not for the images' size.
        NoAnnotationsError: the annotated configs were asked for and no frame
            has an annotation.
        EmptySplitError: a split would be empty.
        OutputExistsError: ``out`` holds something else.
    """
    from tomd_datasets.dataset.publish import publish

    opts = (options or ConvertOptions()).validated()
    out = Path(out)
    plan = make_plan(sources, opts)
    if _check_out(out, plan.fingerprint, opts):
        info = _read_info(out)
        assert info is not None
        return ConvertResult(out, info, up_to_date=True)
    work = _prepare_work(plan, out)
    reports = _run(plan, work, opts)
    ran = sum(1 for r in reports if not r.skipped)
    skipped = len(reports) - ran
    if opts.shard is not None:
        return ConvertResult(out, None, shards_run=ran, shards_skipped=skipped, published=False)
    info = publish(out, work, keep_work=opts.keep_work, progress=opts.progress)
    return ConvertResult(out, info, shards_run=ran, shards_skipped=skipped)


def publish_only(
    out: str | Path, *, keep_work: bool = False, progress: bool = False
) -> ConvertResult:
    """``tomd convert --publish DIR``: publish shards that ran elsewhere (``--shard I/N``).

    Every file is verified against its shard's report first (size and sha256).

    Raises:
        DatasetError: no plan in ``DIR``, or shards not finished (no report, or
            its files missing or short).
        IntegrityError: a shard's file differs from its report (naming the
            shard, the file and the ``--shard I/N`` that redoes it).
        EmptySplitError, NoAnnotationsError: a split would be empty.
    """
    from tomd_datasets.dataset.publish import find_work, publish

    out = Path(out)
    work = find_work(out)
    return ConvertResult(out, publish(out, work, keep_work=keep_work, progress=progress))
