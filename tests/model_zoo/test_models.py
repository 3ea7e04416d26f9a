"""Every registered model: shapes, gradients, inputs, save/load, a little training."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

import model_zoo

ALL = model_zoo.list_models()


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(("batch", "height", "width"), [(2, 64, 72), (1, 40, 56)])
def test_output_matches_input_size(
    name: str, batch: int, height: int, width: int, tiny_model, make_inputs
) -> None:
    model = tiny_model(name).eval()
    inputs = make_inputs(model.required_inputs, batch=batch, height=height, width=width)
    with torch.no_grad():
        logits = model(inputs)
    assert logits.shape == (batch, 2, height, width)
    assert logits.dtype == torch.float32
    assert bool(torch.isfinite(logits).all())


@pytest.mark.parametrize("name", ALL)
def test_gradients_reach_every_parameter(name: str, tiny_model, make_inputs) -> None:
    model = tiny_model(name).train()
    # timm zero-initialises the last BatchNorm of every residual branch, so at
    # step 0 the branch's other weights get exactly zero gradient by design;
    # give those BNs a scale so that every path is visible.
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            torch.nn.init.ones_(module.weight)
    inputs = make_inputs(model.required_inputs)
    target = torch.randint(0, 2, (2, 64, 72), generator=torch.Generator().manual_seed(1))
    F.cross_entropy(model(inputs), target).backward()
    dead = [
        n for n, p in model.named_parameters() if p.grad is None or not bool((p.grad != 0).any())
    ]
    assert dead == []


@pytest.mark.parametrize("name", ALL)
def test_outputs_depend_on_every_input(name: str, tiny_model, make_inputs) -> None:
    model = tiny_model(name).eval()
    inputs = make_inputs(model.required_inputs)
    with torch.no_grad():
        base = model(inputs)
        for key in model.required_inputs:
            changed = dict(inputs)
            if key == "intrinsics":
                changed[key] = inputs[key].clone()
                changed[key][:, 0, 0] *= 1.7
            else:
                changed[key] = make_inputs((key,), seed=99)[key]
            assert not torch.allclose(model(changed), base), key


@pytest.mark.parametrize("name", ["dmf_none_rgb_rgb", "dmf_cross_rgb_dd", "offnet_rgb_dd"])
def test_uint8_and_unit_float_rgb_give_the_same_logits(name: str, tiny_model, make_inputs) -> None:
    model = tiny_model(name).eval()
    inputs = make_inputs(model.required_inputs)
    as_float = dict(inputs, rgb=inputs["rgb"].float() / 255)
    with torch.no_grad():
        torch.testing.assert_close(model(as_float), model(inputs))


@pytest.mark.parametrize("name", ALL)
def test_save_then_load_is_bit_identical(
    name: str, tiny_model, make_inputs, tmp_path: Path
) -> None:
    model = tiny_model(name, seed=3).eval()
    inputs = make_inputs(model.required_inputs)
    model.save_pretrained(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "README.md",
        "config.json",
        "model.safetensors",
    ]
    loaded = model_zoo.from_pretrained(tmp_path)
    assert type(loaded) is type(model)
    assert not loaded.training
    with torch.no_grad():
        assert torch.equal(loaded(inputs), model(inputs))
    for (key, a), b in zip(model.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b), key


@pytest.mark.parametrize("name", ["dmf_mixed_rgb_rgdd", "offnet_rgb_dd"])
def test_a_few_sgd_steps_reduce_the_loss(name: str, tiny_model, make_inputs) -> None:
    """Real model, real optimiser, a fixed batch whose labels follow the image."""
    model = tiny_model(name).train()
    g = torch.Generator().manual_seed(0)
    blocks = torch.rand(2, 3, 8, 9, generator=g)  # 8×8-pixel colour blocks
    rgb = (F.interpolate(blocks, size=(64, 72), mode="nearest") * 255).to(torch.uint8)
    target = (F.interpolate(blocks[:, :1], size=(64, 72), mode="nearest")[:, 0] > 0.5).long()
    inputs = dict(make_inputs(model.required_inputs), rgb=rgb)
    optimiser = torch.optim.SGD(model.parameters(), lr=0.05, momentum=0.9)
    losses = []
    for _ in range(12):
        optimiser.zero_grad()
        loss = F.cross_entropy(model(inputs), target)
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert losses[0] == pytest.approx(0.693, abs=0.05)  # starts at chance: log 2
    assert losses[-1] < 0.85 * losses[0], losses
    assert min(losses[-3:]) < min(losses[:3]), losses
