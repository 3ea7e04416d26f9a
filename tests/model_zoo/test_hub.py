"""Saving, loading and sharing weights: safetensors only, strict, clear errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

import model_zoo
from model_zoo import DynamicFusionNet, OFFNet, PretrainedError, PretrainedNotFoundError
from model_zoo.errors import ModelError

NAME = "dmf_mixed_rgb_rgdd"


@pytest.fixture
def saved(tmp_path: Path, tiny_model) -> tuple[Path, model_zoo.HubModel]:
    model = tiny_model(NAME, seed=5).eval()
    directory = tmp_path / "saved"
    model.save_pretrained(directory)
    return directory, model


@pytest.fixture(autouse=True)
def _no_torch_load(monkeypatch: pytest.MonkeyPatch) -> None:
    # Weights load from safetensors only: nothing in these tests may unpickle.
    def refuse(*args, **kwargs):
        raise AssertionError("torch.load must never be called")

    monkeypatch.setattr(torch, "load", refuse)


def outputs(model, make_inputs) -> torch.Tensor:
    with torch.no_grad():
        return model.eval()(make_inputs(model.required_inputs))


def test_config_records_class_name_and_inputs(saved) -> None:
    directory, _ = saved
    config = json.loads((directory / "config.json").read_text())
    assert config["architecture"] == "DynamicFusionNet"
    assert config["model_name"] == NAME
    assert config["inputs"] == ["rgb", "rgd_d"]
    assert config["tomd_format_version"] == 1
    assert config["backbone"] == "test_resnet"
    assert config["kernel_sizes"] == [1, 3, 5, 7]


def test_backbone_pretrained_is_never_saved_as_true(tiny_model, tmp_path: Path) -> None:
    model = tiny_model(NAME)
    model.backbone_pretrained = True  # as if built with ImageNet weights
    model.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["backbone_pretrained"] is False


def test_model_card(tiny_model, tmp_path: Path) -> None:
    model = tiny_model(NAME)
    model.save_pretrained(
        tmp_path,
        model_card_kwargs={
            "training_data": "TOMD train split",
            "metrics": {"low": {"iou": 81.25, "f1": 89.5}, "overall": {"accuracy": 93.0}},
        },
    )
    card = (tmp_path / "README.md").read_text()
    assert card.startswith("---\n")
    assert "library_name: tomd-datasets" in card
    assert "license: mit" in card
    assert "# dmf_mixed_rgb_rgdd" in card
    assert "| `rgd_d` | (B, 3, H, W) |" in card
    assert "TOMD train split" in card
    assert "| low (0-100 lx) | - | 81.25 | 89.50 |" in card
    # the paper's figures, labelled as such
    assert "not measured on these weights" in card
    assert "| overall | 95.85 | 89.16 | 94.27 | 25.58 |" in card


def test_class_from_pretrained_and_dispatch_agree(saved, make_inputs) -> None:
    directory, model = saved
    expected = outputs(model, make_inputs)
    via_class = DynamicFusionNet.from_pretrained(directory)
    via_zoo = model_zoo.from_pretrained(str(directory))
    via_create = model_zoo.create_model(NAME, pretrained=str(directory))
    for loaded in (via_class, via_zoo, via_create):
        assert torch.equal(outputs(loaded, make_inputs), expected)


def test_overrides_apply_on_top_of_the_saved_config(saved) -> None:
    directory, _ = saved
    assert model_zoo.from_pretrained(directory, dropout=0.3).head.dropout.p == pytest.approx(0.3)


def test_loading_into_the_wrong_class_or_name_is_refused(saved) -> None:
    directory, _ = saved
    with pytest.raises(PretrainedError, match="holds a DynamicFusionNet, not a OFFNet"):
        OFFNet.from_pretrained(directory)
    with pytest.raises(
        PretrainedError, match="holds 'dmf_mixed_rgb_rgdd', not 'dmf_mixed_rgb_rgds'"
    ):
        model_zoo.create_model("dmf_mixed_rgb_rgds", pretrained=str(directory))


def test_load_weights_cross_loads_on_purpose(saved, tiny_model, make_inputs) -> None:
    directory, model = saved
    sibling = tiny_model("dmf_mixed_rgb_rgds", seed=9)  # same shapes, other input 2
    model_zoo.load_weights(sibling, directory)
    for a, b in zip(sibling.state_dict().values(), model.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_missing_things_are_not_found_errors(saved, tmp_path: Path) -> None:
    directory, _ = saved
    with pytest.raises(PretrainedNotFoundError, match="not a directory"):
        model_zoo.from_pretrained(tmp_path / "nowhere")
    assert issubclass(PretrainedNotFoundError, FileNotFoundError)
    assert issubclass(PretrainedNotFoundError, ModelError)

    no_weights = tmp_path / "no-weights"
    shutil.copytree(directory, no_weights)
    (no_weights / "model.safetensors").unlink()
    with pytest.raises(PretrainedNotFoundError, match="has no model.safetensors"):
        model_zoo.from_pretrained(no_weights)

    no_config = tmp_path / "no-config"
    shutil.copytree(directory, no_config)
    (no_config / "config.json").unlink()
    with pytest.raises(PretrainedNotFoundError, match="config.json"):
        model_zoo.from_pretrained(no_config)
    with pytest.raises(PretrainedNotFoundError, match="config.json"):
        DynamicFusionNet.from_pretrained(no_config)


def test_pickle_weights_are_never_loaded(saved, tmp_path: Path) -> None:
    directory, _ = saved
    pickled = tmp_path / "pickled"
    shutil.copytree(directory, pickled)
    (pickled / "model.safetensors").unlink()
    (pickled / "pytorch_model.bin").write_bytes(b"\x80\x04 a pickle would go here")
    # huggingface_hub's own mixin would fall back to torch.load here
    with pytest.raises(PretrainedNotFoundError, match="has no model.safetensors"):
        DynamicFusionNet.from_pretrained(pickled)


@pytest.mark.parametrize(
    "damage",
    [
        lambda data: data[: len(data) // 2],  # truncated
        lambda data: b"\xff" * 8 + data[8:],  # header length destroyed
        lambda data: b"not a safetensors file at all",
    ],
)
def test_corrupt_safetensors_is_a_model_error(saved, tmp_path: Path, damage) -> None:
    directory, _ = saved
    corrupt = tmp_path / "corrupt"
    shutil.copytree(directory, corrupt)
    weights = corrupt / "model.safetensors"
    weights.write_bytes(damage(weights.read_bytes()))
    with pytest.raises(PretrainedError, match="not a readable safetensors file"):
        model_zoo.from_pretrained(corrupt)


def test_wrong_shapes_missing_and_extra_tensors_are_named(saved, tmp_path: Path) -> None:
    directory, _ = saved
    # a config that builds a narrower head than the saved weights
    narrow = tmp_path / "narrow"
    shutil.copytree(directory, narrow)
    config = json.loads((narrow / "config.json").read_text())
    config["reduced_channels"] = 8
    (narrow / "config.json").write_text(json.dumps(config))
    with pytest.raises(PretrainedError, match=r"wrong shape: head\.bottleneck\.conv\.weight"):
        model_zoo.from_pretrained(narrow)

    tampered = tmp_path / "tampered"
    shutil.copytree(directory, tampered)
    state = load_file(tampered / "model.safetensors")
    del state["head.classifier.weight"]
    state["extra.tensor"] = torch.zeros(3)
    save_file(state, tampered / "model.safetensors")
    with pytest.raises(PretrainedError) as info:
        model_zoo.from_pretrained(tampered)
    message = str(info.value)
    assert "1 missing: head.classifier.weight" in message
    assert "1 unexpected: extra.tensor" in message


def test_bad_configs(saved, tmp_path: Path) -> None:
    directory, _ = saved
    for key, value, match in [
        ("tomd_format_version", 99, "tomd_format_version 99"),
        ("architecture", "Nope", "unknown architecture 'Nope'"),
    ]:
        bad = tmp_path / key
        shutil.copytree(directory, bad)
        config = json.loads((bad / "config.json").read_text())
        config[key] = value
        (bad / "config.json").write_text(json.dumps(config))
        with pytest.raises(PretrainedError, match=match):
            model_zoo.from_pretrained(bad)
    broken = tmp_path / "broken"
    shutil.copytree(directory, broken)
    (broken / "config.json").write_text("{not json")
    with pytest.raises(PretrainedError, match="not valid JSON"):
        model_zoo.from_pretrained(broken)


def test_strict_false_is_refused(saved) -> None:
    directory, _ = saved
    with pytest.raises(PretrainedError, match="strictly"):
        DynamicFusionNet.from_pretrained(directory, strict=False)


# -- through the loopback Hub -----------------------------------------------------


def test_push_to_hub_then_from_pretrained(hub, tiny_model, make_inputs) -> None:
    model = tiny_model(NAME, seed=11).eval()
    url = model.push_to_hub("tomd/tiny-mixed", model_card_kwargs={"training_data": "synthetic"})
    first = hub.head("tomd/tiny-mixed")
    assert url.endswith(f"/tomd/tiny-mixed/commit/{first}")
    files = hub.files("tomd/tiny-mixed")
    assert {"config.json", "model.safetensors", "README.md"} <= set(files)
    assert b"synthetic" in files["README.md"]
    expected = outputs(model, make_inputs)

    loaded = model_zoo.from_pretrained("tomd/tiny-mixed")
    assert torch.equal(outputs(loaded, make_inputs), expected)
    assert torch.equal(
        outputs(model_zoo.create_model(NAME, pretrained="tomd/tiny-mixed"), make_inputs), expected
    )
    assert ("HEAD", "/tomd/tiny-mixed/resolve/main/model.safetensors") in hub.requests

    # a second push moves main; the first commit stays loadable by its id
    retrained = tiny_model(NAME, seed=12)
    retrained.push_to_hub("tomd/tiny-mixed")
    assert hub.head("tomd/tiny-mixed") != first
    newer = model_zoo.from_pretrained("tomd/tiny-mixed")
    assert not torch.equal(outputs(newer, make_inputs), expected)
    pinned = model_zoo.from_pretrained("tomd/tiny-mixed", revision=first)
    assert torch.equal(outputs(pinned, make_inputs), expected)


def test_hub_errors_are_model_errors(hub, tiny_model) -> None:
    with pytest.raises(PretrainedNotFoundError, match="tomd/missing"):
        model_zoo.from_pretrained("tomd/missing")
    with pytest.raises(PretrainedNotFoundError):
        DynamicFusionNet.from_pretrained("tomd/missing")
    hub.create_repo("tomd/config-only")
    config = tiny_model(NAME).saved_config()
    hub.commit("tomd/config-only", {"config.json": json.dumps(config)})
    with pytest.raises(PretrainedNotFoundError, match="model.safetensors"):
        model_zoo.from_pretrained("tomd/config-only")
    tiny_model(NAME).push_to_hub("tomd/ok")
    with pytest.raises(PretrainedNotFoundError):
        model_zoo.from_pretrained("tomd/ok", revision="no-such-branch")


def test_offline_loads_from_the_cache_a_download_left(
    hub, hubserver, tiny_model, make_inputs, tmp_path
) -> None:
    model = tiny_model(NAME, seed=13)
    model.push_to_hub("tomd/cached")
    model_zoo.from_pretrained("tomd/cached")  # fills the cache
    served = len(hub.requests)
    with hubserver.use_hub(None, cache_dir=tmp_path / "hf-cache", offline=True):
        loaded = model_zoo.from_pretrained("tomd/cached")
        with pytest.raises(PretrainedNotFoundError):
            model_zoo.from_pretrained("tomd/never-downloaded")
    assert len(hub.requests) == served  # offline: not one request
    assert torch.equal(outputs(loaded, make_inputs), outputs(model, make_inputs))


def test_offline_loads_a_hand_made_cache(offline_hub: Path, saved, make_inputs) -> None:
    directory, model = saved
    sha = "0123456789abcdef0123456789abcdef01234567"
    repo = offline_hub / "models--tomd--handmade"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(sha)
    shutil.copytree(directory, repo / "snapshots" / sha)
    loaded = model_zoo.from_pretrained("tomd/handmade")
    assert torch.equal(outputs(loaded, make_inputs), outputs(model, make_inputs))
    assert torch.equal(
        outputs(DynamicFusionNet.from_pretrained("tomd/handmade", revision=sha), make_inputs),
        outputs(model, make_inputs),
    )
    with pytest.raises(PretrainedNotFoundError):
        model_zoo.from_pretrained("tomd/elsewhere")
