"""OFF-Net, the ORFD baseline (Min et al., ICRA 2022), written from its description.

No code of the original is used; this follows the published architecture:

* **SNE** (:class:`SurfaceNormalEstimator`, no parameters): surface normals
  from dense depth and the camera matrix K. On a plane n·p + d = 0 seen by a
  pinhole camera, inverse depth is linear in the pixel coordinates,
  1/Z = −(n_x x̃ + n_y ỹ + n_z)/d with x̃ = (u − c_x)/f_x, ỹ = (v − c_y)/f_y,
  so n_x ∝ f_x ∂(1/Z)/∂u and n_y ∝ f_y ∂(1/Z)/∂v — the SNE estimate of
  (Fan et al., ECCV 2020). The third component follows in closed form from
  the same plane equation, n_z ∝ 1/Z − n_x x̃ − n_y ỹ, instead of SNE's
  average of −(n_x ΔX + n_y ΔY)/ΔZ over neighbours, which divides by ΔZ and
  breaks down on fronto-parallel surfaces; on a plane both are exact.
  Normals are unit length, oriented towards the camera, zero where depth is
  missing. Scaling all depths by a constant leaves them unchanged, so SNE
  runs on the normalised depth.
* **Encoder**: SegFormer's Mix Transformer, MiT-B2 by default (dims
  64/128/320/512, depths 3/4/6/3, heads 1/2/5/8, spatial-reduction ratios
  8/4/2/1, MLP ratio 4): overlapping patch embeddings (7×7 stride 4, then
  3×3 stride 2), efficient self-attention whose keys/values come from a
  map reduced by a stride-R conv, Mix-FFN with a 3×3 depthwise conv.
* **Fusion**: RGB and normals both go through the *same* stage-1 weights,
  giving token maps x and y; a gate a = σ(Linear(x + y)) (per token and
  channel) mixes them into one stream, x·(1 + a) + y·(2 − a), which stages
  2–4 process.
* **Decoder input at stage 1**: the gated RGB stream x·(1 + a), not the sum;
  the fused sum reaches the decoder only through stages 2–4 (as the original
  ORFD code does).
* **Decoder**: SegFormer's all-MLP head: each stage's map → Linear to 256 →
  bilinear upsampling to 1/4 → concat → 1×1 conv + BN + ReLU → dropout 0.1 →
  1×1 classifier at 1/4 resolution, then upsampled to the input size.

No ImageNet weights for MiT exist in timm, so ``backbone_pretrained=True``
is refused; train from scratch or load saved weights.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._layers import ConvBNReLU, DropPath
from ._registry import ModelSpec, entry_point, register_architecture
from .errors import ModelError
from .hub import HubModel

__all__ = [
    "EfficientSelfAttention",
    "GatedFusion",
    "MixFFN",
    "MixTransformerStage",
    "OFFNet",
    "OverlapPatchEmbed",
    "SegFormerHead",
    "SurfaceNormalEstimator",
]

# -- blocks --------------------------------------------------------------------


def _neighbours(x: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    """Values at index i+1 and i−1 along ``dim``, zero (False) beyond the border."""
    n = x.shape[dim]
    edge = torch.zeros_like(x.narrow(dim, 0, 1))
    following = torch.cat([x.narrow(dim, 1, n - 1), edge], dim)
    preceding = torch.cat([edge, x.narrow(dim, 0, n - 1)], dim)
    return following, preceding


def _masked_gradient(values: Tensor, valid: Tensor, dim: int) -> tuple[Tensor, Tensor]:
    """Derivative along ``dim`` using valid pixels only.

    Central difference where both neighbours are valid, one-sided where only
    one is (exact for the linear inverse depth of a plane, borders included).

    Returns:
        ``(gradient, ok)``; ``ok`` is False where no valid neighbour exists.
    """
    after, before = _neighbours(values, dim)
    valid_after, valid_before = _neighbours(valid, dim)
    zero = torch.zeros_like(values)
    one_sided = torch.where(
        valid_after, after - values, torch.where(valid_before, values - before, zero)
    )
    grad = torch.where(valid_after & valid_before, (after - before) / 2, one_sided)
    return grad, valid_after | valid_before


class SurfaceNormalEstimator(nn.Module):
    """Non-learned surface normals from depth and intrinsics (see the module docstring)."""

    def forward(self, depth: Tensor, intrinsics: Tensor) -> Tensor:
        """Depth ``(B, 1, H, W)`` (any positive scale, 0 = missing) and K ``(B, 3, 3)``
        in pixels → unit normals ``(B, 3, H, W)`` in the camera frame (x right,
        y down, z forward), facing the camera, zero where undefined."""
        b, _, h, w = depth.shape
        valid = torch.isfinite(depth) & (depth > 0)
        inv = torch.where(valid, 1.0 / torch.where(valid, depth, torch.ones_like(depth)), 0.0)
        grad_u, ok_u = _masked_gradient(inv, valid, dim=3)
        grad_v, ok_v = _masked_gradient(inv, valid, dim=2)
        k = intrinsics.to(depth.dtype)
        fx, fy = k[:, 0, 0].view(b, 1, 1, 1), k[:, 1, 1].view(b, 1, 1, 1)
        cx, cy = k[:, 0, 2].view(b, 1, 1, 1), k[:, 1, 2].view(b, 1, 1, 1)
        u = torch.arange(w, dtype=depth.dtype, device=depth.device).view(1, 1, 1, w)
        v = torch.arange(h, dtype=depth.dtype, device=depth.device).view(1, 1, h, 1)
        mx = fx * grad_u
        my = fy * grad_v
        mz = inv - mx * (u - cx) / fx - my * (v - cy) / fy
        # m = −n/d for the local plane n·p + d = 0, and m·p = 1 for every point
        # on it, so −m points from the surface towards the camera.
        m = torch.cat([mx, my, mz], dim=1)
        norm = torch.linalg.vector_norm(m, dim=1, keepdim=True)
        ok = valid & ok_u & ok_v & (norm > 0)
        return torch.where(ok, -m / norm.clamp_min(torch.finfo(m.dtype).tiny), 0.0)


class OverlapPatchEmbed(nn.Module):
    """Strided conv with overlapping windows + LayerNorm: ``(B, C, H, W)`` → tokens."""

    def __init__(self, in_channels: int, dim: int, patch_size: int, stride: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, dim, patch_size, stride, padding=patch_size // 2)
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def forward(self, x: Tensor) -> tuple[Tensor, int, int]:
        """→ tokens ``(B, h·w, dim)``, h, w."""
        x = self.proj(x)
        h, w = int(x.shape[2]), int(x.shape[3])
        return self.norm(x.flatten(2).transpose(1, 2)), h, w


class EfficientSelfAttention(nn.Module):
    """Multi-head self-attention with keys/values from a map reduced ``sr_ratio``×."""

    def __init__(self, dim: int, num_heads: int, sr_ratio: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise ModelError(f"attention width {dim} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.sr_ratio = sr_ratio
        self.sr: nn.Module = (
            nn.Conv2d(dim, dim, sr_ratio, sr_ratio) if sr_ratio > 1 else nn.Identity()
        )
        self.norm: nn.Module = nn.LayerNorm(dim, eps=1e-6) if sr_ratio > 1 else nn.Identity()

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        """Tokens ``(B, h·w, dim)`` → ``(B, h·w, dim)``."""
        b, n, c = x.shape
        heads = self.num_heads
        q = self.q(x).reshape(b, n, heads, c // heads).transpose(1, 2)
        if self.sr_ratio > 1:
            reduced = self.sr(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
            x = self.norm(reduced)
        kv = self.kv(x).reshape(b, -1, 2, heads, c // heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1])
        projected: Tensor = self.proj(out.transpose(1, 2).reshape(b, n, c))
        return projected


class MixFFN(nn.Module):
    """Linear → 3×3 depthwise conv → GELU → Linear (position information without embeddings)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.dwconv = nn.Conv2d(hidden, hidden, 3, padding=1, groups=hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        """Tokens ``(B, h·w, dim)`` → ``(B, h·w, dim)``."""
        x = self.fc1(x)
        b, _n, c = x.shape
        x = self.dwconv(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)
        out: Tensor = self.fc2(self.act(x))
        return out


class MiTBlock(nn.Module):
    """Pre-norm transformer block: x + attn(norm(x)), then x + ffn(norm(x))."""

    def __init__(
        self, dim: int, num_heads: int, sr_ratio: int, mlp_ratio: float, drop_path: float
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = EfficientSelfAttention(dim, num_heads, sr_ratio)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = MixFFN(dim, int(dim * mlp_ratio))
        self.drop_path = DropPath(drop_path)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        x = x + self.drop_path(self.attn(self.norm1(x), h, w))
        out: Tensor = x + self.drop_path(self.mlp(self.norm2(x), h, w))
        return out


class MixTransformerStage(nn.Module):
    """One MiT stage: overlapping patch embedding, blocks, final LayerNorm."""

    def __init__(
        self,
        in_channels: int,
        dim: int,
        *,
        patch_size: int,
        stride: int,
        depth: int,
        num_heads: int,
        sr_ratio: int,
        mlp_ratio: float,
        drop_paths: Sequence[float],
    ) -> None:
        super().__init__()
        self.patch_embed = OverlapPatchEmbed(in_channels, dim, patch_size, stride)
        self.blocks = nn.ModuleList(
            MiTBlock(dim, num_heads, sr_ratio, mlp_ratio, drop_paths[i]) for i in range(depth)
        )
        self.norm = nn.LayerNorm(dim, eps=1e-6)

    def forward_tokens(self, x: Tensor) -> tuple[Tensor, int, int]:
        """``(B, C_in, H, W)`` → tokens ``(B, h·w, dim)``, h, w."""
        tokens, h, w = self.patch_embed(x)
        for block in self.blocks:
            tokens = block(tokens, h, w)
        return self.norm(tokens), h, w

    def forward(self, x: Tensor) -> Tensor:
        """``(B, C_in, H, W)`` → ``(B, dim, h, w)``."""
        tokens, h, w = self.forward_tokens(x)
        return _tokens_to_map(tokens, h, w)


def _tokens_to_map(tokens: Tensor, h: int, w: int) -> Tensor:
    b, _, c = tokens.shape
    return tokens.transpose(1, 2).reshape(b, c, h, w)


class GatedFusion(nn.Module):
    """OFF-Net's gate: a = σ(Linear(x + y)); gated RGB x·(1 + a); fused x·(1 + a) + y·(2 − a)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.fc = nn.Linear(dim, dim)

    def gate(self, x: Tensor, y: Tensor) -> Tensor:
        """Tokens ``(B, N, dim)`` ×2 → gate ``(B, N, dim)`` in (0, 1)."""
        return torch.sigmoid(self.fc(x + y))

    def forward(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        """Tokens ``(B, N, dim)`` ×2 → (gated x, fused sum), each ``(B, N, dim)``."""
        a = self.gate(x, y)
        gated = x * (1 + a)
        return gated, gated + y * (2 - a)


class SegFormerHead(nn.Module):
    """All-MLP decoder: per-stage Linear to ``dim``, upsample to 1/4, fuse, classify."""

    def __init__(self, in_dims: Sequence[int], dim: int, num_classes: int, dropout: float) -> None:
        super().__init__()
        self.proj = nn.ModuleList(nn.Linear(c, dim) for c in in_dims)
        self.fuse = ConvBNReLU(len(in_dims) * dim, dim, 1)
        self.dropout = nn.Dropout2d(dropout)
        self.classifier = nn.Conv2d(dim, num_classes, 1)

    def forward(self, features: Sequence[Tensor]) -> Tensor:
        """Stage maps ``(B, C_i, H/2^(i+2), W/2^(i+2))`` → logits ``(B, classes, H/4, W/4)``."""
        size = features[0].shape[-2:]
        maps = []
        for feature, proj in zip(features, self.proj, strict=True):
            _b, _, h, w = feature.shape
            x = _tokens_to_map(proj(feature.flatten(2).transpose(1, 2)), h, w)
            if x.shape[-2:] != size:
                x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
            maps.append(x)
        # SegFormer concatenates deepest first.
        x = self.fuse(torch.cat(maps[::-1], dim=1))
        logits: Tensor = self.classifier(self.dropout(x))
        return logits


def _init_weights(module: nn.Module) -> None:
    """SegFormer's initialisation: truncated normal Linear, fan-out normal conv."""
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Conv2d):
        fan_out = module.kernel_size[0] * module.kernel_size[1] * module.out_channels
        nn.init.normal_(module.weight, std=(2.0 / (fan_out // module.groups)) ** 0.5)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


# -- model -----------------------------------------------------------------------


@register_architecture
class OFFNet(HubModel):
    """OFF-Net: RGB + SNE normals, shared MiT stage 1, gated fusion, SegFormer decoder.

    Args:
        embed_dims: MiT stage widths.
        depths: blocks per stage.
        num_heads: attention heads per stage.
        sr_ratios: key/value spatial reduction per stage.
        mlp_ratio: Mix-FFN hidden width / stage width.
        decoder_dim: width of the all-MLP decoder.
        drop_path_rate: stochastic depth, rising linearly to this over all blocks.
        dropout: dropout before the classifier.
        num_classes: output classes (2: non-traversable, traversable).
        backbone_pretrained: must be False (timm has no MiT weights).
        max_depth_m: depth clip/scale used by ``preprocess``, metres.
        model_name: registry name, recorded in config.json.

    Forward:
        ``model({"rgb": rgb, "dense_depth": depth, "intrinsics": K})`` with raw
        tensors (see ``model_zoo.INPUTS``) → logits ``(B, num_classes, H, W)``.
    """

    def __init__(
        self,
        *,
        embed_dims: Sequence[int] = (64, 128, 320, 512),
        depths: Sequence[int] = (3, 4, 6, 3),
        num_heads: Sequence[int] = (1, 2, 5, 8),
        sr_ratios: Sequence[int] = (8, 4, 2, 1),
        mlp_ratio: float = 4.0,
        decoder_dim: int = 256,
        drop_path_rate: float = 0.1,
        dropout: float = 0.1,
        num_classes: int = 2,
        backbone_pretrained: bool = False,
        max_depth_m: float = 100.0,
        model_name: str | None = None,
    ) -> None:
        super().__init__()
        if backbone_pretrained:
            raise ModelError(
                "timm has no ImageNet weights for SegFormer's MiT encoder; "
                "train OFF-Net from scratch or load saved weights with pretrained="
            )
        lengths = {len(embed_dims), len(depths), len(num_heads), len(sr_ratios)}
        if lengths != {4}:
            raise ModelError("embed_dims, depths, num_heads and sr_ratios need 4 entries each")
        self.embed_dims = tuple(int(d) for d in embed_dims)
        self.depths = tuple(int(d) for d in depths)
        self.num_heads = tuple(int(d) for d in num_heads)
        self.sr_ratios = tuple(int(d) for d in sr_ratios)
        self.mlp_ratio = mlp_ratio
        self.decoder_dim = decoder_dim
        self.drop_path_rate = drop_path_rate
        self.dropout_rate = dropout
        self.num_classes = num_classes
        self.backbone_pretrained = backbone_pretrained
        self.max_depth_m = max_depth_m
        self.model_name = model_name
        self.required_inputs = ("rgb", "dense_depth", "intrinsics")

        self.sne = SurfaceNormalEstimator()
        total = sum(self.depths)
        rates = [drop_path_rate * i / max(total - 1, 1) for i in range(total)]
        stages = []
        in_channels, first = 3, 0
        for i, dim in enumerate(self.embed_dims):
            stages.append(
                MixTransformerStage(
                    in_channels,
                    dim,
                    patch_size=7 if i == 0 else 3,
                    stride=4 if i == 0 else 2,
                    depth=self.depths[i],
                    num_heads=self.num_heads[i],
                    sr_ratio=self.sr_ratios[i],
                    mlp_ratio=mlp_ratio,
                    drop_paths=rates[first : first + self.depths[i]],
                )
            )
            in_channels, first = dim, first + self.depths[i]
        self.stages = nn.ModuleList(stages)
        self.fusion = GatedFusion(self.embed_dims[0])
        self.decoder = SegFormerHead(self.embed_dims, decoder_dim, num_classes, dropout)
        self.apply(_init_weights)
        # mmseg's decode heads start the classifier small (fan-out init would
        # give it std 1 and an initial loss far above log 2).
        nn.init.normal_(self.decoder.classifier.weight, std=0.01)

    def get_config(self) -> dict[str, Any]:
        return {
            "embed_dims": list(self.embed_dims),
            "depths": list(self.depths),
            "num_heads": list(self.num_heads),
            "sr_ratios": list(self.sr_ratios),
            "mlp_ratio": self.mlp_ratio,
            "decoder_dim": self.decoder_dim,
            "drop_path_rate": self.drop_path_rate,
            "dropout": self.dropout_rate,
            "num_classes": self.num_classes,
            "backbone_pretrained": self.backbone_pretrained,
            "max_depth_m": self.max_depth_m,
            "model_name": self.model_name,
        }

    def normals(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """SNE normals ``(B, 3, H, W)`` from normalised ``dense_depth`` and ``intrinsics``."""
        normals: Tensor = self.sne(inputs["dense_depth"], inputs["intrinsics"])
        return normals

    def forward_features(self, inputs: Mapping[str, Tensor]) -> list[Tensor]:
        """Normalised inputs → the decoder's four maps (1/4, 1/8, 1/16, 1/32).

        The first is the gated RGB stream; stage 2 starts from the fused sum.
        """
        stage1 = cast(MixTransformerStage, self.stages[0])
        x, h, w = stage1.forward_tokens(inputs["rgb"])
        y, _, _ = stage1.forward_tokens(self.normals(inputs))
        gated, fused = self.fusion(x, y)
        features = [_tokens_to_map(gated, h, w)]
        stream = _tokens_to_map(fused, h, w)
        for stage in self.stages[1:]:
            stream = stage(stream)
            features.append(stream)
        return features

    def forward_normalized(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """Normalised inputs → logits ``(B, num_classes, H, W)`` at the input size."""
        size = inputs["rgb"].shape[-2:]
        logits = self.decoder(self.forward_features(inputs))
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)


# -- builder ---------------------------------------------------------------------


def _create(name: str, **kwargs: Any) -> OFFNet:
    config: dict[str, Any] = {**default_cfgs[name].kwargs, **kwargs, "model_name": name}
    return OFFNet(**config)


# -- default configurations ---------------------------------------------------------

default_cfgs: dict[str, ModelSpec] = {
    spec.name: spec
    for spec in (
        ModelSpec(
            name="offnet_rgb_dd",
            family="offnet",
            fusion="baseline",
            inputs=("rgb", "dense_depth", "intrinsics"),
            description=(
                "OFF-Net baseline (ORFD, Min et al., ICRA 2022): RGB + surface normals from D_d "
                "and K, MiT-B2 encoder with gated fusion after stage 1, SegFormer decoder."
            ),
            kwargs={
                "embed_dims": (64, 128, 320, 512),
                "depths": (3, 4, 6, 3),
                "num_heads": (1, 2, 5, 8),
                "sr_ratios": (8, 4, 2, 1),
                "decoder_dim": 256,
            },
            tiny_kwargs={
                "embed_dims": (16, 32, 48, 64),
                "depths": (1, 1, 1, 1),
                "num_heads": (1, 1, 2, 2),
                "decoder_dim": 32,
                "drop_path_rate": 0.0,
            },
            # Table III of the TOMD paper (A100).
            paper={"overall": {"accuracy": 95.70, "iou": 84.70, "f1": 91.70, "fps": 15.65}},
        ),
    )
}

# -- entry points -----------------------------------------------------------------


@entry_point(default_cfgs)
def offnet_rgb_dd(name: str, **kwargs: Any) -> OFFNet:
    """OFF-Net with MiT-B2, RGB + normals from dense depth."""
    return _create(name, **kwargs)
