from __future__ import annotations

import json

import pytest

from tomd_datasets.dataset import schema


def _types(obj):
    if isinstance(obj, dict):
        if "_type" in obj:
            yield obj["_type"]
        for v in obj.values():
            yield from _types(v)


@pytest.mark.parametrize("config", schema.CONFIGS)
def test_features_readable_by_datasets_3(config):
    # datasets >= 4 writes list features as "List", which 3.x cannot read
    feats = schema.features(config).to_dict()
    assert set(_types(feats)) <= {"Value", "Image", "ClassLabel"}
    assert json.loads(json.dumps(feats)) == feats


def test_columns_documented_and_ordered():
    ann = list(schema.features(schema.ANNOTATED))
    seq = list(schema.features(schema.SEQUENCES))
    # the configs share their files, so they share one schema
    assert ann == seq
    assert set(seq) == set(schema.COLUMNS)
    assert schema.features(schema.ANNOTATED)[schema.ILLUMINATION].names == ["low", "medium", "high"]


def test_paths_and_names():
    group = schema.labelled_group("train", "low")
    assert schema.piece_path("TOMD_06-14-24 part1", 2, group, 1) == (
        "data/TOMD_06_14_24_part1/w00002-train-low-001.parquet"
    )
    assert schema.piece_glob(None, "test") == "data/*/*-test-*.parquet"
    assert schema.piece_glob("s 1", "low") == "data/s_1/*-low-*.parquet"
    assert schema.piece_glob("s 1", "") == "data/s_1/*.parquet"
    assert schema.split_name("TOMD_06-14-24 part1") == "TOMD_06_14_24_part1"
    assert schema.parse_version("1.0") == (1, 0)
    with pytest.raises(ValueError, match="1.0"):
        schema.parse_version("v1")
    with pytest.raises(ValueError, match="unknown config"):
        schema.features("nope")


def test_arrow_schema_and_yaml_are_datasets_own():
    """Built without datasets, they are what datasets makes of the features."""
    feats = schema.features(schema.SEQUENCES)
    assert feats.to_dict() == schema.features_dict()
    # the same fields, and the same "huggingface" metadata, byte for byte
    assert schema.arrow_schema().equals(feats.arrow_schema, check_metadata=True)
    assert schema.features_yaml() == feats._to_yaml_list()
    names = {"0": "low", "1": "medium", "2": "high"}
    ill = next(f for f in schema.features_yaml() if f["name"] == schema.ILLUMINATION)
    assert ill["dtype"] == {"class_label": {"names": names}}
