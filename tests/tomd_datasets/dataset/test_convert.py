"""End to end: synthetic bags and released folders → repository → plain ``datasets``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import datasets
import numpy as np
import pytest

from tomd_datasets.dataset import ConvertOptions, convert, schema, validate_repository
from tomd_datasets.dataset.loading import decode_depth, decode_image, decode_mask_png

pytestmark = pytest.mark.slow

SEQS = ["TOMD_06_14_24_part1", "TOMD_06_14_24_part2", "TOMD_06_14_24_part3"]


def _load(repo: Path, config: str, split: str) -> datasets.Dataset:
    ds = datasets.load_dataset(str(repo), config, split=split)
    for col in schema.IMAGE_COLUMNS:
        if col in ds.features:
            ds = ds.cast_column(col, datasets.Image(decode=False))
    return ds


def _keys(ds: datasets.Dataset) -> set[tuple[str, int]]:
    return set(zip(ds[schema.SEQUENCE], ds[schema.FRAME_INDEX], strict=True))


def test_annotated_splits(converted):
    splits = {
        s: _load(converted, "annotated", s) for s in [*schema.SPLITS, *schema.TEST_GROUPS.values()]
    }
    sizes = {s: len(d) for s, d in splits.items()}
    # 90 labelled frames at 8:1:1
    assert (sizes["train"], sizes["validation"], sizes["test"]) == (72, 9, 9)
    keys = {s: _keys(d) for s, d in splits.items()}
    assert not keys["train"] & keys["validation"]
    assert not keys["train"] & keys["test"]
    assert not keys["validation"] & keys["test"]
    assert len(keys["train"] | keys["validation"] | keys["test"]) == 90
    lux_parts = [keys[g] for g in schema.TEST_GROUPS.values()]
    assert set().union(*lux_parts) == keys["test"]
    assert sum(len(p) for p in lux_parts) == len(keys["test"])
    for k, g in enumerate(schema.TEST_GROUPS.values()):
        assert set(splits[g][schema.ILLUMINATION]) == {k}
    # the default config, with every split, from the folder alone
    dd = datasets.load_dataset(str(converted))
    assert set(dd) == set(splits)
    assert all(len(dd[s]) == sizes[s] for s in sizes)


def test_values_match_the_source(converted, synth_dir):
    from tomd_datasets.geometry.projection import project_to_depth
    from tomd_datasets.labels import illumination_index, load_mask
    from tomd_datasets.rig import load_calibration

    calib = load_calibration(synth_dir / "calibration.txt")
    lux_tables = {}
    for seq in SEQS:
        rows = np.loadtxt(
            synth_dir / "TOMD" / seq / "Lux" / "illuminance.csv", delimiter=",", skiprows=1
        )
        lux_tables[seq] = rows
    ds = _load(converted, "sequences", SEQS[2])
    assert len(ds) == 30
    # rows come file by file within a window; every sweep once
    assert sorted(ds[schema.FRAME_INDEX]) == list(range(30))
    ds = ds.sort(schema.FRAME_INDEX)
    for row in ds.select(range(0, 30, 7)):
        seq, t = row[schema.SEQUENCE], row[schema.TIMESTAMP]
        src = synth_dir / "TOMD" / seq
        left = cv2.cvtColor(
            cv2.imread(str(src / "Images/left" / f"{row[schema.LEFT_TIMESTAMP]}.png")),
            cv2.COLOR_BGR2RGB,
        )
        assert np.array_equal(decode_image(row[schema.LEFT]), left)
        right = cv2.cvtColor(
            cv2.imread(str(src / "Images/right" / f"{row[schema.RIGHT_TIMESTAMP]}.png")),
            cv2.COLOR_BGR2RGB,
        )
        assert np.array_equal(decode_image(row[schema.RIGHT]), right)
        cloud = np.load(src / "Pointclouds" / f"{t}.npy")
        want = project_to_depth(cloud[:, :3], calib)
        got = decode_depth(row[schema.SPARSE_DEPTH])
        assert np.array_equal(got > 0, want > 0)
        assert np.max(np.abs(got - want)) <= 1 / 512 + 1e-6  # lossless to 1/256 m
        dense = decode_depth(row[schema.DENSE_DEPTH])
        assert (dense > 0).sum() > (got > 0).sum()
        mask = load_mask(synth_dir / "annotations" / seq / f"{row[schema.LEFT_TIMESTAMP]}.png")
        assert np.array_equal(decode_mask_png(row[schema.MASK]), mask.astype(np.uint8))
        # lux: the CSV value at the LiDAR time (samples share the 10 Hz clock)
        tab = lux_tables[seq]
        i = int(np.argmin(np.abs(tab[:, 0] - t / 1e9)))
        assert row[schema.LUX] == pytest.approx(tab[i, 1], abs=0.01)
        assert row[schema.ILLUMINATION] == int(illumination_index(row[schema.LUX]))
        assert json.loads(row[schema.CALIBRATION])["image_size"] == [64, 36]
        assert row[schema.GNSS]["status"] == 2
        assert row[schema.IMU]["orientation"]["w"] is not None


def test_every_config_and_split_loads(converted):
    info = json.loads((converted / schema.INFO_FILE).read_text())
    assert info["format_version"] == schema.FORMAT_VERSION
    for config, c in info["configs"].items():
        for split, s in c["splits"].items():
            assert (
                len(datasets.load_dataset(str(converted), config, split=split)) == s["num_examples"]
            )
    by_seq = info["configs"][schema.ANNOTATED_BY_SEQUENCE]["splits"]
    seqs = {
        s: set(_load(converted, schema.ANNOTATED_BY_SEQUENCE, s)[schema.SEQUENCE])
        for s in schema.SPLITS
    }
    assert all(len(v) == 1 for v in seqs.values())
    assert len(set().union(*seqs.values())) == 3
    assert sum(by_seq[s]["num_examples"] for s in schema.SPLITS) == 90
    # accounting: every LiDAR sweep read is kept or dropped, annotations all matched
    for seq in SEQS:
        a = info["accounting"][seq]
        assert a["kept"] + sum(a["dropped"].values()) == a["lidar_read"] == 30
        assert a["annotations"] == {"read": 30, "matched": 30, "unmatched": [], "unreadable": []}
    card = (converted / schema.CARD_FILE).read_text()
    assert f"tomd_format_version: '{schema.FORMAT_VERSION}'" in card
    assert "near-duplicates" in card
    assert not list(converted.rglob("*.py"))
    rep = validate_repository(converted)
    assert rep.ok, rep.render()
    # every frame is stored once: the three configs share the 90 rows' files
    assert rep.rows == 90
    files = info["files"]
    for config, c in info["configs"].items():
        for split in c["splits"].values():
            assert set(split["files"]) <= set(files), config
    ann = {p for s in info["configs"]["annotated"]["splits"].values() for p in s["files"]}
    by_seq = {
        p for s in info["configs"]["annotated_by_sequence"]["splits"].values() for p in s["files"]
    }
    assert ann == by_seq == set(files)
    assert sum(f["rows"] for f in files.values()) == 90


def test_streaming(converted):
    it = datasets.load_dataset(str(converted), "annotated", split="test_low", streaming=True)
    rows = list(it)
    assert len(rows) == len(datasets.load_dataset(str(converted), "annotated", split="test_low"))
    assert all(r[schema.ILLUMINATION] == 0 for r in rows)


def test_released_layout_gives_the_same_rows(converted, synth_dir, tmp_path):
    out = tmp_path / "rel"
    res = convert(
        [synth_dir / "TOMD"],
        out,
        ConvertOptions(configs=(schema.ANNOTATED,), explicit_configs=True, progress=False),
    )
    assert [s.calibration for s in res.info.sources] == ["calibration.txt"] * 3
    for split in ("train", "test_medium"):
        a, b = _load(converted, "annotated", split), _load(out, "annotated", split)
        assert a[schema.TIMESTAMP] == b[schema.TIMESTAMP]
        # the bags carry raw bgra8 (re-encoded), the release PNGs (passed through):
        # other bytes, the same pixels
        for ra, rb in zip(a[schema.LEFT], b[schema.LEFT], strict=True):
            assert np.array_equal(decode_image(ra), decode_image(rb))
        assert a[schema.LUX] == pytest.approx(b[schema.LUX], abs=0.006)
    assert validate_repository(out, decode=False).ok


def test_released_images_are_passed_through(synth_dir, tmp_path):
    """Every stored left/right image is the release's PNG file, byte for byte."""
    import hashlib

    out = tmp_path / "rel"
    res = convert([synth_dir / "TOMD"], out, ConvertOptions(progress=False))
    assert res.info.pass_through.stored == {"left": 90, "right": 90}
    assert res.info.pass_through.passed == {"left": 90, "right": 90}
    assert "`left`: 90 of 90 images are the recorded bytes" in (out / schema.CARD_FILE).read_text()
    seen = 0
    for seq in SEQS:
        ds = _load(out, "sequences", seq)
        for row in ds:
            src = synth_dir / "TOMD" / seq / "Images"
            for col, ts, side in (
                (schema.LEFT, schema.LEFT_TIMESTAMP, "left"),
                (schema.RIGHT, schema.RIGHT_TIMESTAMP, "right"),
            ):
                want = hashlib.sha256((src / side / f"{row[ts]}.png").read_bytes()).hexdigest()
                assert hashlib.sha256(row[col]["bytes"]).hexdigest() == want
                seen += 1
    assert seen == 180


def test_bag_jpeg_images_are_passed_through(tmp_path):
    """A bag's CompressedImage JPEG is stored as it was recorded, not re-encoded as PNG."""
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    src = tmp_path / "jpeg"
    cfg = SynthConfig(
        sequences=1, duration_s=1.0, image_size=(64, 36), lidar_beams=16, lidar_columns=128
    )
    write_synth(
        src,
        cfg,
        SynthOptions(formats=("bag",), image_encoding="jpeg", jobs=1),
        progress=False,
    )
    out = tmp_path / "out"
    res = convert(
        [src / "bags"],
        out,
        ConvertOptions(configs=(schema.SEQUENCES,), explicit_configs=True, progress=False),
    )
    assert res.info.pass_through.passed == {"left": 10, "right": 10}
    ds = _load(out, schema.SEQUENCES, "TOMD_06_14_24_part1")
    assert len(ds) == 10
    for row in ds:
        for col in (schema.LEFT, schema.RIGHT):
            assert row[col]["bytes"][:3] == b"\xff\xd8\xff"  # JPEG, as recorded
            assert decode_image(row[col]).shape == (36, 64, 3)


def test_convert_does_not_load_datasets(synth_dir, tmp_path):
    """Conversion writes Parquet and the card with pyarrow alone: no second of start-up
    for ``datasets`` in every process (a ``--shard`` job on a scheduler is one process)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from tomd_datasets.dataset import ConvertOptions, convert\n"
        f"convert([{str(synth_dir / 'TOMD')!r}], {str(tmp_path / 'out')!r}, "
        "ConvertOptions(progress=False))\n"
        "print(sorted(m for m in ('datasets', 'torch', 'rosbags', "
        "'tomd_datasets.dataset.loading') if m in sys.modules))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "out" / schema.INFO_FILE).is_file()
