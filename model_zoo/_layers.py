"""Small building blocks shared by the model families."""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

__all__ = ["ConvBNReLU", "DropPath", "InputBatchNorm", "split_batchnorms"]


class ConvBNReLU(nn.Sequential):
    """Conv (no bias, "same" padding for odd k) → BatchNorm → ReLU (mmseg's ConvModule)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 1) -> None:
        super().__init__(
            nn.Conv2d(in_channels, out_channels, kernel_size, padding=kernel_size // 2, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )


class DropPath(nn.Module):
    """Stochastic depth: zero a residual branch per sample with probability ``p`` (train only).

    Kept samples are scaled by 1/(1-p) so the expectation is unchanged.
    """

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        self.p = p

    def forward(self, x: Tensor) -> Tensor:
        """Any shape ``(B, ...)`` → same shape."""
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = torch.empty((x.shape[0],) + (1,) * (x.dim() - 1), dtype=x.dtype, device=x.device)
        return x * mask.bernoulli_(keep) / keep

    def extra_repr(self) -> str:
        return f"p={self.p}"


class InputBatchNorm(nn.Module):
    """One batch-norm layer per input in front of shared convolutions.

    A backbone shared by two inputs as different as RGB and rgD would otherwise
    average both inputs' statistics into one set of running means, which fits
    neither in eval mode. The convolutions stay shared; ``active`` (set by the
    owner before each pass) selects which input's normalisation runs.

    Args:
        norm: the layer to copy (its weights and running statistics seed every copy).
        num_inputs: how many copies.
    """

    def __init__(self, norm: nn.Module, num_inputs: int) -> None:
        super().__init__()
        self.norms = nn.ModuleList([copy.deepcopy(norm) for _ in range(num_inputs)])
        self.active = 0

    def forward(self, x: Tensor) -> Tensor:
        """``(B, C, H, W)`` → same shape, normalised by input ``active``'s layer."""
        out: Tensor = self.norms[self.active](x)
        return out


def split_batchnorms(module: nn.Module, num_inputs: int) -> list[InputBatchNorm]:
    """Replace every batch-norm layer below ``module`` by an :class:`InputBatchNorm`.

    Returns the new layers, in module order, so the owner can switch them.
    """
    out: list[InputBatchNorm] = []
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.modules.batchnorm._BatchNorm):
                wrapped = InputBatchNorm(child, num_inputs)
                setattr(parent, name, wrapped)
                out.append(wrapped)
    return out
