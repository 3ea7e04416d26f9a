"""Model cards with per-illumination metrics in the Hub's model-index, read back with
huggingface_hub's own card parser."""

from __future__ import annotations

import json
import math

import pytest
import torch
from huggingface_hub import ModelCard, metadata_load

import model_zoo
from model_zoo.benchmark import BenchmarkError, write_model_card
from model_zoo.benchmark.cards import card_dataset, card_metrics
from model_zoo.cli import main

NAME = "dmf_mixed_rgb_rgdd"


def _tiny():
    torch.manual_seed(0)
    return model_zoo.create_model(NAME, **model_zoo.get_model_spec(NAME).tiny_kwargs)


def _index(card_path):
    """(split, metric config, metric type) → value, from the parsed card."""
    results = ModelCard.load(card_path).data.eval_results
    out = {}
    for r in results:
        assert r.task_type == "image-segmentation"
        assert r.dataset_name == "TOMD"
        assert r.dataset_config == "annotated"
        out[(r.dataset_split, r.metric_config, r.metric_type)] = r.metric_value
    return out


def test_save_pretrained_writes_the_model_index(tmp_path):
    metrics = {
        "low": {"accuracy": 95.62, "iou": 89.62, "f1": 94.37},
        "medium": {"iou": 93.05, "precision": math.nan},  # undefined: left out
        "high": {"iou": 82.01},
        "unknown": {"iou": 50.0},
        "overall": {"accuracy": 95.85, "iou": 89.16, "f1": 94.27, "fps": 25.58},
    }
    _tiny().save_pretrained(
        tmp_path,
        model_card_kwargs={"metrics": metrics, "dataset": {"type": "my-lab/tomd"}},
    )
    card = tmp_path / "README.md"
    assert _index(card) == {
        ("test_low", None, "accuracy"): 95.62,
        ("test_low", None, "iou"): 89.62,
        ("test_low", None, "f1"): 94.37,
        ("test_medium", None, "iou"): 93.05,
        ("test_high", None, "iou"): 82.01,
        ("test", "unknown", "iou"): 50.0,  # no split holds exactly the lux-less frames
        ("test", None, "accuracy"): 95.85,
        ("test", None, "iou"): 89.16,
        ("test", None, "f1"): 94.27,
    }
    meta = metadata_load(card)
    assert meta["model-index"][0]["name"] == NAME
    datasets = {r["dataset"]["type"] for r in meta["model-index"][0]["results"]}
    assert datasets == {"my-lab/tomd"}
    assert "| low (0-100 lx) | 95.62 | 89.62 | 94.37 | - |" in card.read_text()
    # the card does not get in the way of loading the weights
    assert model_zoo.from_pretrained(str(tmp_path)).model_name == NAME


def test_no_metrics_no_model_index(tmp_path):
    _tiny().save_pretrained(tmp_path)
    assert ModelCard.load(tmp_path / "README.md").data.eval_results is None
    assert "model-index" not in metadata_load(tmp_path / "README.md")


def test_evaluate_update_card(tiny_repo, tmp_path, capsys):
    weights = tmp_path / "weights"
    _tiny().save_pretrained(weights)
    out = tmp_path / "r.json"
    argv = ["evaluate", str(tiny_repo), "--weights", str(weights), "--size", "32x18"]
    assert main([*argv, "--out", str(out), "--update-card", "--quiet"]) == 0
    assert f"wrote {weights / 'README.md'}" in capsys.readouterr().out
    result = json.loads(out.read_text())
    index = _index(weights / "README.md")
    want = {}
    for level, entry in [*result["by_illumination"].items(), ("overall", result["overall"])]:
        split = "test" if level == "overall" else f"test_{level}"
        for m in ("accuracy", "precision", "recall", "iou", "f1"):
            if entry[m] is not None:
                want[(split, None, m)] = round(100 * entry[m], 4)
    assert index == want
    assert len(want) >= 4 * 4  # low, medium, high, overall
    assert card_metrics(result)["overall"]["fps"] == result["speed"]["fps"]
    text = (weights / "README.md").read_text()
    assert "Measured on TOMD (`tomd`), config `annotated`, split `test`" in text


def test_update_card_needs_a_weights_folder(tiny_repo, capsys):
    argv = ["evaluate", str(tiny_repo), "--model", NAME, "--tiny", "--update-card", "--quiet"]
    assert main(argv) == 2
    assert "--update-card needs --weights FOLDER" in capsys.readouterr().err


def test_write_model_card_checks_the_result(site_results, tmp_path):
    predictions = json.loads(site_results["paths"][1].read_text())
    with pytest.raises(BenchmarkError, match="not of the model"):
        write_model_card(_tiny(), predictions, site_results["weights"])
    model = json.loads(site_results["paths"][0].read_text())
    with pytest.raises(BenchmarkError, match="not a folder"):
        write_model_card(_tiny(), model, tmp_path / "missing")
    hub = {**model, "dataset": {**model["dataset"], "repository": "my-lab/tomd"}}
    assert card_dataset(hub)["type"] == "my-lab/tomd"
    assert card_dataset(model)["type"] == "tomd"  # a local folder is not a Hub id
