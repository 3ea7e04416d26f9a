"""croissant.json: mlcroissant loads it cleanly, reads the rows datasets reads, validate checks it."""

from __future__ import annotations

import io
import json
import logging
import shutil
from pathlib import Path

import datasets
import mlcroissant as mlc
import numpy as np
import PIL.Image
import pytest

from tomd_datasets.dataset import ConvertOptions, convert, schema, validate_repository
from tomd_datasets.dataset._croissant import CONFORMS_TO, croissant_mismatch, render_croissant
from tomd_datasets.dataset._info import DatasetInfo


@pytest.fixture(scope="module")
def mixed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny set (conftest's sizes) for 1 s: every third frame labelled (unlabelled rows
    in sequences), JPEG images passed through as their bytes, GNSS at 2 Hz (null where no
    fix is within tolerance)."""
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    root = tmp_path_factory.mktemp("croissant")
    cfg = SynthConfig(
        sequences=3,
        duration_s=1.0,
        image_size=(64, 36),
        lidar_beams=16,
        lidar_columns=128,
        annotate_every=3,
        gnss_hz=2.0,
    )
    opts = SynthOptions(formats=("bag",), image_encoding="jpeg", jobs=1)
    write_synth(root / "synth", cfg, opts, progress=False)
    out = root / "tomd"
    convert([root / "synth" / "bags"], out, ConvertOptions(progress=False, empty_splits="omit"))
    return out


def _load_clean(path: Path, caplog: pytest.LogCaptureFixture) -> mlc.Dataset:
    """mlcroissant's Dataset, as the dataset tracks' checkers load it: no issue, no warning."""
    with caplog.at_level(logging.WARNING):
        ds = mlc.Dataset(jsonld=str(path))
    issues = ds.metadata.ctx.issues
    assert not issues.errors, issues.report()
    assert not issues.warnings, issues.report()
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
    return ds


def test_convert_writes_it_beside_the_card(converted: Path, caplog) -> None:
    path = converted / schema.CROISSANT_FILE
    info = DatasetInfo.read(converted)
    assert path.read_text() == render_croissant(info)
    doc = json.loads(path.read_text())
    assert doc["conformsTo"] == list(CONFORMS_TO)
    assert "Fast SLIC" in " ".join(doc["rai:dataAnnotationProtocol"])
    assert doc["rai:dataCollection"].startswith("Nine traversals")
    assert doc["citeAs"].startswith("@article{sun2025tomd,")
    files = {d["@id"]: d for d in doc["distribution"] if d["@type"] == "cr:FileObject"}
    assert {k: v["sha256"] for k, v in files.items()} == {
        k: v.sha256 for k, v in info.files.items()
    }
    assert (
        f"[`{schema.CROISSANT_FILE}`]({schema.CROISSANT_FILE})"
        in (converted / schema.CARD_FILE).read_text()
    )
    ds = _load_clean(path, caplog)
    assert {rs.uuid for rs in ds.metadata.record_sets} >= {*info.configs, "illumination_levels"}
    assert ds.metadata.license == ["unknown"]


def _flat(record: dict, out: dict | None = None) -> dict:
    """mlcroissant's record (sub-fields as nested dicts) as {leaf field id: value}."""
    out = {} if out is None else out
    for key, value in record.items():
        if isinstance(value, dict):
            _flat(value, out)
        else:
            out[key] = value.decode() if isinstance(value, bytes) else value
    return out


def _rows_by_datasets(repo: Path, config: str, splits: list[str]) -> dict[tuple, dict]:
    """datasets' rows of each split, by (sequence, frame), with the split and image bytes."""
    rows = {}
    for split in splits:
        ds = datasets.load_dataset(str(repo), config, split=split)
        for col in schema.IMAGE_COLUMNS:
            ds = ds.cast_column(col, datasets.Image(decode=False))
        for row in ds:
            rows[(row[schema.SEQUENCE], row[schema.FRAME_INDEX])] = {**row, "split": split}
    return rows


def _leaves(prefix: str, row: dict) -> dict[str, object]:
    """A datasets row's values under the field ids of record set ``prefix`` (a null
    struct gives null leaves; an image stays the {bytes, path} of its column)."""
    out: dict[str, object] = {}

    def walk(uid: str, feature: dict, value: object) -> None:
        if "_type" in feature:
            out[uid] = value
            return
        for k, sub in feature.items():
            walk(f"{uid}/{k}", sub, None if value is None else value[k])

    for key, feature in schema.features_dict().items():
        walk(f"{prefix}/{key}", feature, row[key])
    out[f"{prefix}/split"] = row["split"]
    return out


def _same(got: object, want: object) -> bool:
    if isinstance(want, dict):  # an image: the stored bytes, decoded as mlcroissant does
        raw = PIL.Image.open(io.BytesIO(want["bytes"]))
        return (
            isinstance(got, PIL.Image.Image)
            and (got.format, got.mode, got.size) == (raw.format, raw.mode, raw.size)
            and np.array_equal(np.asarray(got), np.asarray(raw))
        )
    if want is None:
        return got is None or (isinstance(got, float) and np.isnan(got))
    if isinstance(want, float):  # float32 lux too: datasets gives the float32 value exactly
        return float(got) == want
    return got == want


@pytest.mark.slow
def test_records_are_datasets_rows(mixed: Path, caplog) -> None:
    info = DatasetInfo.read(mixed)
    ds = _load_clean(mixed / schema.CROISSANT_FILE, caplog)
    assert set(info.configs) == set(schema.CONFIGS)
    seen_null = seen_jpeg = False
    for config, entry in info.configs.items():
        disjoint = list(entry.splits) if config == schema.SEQUENCES else list(schema.SPLITS)
        want = _rows_by_datasets(mixed, config, disjoint)
        got = {}
        for record in ds.records(config):
            flat = _flat(record)
            got[(flat[f"{config}/sequence"], int(flat[f"{config}/frame_index"]))] = flat
        assert got.keys() == want.keys(), config
        for key, row in want.items():
            for uid, value in _leaves(config, row).items():
                assert _same(got[key][uid], value), (config, key, uid, got[key][uid], value)
            seen_null |= row[schema.MASK] is None or row[schema.GNSS] is None
            seen_jpeg |= row[schema.LEFT]["bytes"][:2] == b"\xff\xd8"
    assert seen_null  # unlabelled rows, frames without a fix
    assert seen_jpeg  # pass-through JPEG bytes


def test_validate_names_a_croissant_that_differs(converted: Path, tmp_path: Path) -> None:
    copy = tmp_path / "repo"
    shutil.copytree(converted, copy)
    path = copy / schema.CROISSANT_FILE
    good = json.loads(path.read_text())
    assert validate_repository(copy, decode=False).ok

    def problems(doc: object) -> list[str]:
        path.write_text(json.dumps(doc))
        return [str(p) for p in validate_repository(copy, decode=False).problems]

    victim = next(d for d in good["distribution"] if d["@type"] == "cr:FileObject")
    tampered = json.loads(json.dumps(good))
    next(d for d in tampered["distribution"] if d["@id"] == victim["@id"])["sha256"] = "0" * 64
    assert problems(tampered) == [
        f"{schema.CROISSANT_FILE}: {victim['@id']}: sha256 {'0' * 64!r} != "
        f"{victim['sha256']!r}: does not match {schema.INFO_FILE}"
    ]
    split_sizes = json.loads(json.dumps(good))
    splits = next(r for r in split_sizes["recordSet"] if r["@id"] == "annotated_splits")
    splits["data"][0]["annotated_splits/num_examples"] += 1
    assert problems(split_sizes) == [
        f"{schema.CROISSANT_FILE}: record set annotated_splits: its data differ: "
        f"does not match {schema.INFO_FILE}"
    ]
    reworded = json.loads(json.dumps(good))
    reworded["recordSet"][0]["description"] = "said otherwise"  # prose is not compared
    assert problems(reworded) == []
    path.write_text("{")
    assert problems_text(copy).startswith(f"{schema.CROISSANT_FILE}: does not parse")
    path.unlink()
    assert (
        problems_text(copy)
        == f"{schema.CROISSANT_FILE}: missing: tomd convert writes it beside the card"
    )


def problems_text(repo: Path) -> str:
    return "\n".join(str(p) for p in validate_repository(repo, decode=False).problems)


def test_mismatch_of_a_non_object(converted: Path) -> None:
    assert croissant_mismatch([], DatasetInfo.read(converted)) == "not a JSON object"
