"""The typed records: ``tomd_info.json``, ``plan.json`` and shard reports.

Each reads back to the very bytes it was written as (published repositories
keep their hashes), and a wrong or missing version or a malformed field is one
error of the hierarchy naming the file and the field, never a traceback.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from bagkit import make_events, write_bag

from tomd_datasets.dataset import ConvertOptions, convert, schema, validate_repository
from tomd_datasets.dataset._errors import FormatVersionError, RecordError
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.dataset._reports import PLAN_FILE, PlanRecord, ShardRecord
from tomd_datasets.dataset.shard import read_report, report_path
from tomd_datasets.errors import DatasetError


@pytest.fixture(scope="module")
def kept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A tiny conversion with its work folder kept: (repository, work folder)."""
    src = tmp_path_factory.mktemp("src")
    write_bag(src / "seq.bag", make_events(4))
    out = tmp_path_factory.mktemp("conv") / "tomd"
    opts = ConvertOptions(
        configs=("sequences",),
        explicit_configs=True,
        scale_calibration=True,
        keep_work=True,
        progress=False,
        window_s=0.2,
    )
    convert([src], out, opts)
    (work,) = (out / schema.WORK_DIR).iterdir()
    return out, work


def test_info_reads_back_to_its_bytes(converted: Path) -> None:
    text = (converted / schema.INFO_FILE).read_text("utf-8")
    info = DatasetInfo.read(converted)
    assert info.dumps() == text
    assert info.default_config == schema.ANNOTATED
    seq = info.sequences[0]
    assert info.accounting[seq].balances
    assert info.accounting[seq].kept == info.accounting[seq].rows
    split = info.split(schema.ANNOTATED, "test")
    assert split is not None
    assert split.num_examples == sum(info.files[p].rows for p in split.files)


def test_plan_and_reports_read_back_to_their_bytes(kept: tuple[Path, Path]) -> None:
    out, work = kept
    plan = PlanRecord.read(work)
    assert plan.dumps() == (work / PLAN_FILE).read_text("utf-8")
    assert len(plan.shards) > 1
    for s in plan.shards:
        path = report_path(work, s.index)
        report = ShardRecord.read(path)
        assert json.dumps(report.to_json(), indent=1, sort_keys=True) + "\n" == path.read_text()
        assert report.sequence == s.sequence
        assert report.window == s.window
        assert all(p.entry.sequence == s.sequence for p in report.pieces)
    info = DatasetInfo.read(out)
    assert set(info.files) == {
        p.path for s in plan.shards for p in read_report(work, s.index).pieces
    }


def _write(folder: Path, data: object) -> None:
    (folder / schema.INFO_FILE).write_text(json.dumps(data))


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        (lambda d: d.pop("format_version"), FormatVersionError, "no valid TOMD format version"),
        (lambda d: d.update(format_version="9.0"), FormatVersionError, "format 9.0"),
        (lambda d: d.pop("files"), RecordError, r"\(tomd_info.json\): files is missing"),
        (
            lambda d: next(iter(d["accounting"].values())).update(kept="many"),
            RecordError,
            r"accounting\.[^.]+\.kept should be an integer, not 'many'",
        ),
        (
            lambda d: d["sources"][0].update(image_size=[3]),
            RecordError,
            r"sources\[0\]\.image_size should be \[width, height\]",
        ),
        (
            lambda d: next(iter(d["files"].values())).update(window=True),
            RecordError,
            r"files\.data/[^ ]+\.window should be an integer, not True",
        ),
    ],
)
def test_info_errors_name_the_file_and_field(
    kept: tuple[Path, Path], tmp_path: Path, change, error, message
) -> None:
    out, _ = kept
    copy = tmp_path / "repo"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns(schema.WORK_DIR))
    data = json.loads((copy / schema.INFO_FILE).read_text())
    change(data)
    _write(copy, data)
    with pytest.raises(error, match=message) as caught:
        DatasetInfo.read(copy)
    assert str(copy) in str(caught.value)
    assert isinstance(caught.value, DatasetError)
    # tomd validate reports it as the info file's one problem
    rep = validate_repository(copy, decode=False)
    assert [p.file for p in rep.problems] == [schema.INFO_FILE]
    assert str(caught.value) == rep.problems[0].message


def test_plan_errors(kept: tuple[Path, Path], tmp_path: Path) -> None:
    _, work = kept
    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    data = json.loads((copy / PLAN_FILE).read_text())
    with pytest.raises(RecordError, match="no conversion plan"):
        PlanRecord.read(tmp_path)
    (copy / PLAN_FILE).write_text(json.dumps(dict(data, format_version="1.0")))
    with pytest.raises(FormatVersionError, match=r"plan of another format version \('1.0'\)"):
        PlanRecord.read(copy)
    data["shards"][1]["frames"] = None
    (copy / PLAN_FILE).write_text(json.dumps(data))
    with pytest.raises(RecordError, match=r"plan.json: shards\[1\]\.frames should be an integer"):
        PlanRecord.read(copy)
    (copy / PLAN_FILE).write_text("[1, 2]")
    with pytest.raises(RecordError, match="conversion plan is not a JSON object"):
        PlanRecord.read(copy)


def test_a_damaged_report_is_an_unfinished_shard(kept: tuple[Path, Path], tmp_path: Path) -> None:
    _, work = kept
    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    path = report_path(copy, 0)
    data = json.loads(path.read_text())
    assert read_report(copy, 0) is not None
    path.write_text(path.read_text()[:-40])  # cut short by a copy between nodes
    assert read_report(copy, 0) is None
    data["pieces"][0]["sha256"] = 7
    path.write_text(json.dumps(data))
    assert read_report(copy, 0) is None
    with pytest.raises(RecordError, match=r"pieces\[0\]\.sha256 should be a string, not 7"):
        ShardRecord.read(path)
