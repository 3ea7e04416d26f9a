"""Training augmentation: crops, flips and a brightness gain that keep every modality aligned.

Split from :mod:`model_zoo.benchmark.train`, which re-exports :func:`augment_sample`.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from tomd_datasets.inputs import IMAGE_INPUTS
from tomd_datasets.rig import PIXEL_ORIGIN

__all__ = ["augment_sample"]


def _mirror_intrinsics(K: Tensor, width: int) -> Tensor:
    """K of the horizontally flipped image (one-based pixel origin kept)."""
    out = K.clone()
    # column j ↦ W−1−j, centre u = j + o ↦ W − 1 + 2o − u
    out[0, 2] = width - 1 + 2 * PIXEL_ORIGIN - K[0, 2]
    return out


def _chromaticity(rgb: Tensor) -> Tensor:
    """``(3, H, W)`` uint8 → ``(2, H, W)`` float32 r, g (0 where R+G+B = 0)."""
    x = rgb.double()
    s = x.sum(0, keepdim=True)
    rg = torch.where(s > 0, x[:2] / s.clamp_min(1.0), torch.zeros_like(x[:2]))
    return rg.float()


def augment_sample(
    sample: Mapping[str, Tensor],
    generator: torch.Generator,
    *,
    hflip: bool = True,
    gain: tuple[float, float] | None = (0.8, 1.25),
    crop: tuple[int, int] | None = None,
    crop_max_ratio: float | None = None,
) -> dict[str, Tensor]:
    """Augment one decoded frame, keeping every modality aligned with the mask.

    Args:
        sample: tensors as the Decoder gives them (``rgb`` ``(3, H, W)`` uint8;
            depth ``(1, H, W)`` metres; rgD ``(3, H, W)``; ``intrinsics``
            ``(3, 3)``; ``mask`` ``(H, W)``); other keys pass through.
        generator: source of the random draws (one per frame and epoch).
        hflip: flip with probability 0.5: every image-like tensor and the mask
            along W, and K's principal point mirrored.
        gain: multiply RGB by a factor drawn from this range (clipped to 0..255);
            rgD's r, g are recomputed from the new RGB, depth is untouched.
        crop: ``(width, height)`` window at a random place (the whole frame
            where it is smaller); K's principal point moves with it.
        crop_max_ratio: redraw the window (up to 10 draws in all) while one
            mask class covers more than this fraction of it.

    Returns:
        A new dict; the input is not modified.
    """
    out = dict(sample)
    if crop is not None:
        h, w = (int(v) for v in out["mask"].shape[-2:])
        cw, ch = min(crop[0], w), min(crop[1], h)
        for _ in range(10 if crop_max_ratio is not None else 1):
            x0 = int(torch.randint(0, w - cw + 1, (), generator=generator))
            y0 = int(torch.randint(0, h - ch + 1, (), generator=generator))
            if crop_max_ratio is None:
                break
            share = float(out["mask"][..., y0 : y0 + ch, x0 : x0 + cw].float().mean())
            if max(share, 1.0 - share) <= crop_max_ratio:
                break
        for key in (*IMAGE_INPUTS, "mask"):
            if key in out:
                out[key] = out[key][..., y0 : y0 + ch, x0 : x0 + cw]
        if "intrinsics" in out:
            k = out["intrinsics"].clone()
            k[0, 2] -= x0
            k[1, 2] -= y0
            out["intrinsics"] = k
    flip = hflip and bool(torch.rand((), generator=generator) < 0.5)
    factor = 1.0
    if gain is not None:
        lo, hi = gain
        factor = float(lo + (hi - lo) * torch.rand((), generator=generator))
    if flip:
        for key in (*IMAGE_INPUTS, "mask"):
            if key in out:
                out[key] = out[key].flip(-1)
        if "intrinsics" in out:
            out["intrinsics"] = _mirror_intrinsics(out["intrinsics"], int(out["mask"].shape[-1]))
    if factor != 1.0 and "rgb" in out:
        rgb = (out["rgb"].float() * factor).round().clamp(0, 255).to(torch.uint8)
        out["rgb"] = rgb
        for key in ("rgd_s", "rgd_d"):
            if key in out:
                out[key] = torch.cat([_chromaticity(rgb), out[key][2:]], 0)
    return out
