"""Model cards from templates/model_card.md (ModelCard.from_template), read back by the Hub's parser."""

from __future__ import annotations

import math

from huggingface_hub import ModelCard

from model_zoo import hub, model_card

NAME = "dmf_mixed_rgb_rgdd"


def _headings(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("#")]


def test_hub_reexports_the_card_builders():
    assert hub.build_model_card is model_card.build_model_card
    assert hub.eval_results is model_card.eval_results
    assert hub.EVAL_DATASET is model_card.EVAL_DATASET


def test_full_card(tiny_model):
    model = tiny_model(NAME)
    metrics = {"low": {"iou": 81.25, "f1": math.nan}, "overall": {"accuracy": 93.0, "fps": 12.5}}
    card = model.generate_model_card(
        training_data="TOMD train split",
        metrics=metrics,
        dataset={"type": "my-lab/tomd", "split": "test", "metric_version": "1.0"},
        notes="trained *briefly*",
    )
    text = str(card)
    assert "{{" not in text
    assert "{%" not in text
    parsed = ModelCard(text)
    assert parsed.data.model_name == NAME
    assert {(r.dataset_split, r.metric_type) for r in parsed.data.eval_results} == {
        ("test_low", "iou"),  # NaN F1: undefined, left out
        ("test", "accuracy"),
    }
    assert _headings(parsed.text) == [
        f"# {NAME}",
        "## Architecture",
        "## Inputs",
        "## Usage",
        "## Training data",
        "## Metrics of these weights",
        "## Reported in the paper for this configuration",
        "## Notes",
    ]
    assert "split `test`, metric version 1.0 (per cent" in text
    assert "(`my-lab/tomd`)" in text
    assert "| overall | 93.00 | - | - | 12.50 |" in text
    assert '- `model_name`: `"dmf_mixed_rgb_rgdd"`' in text
    assert 'logits = model({"rgb": rgb, "rgd_d": rgd_d})' in text
    assert "| `rgd_d` | (B, 3, H, W) | float |" in text
    assert f"{sum(p.numel() for p in model.parameters()):,} parameters" in text
    assert text.endswith("trained *briefly*\n")


def test_bare_card_says_what_is_missing(tiny_model):
    model = tiny_model("dmf_none_rgb_rgb")
    text = str(model.generate_model_card())
    assert ModelCard(text).data.eval_results is None
    assert "Not recorded with these weights." in text
    assert "## Metrics of these weights\n\nNot evaluated.\n" in text
    assert "## Notes" not in text
    # a model built outside the registry: its class's own first doc line, no paper section
    model.model_name = None
    text = str(model.generate_model_card())
    assert "# DynamicFusionNet" in text
    assert "## Reported in the paper" not in text
