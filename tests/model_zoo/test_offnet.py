"""OFF-Net: the surface normal estimator, the gate, the MiT-B2 structure."""

from __future__ import annotations

import pytest
import torch

import model_zoo
from model_zoo.offnet import GatedFusion, SurfaceNormalEstimator


def plane_depth(normal, offset: float, k: torch.Tensor, h: int, w: int, dtype=torch.float64):
    """Depth image of the plane n·p + offset = 0 seen by the pinhole camera K."""
    n = torch.tensor(normal, dtype=dtype)
    n = n / n.norm()
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    rays = torch.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], torch.ones_like(u)])
    z = -offset / torch.einsum("c,chw->hw", n, rays)
    assert bool((z > 0).all()), "test plane must lie in front of the camera"
    return z.view(1, 1, h, w), n


K = torch.tensor([[60.0, 0.0, 20.0], [0.0, 50.0, 15.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


@pytest.mark.parametrize(
    ("normal", "offset"),
    [
        ((0.0, -1.0, 0.0), 1.5),  # flat ground 1.5 m below the camera (y points down)
        ((0.2, -0.8, -0.5), 3.0),  # tilted
        ((0.0, 0.0, -1.0), 10.0),  # a wall facing the camera (fronto-parallel)
    ],
)
def test_sne_recovers_a_planes_normal_everywhere(normal, offset) -> None:
    h, w = 30, 40
    if normal[1] == -1.0:
        # ground is only visible below the horizon: look at rows under cy
        k = K.clone()
        k[1, 2] = -5.0
    else:
        k = K
    depth, n = plane_depth(normal, offset, k, h, w)
    normals = SurfaceNormalEstimator()(depth, k.unsqueeze(0))
    # n·p = −offset < 0 on the plane: n faces the camera, as SNE orients it
    expected = n.view(1, 3, 1, 1).expand(1, 3, h, w)
    torch.testing.assert_close(normals, expected, rtol=0, atol=1e-9)


def test_sne_in_float32_with_holes_and_per_sample_intrinsics() -> None:
    h, w = 24, 32
    k2 = K.clone()
    k2[0, 0] = 90.0
    d1, n1 = plane_depth((0.2, -0.8, -0.5), 3.0, K, h, w)
    d2, n2 = plane_depth((-0.3, -0.6, -0.4), 2.0, k2, h, w)
    depth = torch.cat([d1, d2]).float()
    holes = torch.rand(2, 1, h, w, generator=torch.Generator().manual_seed(0)) < 0.3
    depth[holes] = 0.0
    # a valid pixel with no valid neighbour left or right → undefined
    depth[0, 0, 5, 9:12] = torch.tensor([0.0, float(d1[0, 0, 5, 10]), 0.0])
    holes[0, 0, 5, 9:12] = torch.tensor([True, False, True])
    normals = SurfaceNormalEstimator()(depth, torch.stack([K, k2]).float())
    assert bool((normals[holes.expand(-1, 3, -1, -1)] == 0).all())
    assert bool((normals[0, :, 5, 10] == 0).all())
    defined = normals.norm(dim=1) > 0
    assert defined.float().mean() > 0.5
    for i, n in enumerate((n1, n2)):
        got = normals[i].permute(1, 2, 0)[defined[i]]
        torch.testing.assert_close(got, n.float().expand_as(got), rtol=0, atol=1e-4)


def test_sne_ignores_the_depth_scale() -> None:
    depth, _ = plane_depth((0.2, -0.8, -0.5), 3.0, K, 20, 20)
    sne = SurfaceNormalEstimator()
    torch.testing.assert_close(sne(depth / 100, K[None]), sne(depth, K[None]))


def test_gate_shapes_and_formula() -> None:
    torch.manual_seed(0)
    gate = GatedFusion(8)
    x, y = torch.randn(2, 15, 8), torch.randn(2, 15, 8)
    a = gate.gate(x, y)
    assert a.shape == (2, 15, 8)
    assert bool(((a > 0) & (a < 1)).all())
    torch.testing.assert_close(a, torch.sigmoid(gate.fc(x + y)))
    gated, fused = gate(x, y)
    torch.testing.assert_close(gated, x * (1 + a))
    torch.testing.assert_close(fused, x * (1 + a) + y * (2 - a))
    torch.nn.init.zeros_(gate.fc.weight)
    torch.nn.init.zeros_(gate.fc.bias)
    gated, fused = gate(x, y)
    torch.testing.assert_close(gated, 1.5 * x)  # a = 1/2
    torch.testing.assert_close(fused, 1.5 * (x + y))


def test_offnet_shares_stage_1_and_gates_at_one_quarter(tiny_model, make_inputs) -> None:
    model = tiny_model("offnet_rgb_dd").eval()
    stage_inputs: dict[int, list[torch.Size]] = {i: [] for i in range(4)}
    for i, stage in enumerate(model.stages):
        stage.patch_embed.register_forward_hook(
            lambda mod, args, out, i=i: stage_inputs[i].append(args[0].shape)
        )
    gate_inputs = []
    model.fusion.register_forward_hook(lambda mod, args, out: gate_inputs.append(args))
    decoder_out = []
    model.decoder.register_forward_hook(lambda mod, args, out: decoder_out.append(out.shape))
    with torch.no_grad():
        logits = model(make_inputs(model.required_inputs))
    # stage 1 ran twice (RGB, normals) with the same weights; stages 2-4 once
    assert stage_inputs[0] == [torch.Size([2, 3, 64, 72])] * 2
    assert [len(stage_inputs[i]) for i in (1, 2, 3)] == [1, 1, 1]
    x, y = gate_inputs[0]
    assert x.shape == y.shape == (2, 16 * 18, model.embed_dims[0])
    assert decoder_out == [torch.Size([2, 2, 16, 18])]  # logits at 1/4 before upsampling
    assert logits.shape == (2, 2, 64, 72)


def test_decoder_takes_gated_rgb_at_stage_1_and_the_fused_sum_from_stage_2(
    tiny_model, make_inputs
) -> None:
    # ORFD's code: the stage-1 map the decoder sees is x·(1 + a), the RGB stream
    # after the gate; stage 2 (and so the decoder's maps 2-4) starts from the sum
    model = tiny_model("offnet_rgb_dd").eval()
    seen: dict[str, object] = {}
    model.fusion.register_forward_hook(lambda mod, args, out: seen.update(gate_in=args))
    model.decoder.register_forward_hook(lambda mod, args, out: seen.update(decoder_in=args[0]))
    model.stages[1].register_forward_hook(lambda mod, args, out: seen.update(stage2_in=args[0]))
    with torch.no_grad():
        model(make_inputs(model.required_inputs))
    x, y = seen["gate_in"]
    a = torch.sigmoid(model.fusion.fc(x + y))
    h, w = 16, 18
    to_map = lambda t: t.transpose(1, 2).reshape(t.shape[0], -1, h, w)  # noqa: E731
    stage1 = seen["decoder_in"][0]
    torch.testing.assert_close(stage1, to_map(x * (1 + a)), rtol=0, atol=0)
    fused = to_map(x * (1 + a) + y * (2 - a))
    torch.testing.assert_close(seen["stage2_in"], fused, rtol=0, atol=0)
    assert not torch.allclose(stage1, fused)  # the normals' half really is left out
    assert seen["decoder_in"][1].shape == (2, model.embed_dims[1], 8, 9)


def test_offnet_default_is_mit_b2() -> None:
    model = model_zoo.create_model("offnet_rgb_dd")
    encoder = sum(p.numel() for stage in model.stages for p in stage.parameters())
    # SegFormer reports 24.2M parameters for the MiT-B2 encoder.
    assert encoder == pytest.approx(24.2e6, rel=2e-3)
    assert [len(stage.blocks) for stage in model.stages] == [3, 4, 6, 3]
    assert [stage.patch_embed.proj.out_channels for stage in model.stages] == [64, 128, 320, 512]
    assert [stage.patch_embed.proj.stride[0] for stage in model.stages] == [4, 2, 2, 2]
    assert [stage.patch_embed.proj.kernel_size[0] for stage in model.stages] == [7, 3, 3, 3]
    assert [stage.blocks[0].attn.sr_ratio for stage in model.stages] == [8, 4, 2, 1]
    assert [stage.blocks[0].attn.num_heads for stage in model.stages] == [1, 2, 5, 8]
    assert model.stages[0].blocks[0].attn.sr.kernel_size == (8, 8)
    dw = model.stages[0].blocks[0].mlp.dwconv
    assert (dw.kernel_size, dw.groups, dw.in_channels) == ((3, 3), 256, 256)
    assert [p.out_features for p in model.decoder.proj] == [256] * 4
    assert model.fusion.fc.in_features == model.fusion.fc.out_features == 64
