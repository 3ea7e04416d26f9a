"""The dynamic convolutional module and the DMF network's structure."""

from __future__ import annotations

import json

import numpy as np
import pytest
import timm
import torch
import torch.nn.functional as F
from timm.models import adapt_input_conv

import model_zoo
from model_zoo import dcm
from model_zoo.dcm import DynamicConvModule, adaptive_avg_pool_matmul, dynamic_depthwise_conv
from model_zoo.errors import ModelError


def naive_dynamic_conv(x: np.ndarray, filters: np.ndarray) -> np.ndarray:
    """out[b, c, i, j] = Σ_pq x[b, c, i + p − k//2, j + q − k//2] · f[b, c, p, q], zeros outside.

    k//2 is the offset for odd k and DMNet's for even k (one extra row/column
    of padding at the top/left).
    """
    b, c, h, w = x.shape
    k = filters.shape[-1]
    off = k // 2
    out = np.zeros((b, c, h, w))
    for n in range(b):
        for ch in range(c):
            for i in range(h):
                for j in range(w):
                    acc = 0.0
                    for p in range(k):
                        for q in range(k):
                            y, z = i + p - off, j + q - off
                            if 0 <= y < h and 0 <= z < w:
                                acc += x[n, ch, y, z] * filters[n, ch, p, q]
                    out[n, ch, i, j] = acc
    return out


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6, 7])
def test_grouped_conv_equals_per_sample_loop(k: int) -> None:
    g = torch.Generator().manual_seed(k)
    x = torch.randn(3, 4, 6, 7, generator=g)
    filters = torch.randn(3, 4, k, k, generator=g)
    out = dynamic_depthwise_conv(x, filters)
    expected = naive_dynamic_conv(x.double().numpy(), filters.double().numpy())
    assert out.shape == x.shape
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)


def test_grouped_conv_is_one_conv_call_over_the_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = []
    real = F.conv2d

    def spy(*args, **kwargs):
        calls.append(kwargs.get("groups"))
        return real(*args, **kwargs)

    monkeypatch.setattr(dcm.F, "conv2d", spy)
    dynamic_depthwise_conv(torch.randn(5, 3, 4, 4), torch.randn(5, 3, 3, 3))
    assert calls == [15]


def test_grouped_conv_checks_shapes() -> None:
    with pytest.raises(ModelError, match="do not fit"):
        dynamic_depthwise_conv(torch.randn(2, 3, 4, 4), torch.randn(2, 4, 3, 3))


@pytest.mark.parametrize(("h", "w", "k"), [(8, 8, 1), (8, 8, 3), (7, 9, 5), (45, 80, 7), (3, 2, 5)])
def test_matmul_pooling_equals_adaptive_avg_pool(h: int, w: int, k: int) -> None:
    x = torch.randn(2, 3, h, w, generator=torch.Generator().manual_seed(h * w + k))
    torch.testing.assert_close(adaptive_avg_pool_matmul(x, k), F.adaptive_avg_pool2d(x, k))


@pytest.mark.parametrize("k", [2, 3, 7])
def test_dcm_module_equals_its_definition(k: int) -> None:
    torch.manual_seed(0)
    module = DynamicConvModule(in_channels=6, channels=4, kernel_size=k).eval()
    f1, f2 = torch.randn(2, 6, 5, 7), torch.randn(2, 6, 5, 7)
    with torch.no_grad():
        out = module(f1, f2)
        # The paper's Eq. 1, one sample at a time: its own filters, plain conv.
        reduced = module.reduce(f1)
        per_sample = []
        for n in range(2):
            filt = module.filter_gen(F.adaptive_avg_pool2d(f2[n : n + 1], k))  # (1, c', k, k)
            padded = F.pad(reduced[n : n + 1], (k // 2, (k - 1) // 2, k // 2, (k - 1) // 2))
            per_sample.append(F.conv2d(padded, filt.reshape(4, 1, k, k), groups=4))
        expected = module.fuse(module.act(module.norm(torch.cat(per_sample))))
    assert out.shape == (2, 4, 5, 7)
    torch.testing.assert_close(out, expected)


def test_filters_come_from_input2_and_f1_is_concatenated(tiny_model, make_inputs) -> None:
    model = tiny_model("dmf_mixed_rgb_rgdd").eval()
    captured = {}

    def keep_input(module, args, output):
        captured["concat"] = args[0]  # returning None keeps the output as is

    model.head.bottleneck.register_forward_hook(keep_input)
    inputs = make_inputs(("rgb", "rgd_d"))
    with torch.no_grad():
        normed = model.preprocess(inputs)
        f1, f2 = model.forward_features(normed)
        model.forward_normalized(normed)
    c, c_red = f1.shape[1], model.reduced_channels
    concat = captured["concat"]
    assert concat.shape[1] == c + 4 * c_red
    torch.testing.assert_close(concat[:, :c], f1)
    # Changing Input 2 changes the output only through the filters: F1 is unchanged.
    other = dict(inputs, rgd_d=inputs["rgd_d"].flip(-1))
    with torch.no_grad():
        f1b, f2b = model.forward_features(model.preprocess(other))
    torch.testing.assert_close(f1b, f1)
    assert not torch.allclose(f2b, f2)


@pytest.mark.parametrize("name", ["dmf_mixed_rgb_rgdd_catf2", "dmf_cross_rgb_dd_catf2"])
def test_catf2_concatenates_f1_then_f2_and_trains(
    name: str, tiny_model, make_inputs, tmp_path
) -> None:
    base = tiny_model(name.removesuffix("_catf2"))
    model = tiny_model(name)
    c, c_red = model.backbone.feature_info.channels()[-1], model.reduced_channels
    assert model.concat_f2
    assert not base.concat_f2
    assert base.head.bottleneck[0].in_channels == c + 4 * c_red
    assert model.head.bottleneck[0].in_channels == 2 * c + 4 * c_red
    captured = {}
    model.head.bottleneck.register_forward_hook(
        lambda mod, args, out: captured.update(concat=args[0])
    )
    inputs = make_inputs(model.required_inputs)
    model.eval()
    with torch.no_grad():
        normed = model.preprocess(inputs)
        f1, f2 = model.forward_features(normed)
        expected = model.forward_normalized(normed)
    torch.testing.assert_close(captured["concat"][:, :c], f1)
    torch.testing.assert_close(captured["concat"][:, c : 2 * c], f2)
    # one SGD step: the bottleneck's F2 columns get a gradient and move
    model.train()
    weight = model.head.bottleneck[0].weight
    before = weight.detach().clone()
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    target = torch.randint(0, 2, (2, 64, 72), generator=torch.Generator().manual_seed(3))
    loss = F.cross_entropy(model(inputs), target)
    loss.backward()
    assert bool((weight.grad[:, c : 2 * c] != 0).any())
    opt.step()
    assert not torch.equal(weight[:, c : 2 * c], before[:, c : 2 * c])
    assert bool(torch.isfinite(loss))
    # the flag is in config.json and comes back with the weights
    model.eval().save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["concat_f2"] is True
    again = model_zoo.from_pretrained(tmp_path)
    assert again.concat_f2
    with torch.no_grad():
        torch.testing.assert_close(again(inputs), model(inputs))
    assert expected.shape == (2, 2, 64, 72)


@pytest.mark.parametrize(("name", "calls"), [("dmf_none_rgb_rgb", 1), ("dmf_cross_rgb_dd", 2)])
def test_backbone_is_shared_and_runs_once_per_distinct_input(
    name: str, calls: int, tiny_model, make_inputs
) -> None:
    model = tiny_model(name).eval()
    seen = []
    model.backbone.register_forward_hook(lambda mod, args, out: seen.append(args[0].shape))
    with torch.no_grad():
        model(make_inputs(model.required_inputs))
    assert len(seen) == calls
    # one set of backbone weights whatever the number of inputs
    assert sum(1 for n, _ in model.named_modules() if n == "backbone") == 1


def test_one_channel_inputs_get_an_adapter_three_channel_inputs_do_not(tiny_model) -> None:
    assert set(tiny_model("dmf_cross_rgb_dd").adapters) == {"dense_depth"}
    assert set(tiny_model("dmf_none_ds_ds").adapters) == {"sparse_depth"}
    assert set(tiny_model("dmf_mixed_rgb_rgdd").adapters) == set()


def test_depth_adapter_starts_as_timms_in_chans_1_adaptation(tiny_model, make_inputs) -> None:
    """(D, D, D) into the RGB stem == timm's 1-channel stem with summed RGB kernels."""
    model = tiny_model("dmf_none_dd_dd").eval()
    reference = timm.create_model(
        "test_resnet",
        pretrained=False,
        features_only=True,
        out_indices=(-1,),
        output_stride=8,
        in_chans=1,
    ).eval()
    state = model.backbone.state_dict()
    first_conv = "conv1.0.weight"  # test_resnet's pretrained_cfg["first_conv"] + ".weight"
    state[first_conv] = adapt_input_conv(1, state[first_conv])
    reference.load_state_dict(state)
    x = model.preprocess(make_inputs(("dense_depth",)))["dense_depth"]
    with torch.no_grad():
        torch.testing.assert_close(model.extract("dense_depth", x), reference(x)[-1])


def test_even_kernel_sizes_in_the_model(tiny_model, make_inputs) -> None:
    model = tiny_model("dmf_mixed_rgb_rgdd", kernel_sizes=(2, 4, 6))
    assert model(make_inputs(("rgb", "rgd_d"))).shape == (2, 2, 64, 72)


def test_paper_configuration_is_drn_a_50_at_output_stride_8(make_inputs) -> None:
    model = model_zoo.create_model("dmf_mixed_rgb_rgdd").eval()
    backbone = model.backbone
    # ResNet-50 without its classifier: the DRN-A-50 parameter count, counting one
    # of the two per-input batch-norm copies (the convolutions are shared)
    from model_zoo._layers import InputBatchNorm

    extra = sum(
        p.numel()
        for m in backbone.modules()
        if isinstance(m, InputBatchNorm)
        for p in m.norms[1].parameters()
    )
    assert extra == 53_120  # ResNet-50's batch-norm weights and biases
    assert sum(p.numel() for p in backbone.parameters()) - extra == 23_508_032
    assert backbone.layer3[1].conv2.dilation == (2, 2)
    assert backbone.layer4[1].conv2.dilation == (4, 4)
    assert [dcm_.kernel_size for dcm_ in model.head.dcms] == [1, 3, 5, 7]
    assert model.head.bottleneck.conv.in_channels == 2048 + 4 * 512
    assert model.head.bottleneck.conv.out_channels == 512
    assert model.head.dropout.p == pytest.approx(0.1)
    with torch.no_grad():
        normed = model.preprocess(make_inputs(("rgb", "rgd_d"), batch=1, height=64, width=64))
        f1, _ = model.forward_features(normed)
        assert f1.shape == (1, 2048, 8, 8)
        assert model.forward_normalized(normed).shape == (1, 2, 64, 64)


def test_two_inputs_keep_separate_batchnorm_statistics(make_inputs) -> None:
    """Shared convolutions, per-input BN: eval statistics fit each input, not their mix."""
    from model_zoo._layers import InputBatchNorm

    TINY = model_zoo.get_model_spec("dmf_mixed_rgb_rgdd").tiny_kwargs
    model = model_zoo.create_model("dmf_mixed_rgb_rgdd", **TINY)
    norms = [m for m in model.backbone.modules() if isinstance(m, InputBatchNorm)]
    assert norms
    convs = [m for m in model.backbone.modules() if isinstance(m, torch.nn.Conv2d)]
    assert all(not isinstance(c, InputBatchNorm) for c in convs)
    model.train()
    with torch.no_grad():
        model(make_inputs(("rgb", "rgd_d"), batch=2, height=48, width=48))
    first = norms[0].norms
    # one forward in train mode moved each input's running mean by its own batch
    assert not torch.allclose(first[0].running_mean, first[1].running_mean)
    shared = model_zoo.create_model("dmf_mixed_rgb_rgdd", backbone_norm="shared", **TINY)
    assert not [m for m in shared.backbone.modules() if isinstance(m, InputBatchNorm)]
    single = model_zoo.create_model("dmf_none_rgb_rgb", **TINY)
    assert not [m for m in single.backbone.modules() if isinstance(m, InputBatchNorm)]
    with pytest.raises(ModelError, match="backbone_norm"):
        model_zoo.create_model("dmf_mixed_rgb_rgdd", backbone_norm="group", **TINY)
