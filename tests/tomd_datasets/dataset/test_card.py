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


def _card_yaml_by_datasets(info: dict, static: dict) -> dict:
    """The card's YAML as ``datasets``' own classes write it (the reference)."""
    import datasets
    from datasets.info import DatasetInfo, DatasetInfosDict
    from datasets.splits import SplitDict, SplitInfo
    from datasets.utils.metadata import MetadataConfigs
    from huggingface_hub import DatasetCardData

    from tomd_datasets.dataset._card import card_data

    data = DatasetCardData(**card_data(info, static).to_dict())
    data.pop("configs"), data.pop("dataset_info")
    configs, infos = {}, {}
    for name, c in info["configs"].items():
        files = [
            {"split": s, "path": v["patterns"][0] if len(v["patterns"]) == 1 else v["patterns"]}
            for s, v in c["splits"].items()
        ]
        configs[name] = {"data_files": files}
        if name == info["default_config"]:
            configs[name]["default"] = True
        splits = SplitDict()
        for s, v in c["splits"].items():
            splits.add(SplitInfo(name=s, num_bytes=v["num_bytes"], num_examples=v["num_examples"]))
        infos[name] = DatasetInfo(
            features=datasets.Features(schema.features(schema.SEQUENCES)),  # every config
            splits=splits,
            download_size=c["download_size"],
            dataset_size=c["dataset_size"],
        )
    MetadataConfigs(configs).to_dataset_card_data(data)
    DatasetInfosDict(infos).to_dataset_card_data(data)
    return data.to_dict()


@pytest.mark.parametrize("keep", ["all", "one", "default"])
def test_the_yaml_is_what_datasets_writes(info, keep):
    """configs: and dataset_info: are written without datasets, in datasets' own form."""
    static = yaml.safe_load((template_dir() / "card_metadata.yaml").read_text())
    info = json.loads(json.dumps(info))
    if keep == "one":  # one config: datasets writes dataset_info as a mapping, name first
        info["configs"] = {schema.SEQUENCES: info["configs"][schema.SEQUENCES]}
        info["default_config"] = schema.SEQUENCES
    elif keep == "default":  # a config named "default" loses its name
        info["configs"] = {"default": info["configs"][schema.ANNOTATED]}
        info["default_config"] = "default"
    assert len(info["configs"]) == (3 if keep == "all" else 1)
    ours = card_yaml(info, static)
    want = _card_yaml_by_datasets(info, static)
    assert ours == want
    # the same YAML text, keys in the same order
    assert yaml.safe_dump(ours, sort_keys=False) == yaml.safe_dump(want, sort_keys=False)


def test_the_card_text_is_what_huggingface_hub_writes(info):
    """render_card renders the template itself; DatasetCard.from_template is the reference."""
    from tomd_datasets.dataset._card import card_data

    tdir = template_dir()
    static = yaml.safe_load((tdir / "card_metadata.yaml").read_text())
    text = render_card(info, repo="my-lab/tomd")
    # the same values render_card passes, read back from the card it wrote
    card = DatasetCard(text)
    assert card.data.to_dict() == card_yaml(info, static)
    values = {
        "writer": info["writer"],
        "requires": info["requires"],
        "format_version": info["format_version"],
        "repo": "my-lab/tomd",
        "ratios": ":".join(f"{r:g}" for r in info["settings"]["ratios"]),
        "seed": str(info["settings"]["seed"]),
        "completion": info["settings"]["completion"],
        "license": info["settings"]["license"],
    }
    from tomd_datasets.dataset import _card

    values.update(
        configs_table=_card._configs_table(info),
        splits_table=_card._splits_table(info),
        pass_through=_card._pass_through(info),
        notes=_card._notes(info),
        columns_table=_card.markdown_table(
            ["column", "content"], [[f"`{k}`", v] for k, v in schema.COLUMNS.items()]
        ),
        sources_table=_card._sources_table(info),
        citation=(tdir / "citation.bib").read_text(),
        croissant_version=schema.CROISSANT_VERSION,
    )
    want = DatasetCard.from_template(
        card_data(info, static), template_path=str(tdir / "card_template.md"), **values
    )
    assert text == str(want)
