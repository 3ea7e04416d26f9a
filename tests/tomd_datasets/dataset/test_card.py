"""The dataset card: huggingface_hub's DatasetCard.from_template over loading_script/."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from huggingface_hub import DatasetCard

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._card import card_from_template, card_yaml, render_card, template_dir
from tomd_datasets.errors import DatasetError


@pytest.fixture(scope="module")
def info(converted: Path) -> dict:
    return json.loads((converted / schema.INFO_FILE).read_text())


def test_the_written_card_is_the_template_filled(converted, info):
    text = render_card(info)
    assert (converted / schema.CARD_FILE).read_text() == text  # what convert wrote
    card = DatasetCard(text)
    static = yaml.safe_load((template_dir() / "card_metadata.yaml").read_text())
    assert card.data.to_dict() == card_yaml(info, static)  # the YAML is the generated one
    assert "{{" not in text.replace("{{TOMD}", "")  # every name filled
    assert "{%" not in text
    # values from tomd_info.json in the prose
    assert f"TOMD format\n{info['format_version']}" in card.text
    assert f"`{info['writer']}`" in card.text
    for seq in info["accounting"]:
        assert f"| `{seq}` |" in card.text
    assert "| `annotated` (default) |" in card.text
    # the citation is shown as written (its braces are BibTeX's, not the template's)
    assert "title   = {{TOMD}: A Trail-based" in card.text
    assert text.endswith("}\n```\n")


def test_repo_id_in_the_examples(info):
    text = render_card(info, repo="my-lab/tomd")
    assert 'load_dataset("my-lab/tomd", "annotated", split="test_low")' in text


def test_unknown_or_broken_placeholders_are_errors(tmp_path):
    from huggingface_hub import DatasetCardData

    data = DatasetCardData(license="mit")
    good = tmp_path / "good.md"
    good.write_text("---\n{{ card_data }}\n---\n\nby {{ writer }}\n")
    card = card_from_template(DatasetCard, data, good, writer="me")
    assert card.data.license == "mit"
    assert card.text.strip() == "by me"
    with pytest.raises(DatasetError, match="unknown placeholder.*writer"):
        card_from_template(DatasetCard, data, good)  # Jinja would leave it empty
    broken = tmp_path / "broken.md"
    broken.write_text("---\n{{ card_data }}\n---\n\n{{ writer \n")
    with pytest.raises(DatasetError, match="broken.md: line"):
        card_from_template(DatasetCard, data, broken, writer="me")
    with pytest.raises(ValueError, match="unknown placeholder"):
        card_from_template(DatasetCard, data, good, error=ValueError)
