"""Small building blocks shared by the model families.

The conv-norm-act block and stochastic depth are timm's (``timm.layers``), as
every timm model family uses them. :class:`InputBatchNorm` and
:func:`split_batchnorms` stay here: timm has no layer that keeps one set of
batch-norm statistics per input in front of shared convolutions.
"""

from __future__ import annotations

import copy

from torch import Tensor, nn

__all__ = ["ConvBNReLU", "DropPath", "InputBatchNorm", "split_batchnorms"]


def ConvBNReLU(in_channels: int, out_channels: int, kernel_size: int = 1) -> nn.Module:
    """Conv (no bias, "same" padding for odd k) → BatchNorm → ReLU (mmseg's ConvModule).

    ``timm.layers.ConvNormAct``: parameters ``conv.weight`` and ``bn.*``.
    """
    from timm.layers.conv_bn_act import ConvNormAct  # heavy: timm (its models load with it)

    layer: nn.Module = ConvNormAct(
        in_channels, out_channels, kernel_size, bias=False, act_layer=nn.ReLU
    )
    return layer


def DropPath(p: float = 0.0) -> nn.Module:
    """Stochastic depth: zero a residual branch per sample with probability ``p`` (train only).

    Kept samples are scaled by 1/(1-p) so the expectation is unchanged
    (``timm.layers.DropPath``).
    """
    from timm.layers.drop import DropPath as TimmDropPath  # heavy: timm (its models load with it)

    layer: nn.Module = TimmDropPath(p)
    return layer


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
