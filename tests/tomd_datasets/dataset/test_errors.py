"""Bad input: each a clear error naming the cause."""

from __future__ import annotations

import json
import shutil

import pytest

from tomd_datasets.dataset import (
    ConvertOptions,
    EmptySplitError,
    FormatVersionError,
    NoAnnotationsError,
    OutputExistsError,
    RepoIdError,
    check_repo_id,
    convert,
    schema,
    validate_repository,
)
from tomd_datasets.dataset.loading import check_format_version, read_info
from tomd_datasets.errors import CalibrationError, DatasetError

QUIET = ConvertOptions(progress=False)


def test_no_annotations(synth_dir, tmp_path):
    empty = tmp_path / "no-masks"
    empty.mkdir()
    with pytest.raises(NoAnnotationsError, match="--configs sequences"):
        convert(
            [synth_dir / "bags"],
            tmp_path / "out",
            ConvertOptions(annotations=empty, progress=False),
        )
    bags = tmp_path / "lonely"
    bags.mkdir()
    shutil.copy(synth_dir / "bags" / "TOMD_06_14_24_part1.bag", bags)
    # bags carry no calibration: the default rig is for 1920x1080, a clear error here
    with pytest.raises(CalibrationError, match="64x36 but the calibration.*--scale-calib"):
        convert([bags], tmp_path / "out2", QUIET)
    calib = ConvertOptions(calibration=synth_dir / "calibration.txt", progress=False)
    with pytest.raises(NoAnnotationsError, match="TOMD_06_14_24_part1"):
        convert([bags], tmp_path / "out2", calib)
    assert not (tmp_path / "out2" / schema.CARD_FILE).exists()


@pytest.mark.slow
def test_empty_splits(tmp_path, make_tiny):
    tiny = make_tiny(tmp_path / "tiny", sequences=1, duration_s=0.5)
    with pytest.raises(EmptySplitError, match="5 annotation files leave a split empty.*at least 7"):
        convert([tiny / "bags"], tmp_path / "o1", QUIET)
    # a single level of light: the lux splits cannot all be filled
    one = make_tiny(tmp_path / "one", sequences=1, duration_s=2.0)
    with pytest.raises(EmptySplitError, match="test_low would be empty.*--empty-splits omit"):
        convert([one / "bags"], tmp_path / "o2", QUIET)
    res = convert(
        [one / "bags"], tmp_path / "o3", ConvertOptions(empty_splits="omit", progress=False)
    )
    assert set(res.info.configs[schema.ANNOTATED].splits) == {
        "train",
        "validation",
        "test",
        "test_high",
    }
    assert "annotated_by_sequence" in res.info.omitted
    assert validate_repository(tmp_path / "o3", decode=False).ok
    with pytest.raises(EmptySplitError, match="at least 3 sequences"):
        convert(
            [one / "bags"],
            tmp_path / "o4",
            ConvertOptions(
                configs=(schema.ANNOTATED_BY_SEQUENCE,), explicit_configs=True, progress=False
            ),
        )


def test_output_holding_something_else(synth_dir, tmp_path, converted):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="not a TOMD conversion.*notes.txt"):
        convert([synth_dir / "bags"], out, QUIET)
    assert (out / "notes.txt").read_text() == "mine"
    # a conversion of other settings: refused without --overwrite
    other = tmp_path / "other"
    shutil.copytree(converted, other)
    with pytest.raises(OutputExistsError, match="different TOMD conversion.*--overwrite"):
        convert([synth_dir / "bags"], other, ConvertOptions(seed=7, progress=False))


def test_same_conversion_is_up_to_date(synth_dir, converted):
    before = {p: p.stat().st_mtime_ns for p in converted.rglob("*.parquet")}
    res = convert([synth_dir / "bags"], converted, QUIET)
    assert res.up_to_date
    assert {p: p.stat().st_mtime_ns for p in converted.rglob("*.parquet")} == before


@pytest.mark.parametrize(
    "bad", ["tomd", "org/name/x", "/name", "org/", "or g/name", "-org/name", "org/na..me"]
)
def test_repo_id(bad):
    with pytest.raises(RepoIdError, match="ORG/NAME"):
        check_repo_id(bad)


def test_repo_id_ok():
    assert check_repo_id("durham-cv/TOMD_mini.v1") == "durham-cv/TOMD_mini.v1"


def test_format_version(converted, tmp_path):
    info = read_info(converted)
    check_format_version(info, "x")
    newer = dict(info, format_version="3.0", requires="tomd-datasets>=0.5")
    with pytest.raises(
        FormatVersionError,
        match=r'format 3\.0.*reads format 2\.x.*pip install "tomd-datasets>=0\.5"',
    ):
        check_format_version(newer, "repo")
    older = dict(info, format_version="0.3", writer="tomd-datasets 0.0.9")
    with pytest.raises(FormatVersionError, match=r"tomd-datasets==0\.0\.9"):
        check_format_version(older, "repo")
    copy = tmp_path / "newer"
    shutil.copytree(converted, copy)
    (copy / schema.INFO_FILE).write_text(json.dumps(newer))
    from tomd_datasets.dataset import load

    with pytest.raises(FormatVersionError, match="tomd-datasets>=0.5"):
        load(copy)
    rep = validate_repository(copy, decode=False)
    assert not rep.ok
    assert "format 3.0" in rep.render()


def test_validate_reports_file_by_file(converted, tmp_path):
    copy = tmp_path / "broken"
    shutil.copytree(converted, copy)
    victim = sorted((copy / "data").glob("*/*-train-*.parquet"))[0]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    (victim.parent / "w00009-train-low-000.parquet").write_bytes(b"PAR1")
    rep = validate_repository(copy, decode=True)
    text = rep.render()
    rel = victim.relative_to(copy).as_posix()
    assert f"{rel}: sha256 differs" in text
    assert "w00009-train-low-000.parquet: not listed" in text
    card = copy / schema.CARD_FILE
    card.write_text(card.read_text().replace("num_examples: 72", "num_examples: 71"))
    assert "dataset_info: does not match" in validate_repository(copy, decode=False).render()


def test_not_a_repository(tmp_path):
    from tomd_datasets.dataset import RepositoryNotFoundError

    with pytest.raises(RepositoryNotFoundError, match="not a converted TOMD"):
        read_info(tmp_path)
    with pytest.raises(DatasetError):
        validate_repository(tmp_path / "missing")
