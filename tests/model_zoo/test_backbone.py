"""ImageNet backbone initialisation: the Hub's timm weights or a local file, strictly loaded."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

import model_zoo
from model_zoo._backbone import (
    BackboneWeightsError,
    BackboneWeightsNotFoundError,
    imagenet_weights_id,
)
from model_zoo.dcm import DynamicFusionNet
from model_zoo.errors import ModelError
from tomd_datasets.errors import TomdError

NAME = "dmf_mixed_rgb_rgdd"  # two inputs: per-input batch-norm copies in the backbone
TINY_REPO = "timm/test_resnet.r160_in1k"
_COPY = re.compile(r"\.norms\.\d+\.")


def assert_backbone_is(model: DynamicFusionNet, file: dict[str, torch.Tensor]) -> int:
    """Every backbone tensor (each batch-norm copy included) equals the file's; returns the count."""
    checked = 0
    for key, value in model.backbone.state_dict().items():
        plain = _COPY.sub(".", key)
        if plain.endswith("num_batches_tracked") and plain not in file:
            continue
        assert torch.equal(value, file[plain]), key
        checked += 1
    return checked


def test_the_paper_backbone_takes_torchvisions_imagenet_weights() -> None:
    # DRN-A-50 starts from torchvision's ResNet-50, not timm's default a1_in1k recipe
    assert imagenet_weights_id("resnet50") == "timm/resnet50.tv_in1k"
    assert imagenet_weights_id("resnet50.a1_in1k") == "timm/resnet50.a1_in1k"
    assert imagenet_weights_id("test_resnet") == TINY_REPO
    with pytest.raises(BackboneWeightsNotFoundError, match="no Hub weights"):
        imagenet_weights_id("no_such_net")


def test_resnet50_tv_in1k_from_the_loopback_hub(hub, imagenet_like, tmp_path: Path) -> None:
    path = imagenet_like("resnet50")
    hub.create_repo("timm/resnet50.tv_in1k")
    hub.commit("timm/resnet50.tv_in1k", {"model.safetensors": path})
    # the paper's backbone at output stride 8, a small head (no forward pass here)
    model = DynamicFusionNet(
        "rgb",
        "rgd_d",
        backbone="resnet50",
        reduced_channels=16,
        bottleneck_channels=32,
        backbone_pretrained=True,
    )
    file = load_file(str(path))
    own = model.backbone.state_dict()
    for key in ("conv1.weight", "layer3.0.downsample.0.weight", "layer4.2.conv3.weight"):
        assert torch.equal(own[key], file[key]), key
    for key in ("bn1.running_mean", "layer2.1.bn2.running_var", "layer4.2.bn3.weight"):
        for i in (0, 1):  # both inputs' batch-norm copies
            copy = key.replace(".running", f".norms.{i}.running").replace(
                "bn3.weight", f"bn3.norms.{i}.weight"
            )
            assert torch.equal(own[copy], file[key]), copy
    assert assert_backbone_is(model, file) == len(own)  # none skipped
    assert any(
        method == "GET" and path.startswith("/timm/resnet50.tv_in1k/resolve/")
        for method, path in hub.requests
    )
    assert model.backbone_init == "imagenet:timm/resnet50.tv_in1k"
    model.save_pretrained(tmp_path / "saved")
    config = json.loads((tmp_path / "saved" / "config.json").read_text())
    assert config["backbone_init"] == "imagenet:timm/resnet50.tv_in1k"
    assert config["backbone_pretrained"] is False  # the weights are in the file now


def test_local_torch_file_in_torchvisions_layout(tiny_model, imagenet_like, tmp_path: Path) -> None:
    # torchvision's .pth: a plain state dict with fc and no num_batches_tracked
    file = load_file(str(imagenet_like("test_resnet")))
    state = {k: v for k, v in file.items() if not k.endswith("num_batches_tracked")}
    path = tmp_path / "resnet.pth"
    torch.save(state, path)
    model = tiny_model(NAME)
    before = model.head.state_dict()
    record = model.load_backbone_weights(path)
    assert record == "file:" + hashlib.sha256(path.read_bytes()).hexdigest()
    assert model.backbone_init == record
    assert assert_backbone_is(model, state) > 0
    assert all(torch.equal(v, before[k]) for k, v in model.head.state_dict().items())
    # the record survives save/load, and loading saved weights reads no backbone file
    model.eval().save_pretrained(tmp_path / "saved")
    path.unlink()
    again = model_zoo.from_pretrained(tmp_path / "saved")
    assert again.backbone_init == record


def test_wrapped_checkpoint_and_a_single_input_model(
    tiny_model, imagenet_like, make_inputs, tmp_path: Path
) -> None:
    file = load_file(str(imagenet_like("test_resnet")))
    path = tmp_path / "ckpt.bin"
    torch.save({"state_dict": file, "epoch": 90}, path)
    model = tiny_model("dmf_none_rgb_rgb")  # one input: no batch-norm copies
    model.load_backbone_weights(path)
    assert assert_backbone_is(model, file) == len(file) - 2  # all but fc.weight, fc.bias
    with torch.no_grad():
        logits = model.eval()(make_inputs(model.required_inputs, height=32, width=40))
    assert logits.shape == (2, 2, 32, 40)
    assert bool(torch.isfinite(logits).all())


def test_a_file_that_does_not_fit_names_itself_and_the_keys(
    tiny_model, imagenet_like, tmp_path: Path
) -> None:
    file = load_file(str(imagenet_like("test_resnet")))
    bad = dict(file)
    del bad["layer1.0.conv1.weight"]
    bad["extra.weight"] = torch.zeros(3)
    bad["conv1.0.weight"] = torch.zeros(8, 1, 3, 3)
    path = tmp_path / "bad.pth"
    torch.save(bad, path)
    model = tiny_model(NAME)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(BackboneWeightsError) as info:
        model.load_backbone_weights(path)
    message = str(info.value)
    assert str(path) in message
    assert "1 missing: layer1.0.conv1.weight" in message
    assert "1 unexpected: extra.weight" in message
    want = tuple(file["conv1.0.weight"].shape)
    assert f"1 wrong shape: conv1.0.weight (8, 1, 3, 3) vs {want}" in message
    # nothing was half loaded, and the record did not change
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
    assert model.backbone_init == "random"
    # a ResNet-50 file is not a test_resnet either: many mismatches, the first few named
    with pytest.raises(BackboneWeightsError, match=r"missing: .*\(\+\d+ more\)"):
        model.load_backbone_weights(imagenet_like("resnet50"))


def test_unreadable_and_missing_files(tiny_model, tmp_path: Path) -> None:
    model = tiny_model(NAME)
    with pytest.raises(BackboneWeightsNotFoundError, match="no such backbone weight file"):
        model.load_backbone_weights(tmp_path / "nope.safetensors")
    text = tmp_path / "notes.pth"
    text.write_text("not weights")
    with pytest.raises(BackboneWeightsError, match="not a readable weight file") as info:
        model.load_backbone_weights(text)
    assert info.value.__cause__ is not None
    listed = tmp_path / "list.pth"
    torch.save([torch.zeros(1)], listed)
    with pytest.raises(BackboneWeightsError, match="holds no state dict"):
        model.load_backbone_weights(listed)


def test_offline_with_an_empty_cache_is_one_line(tiny_model, offline_hub: Path) -> None:
    model = tiny_model(NAME)
    with pytest.raises(BackboneWeightsNotFoundError) as info:
        model.load_backbone_weights()
    message = str(info.value)
    assert "\n" not in message
    assert TINY_REPO in message
    assert "--backbone-weights FILE" in message
    assert "HF_HUB_OFFLINE=0" in message
    assert f"hf download {TINY_REPO} model.safetensors" in message
    assert isinstance(info.value, TomdError)
    assert isinstance(info.value, FileNotFoundError)
    assert info.value.__cause__ is not None
    assert not any(offline_hub.iterdir())  # nothing was written to the cache


def test_backbone_init_record_is_checked() -> None:
    with pytest.raises(ModelError, match="backbone_init must be"):
        model_zoo.create_model(NAME, backbone="test_resnet", backbone_init="imagenet")
    with pytest.raises(ModelError, match="backbone_init must be"):
        model_zoo.create_model(NAME, backbone="test_resnet", backbone_init="file:abc")
