"""The building blocks of the DMF network: dynamic convolution modules and the DMNet head.

Split from :mod:`model_zoo.dcm` (which re-exports the public names); the
architecture is described there.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._layers import ConvBNReLU
from .errors import ModelError

__all__ = [
    "DynamicConvModule",
    "DynamicMultiscaleHead",
    "adaptive_avg_pool_matmul",
    "dynamic_depthwise_conv",
    "input_adapter",
]


def _pool_matrix(size: int, bins: int, like: Tensor) -> Tensor:
    """``(bins, size)`` averaging matrix with adaptive_avg_pool's bin edges."""
    weights = torch.zeros(bins, size, dtype=like.dtype, device=like.device)
    for i in range(bins):
        start = (i * size) // bins
        end = -((-(i + 1) * size) // bins)  # ceil((i + 1) * size / bins)
        weights[i, start:end] = 1.0 / (end - start)
    return weights


def adaptive_avg_pool_matmul(x: Tensor, bins: int) -> Tensor:
    """``F.adaptive_avg_pool2d(x, bins)`` as two matrix products.

    Same bins (start = ⌊i·H/k⌋, end = ⌈(i+1)·H/k⌉) and same values; a
    rectangle's mean is a row mean of column means. Used because ONNX has no
    adaptive pooling when k does not divide H (k = 3, 5, 7 rarely do), and the
    matrices are tiny.

    Args:
        x: ``(B, C, H, W)``.
        bins: output size k.

    Returns:
        ``(B, C, k, k)``.
    """
    rows = _pool_matrix(int(x.shape[-2]), bins, x)
    cols = _pool_matrix(int(x.shape[-1]), bins, x)
    return torch.matmul(torch.matmul(rows, x), cols.t())


def dynamic_depthwise_conv(x: Tensor, filters: Tensor) -> Tensor:
    """Convolve each sample's channels with that sample's own k×k filters.

    All B·C (sample, channel) pairs run as one grouped convolution over a
    ``(1, B·C, H, W)`` view, instead of a Python loop over the batch. Output
    keeps the input size: odd k pads (k−1)/2 on every side; even k pads one
    more row/column at the top/left than at the bottom/right (DMNet's choice).
    Like ``F.conv2d`` this is cross-correlation.

    Args:
        x: ``(B, C, H, W)`` features.
        filters: ``(B, C, k, k)`` per-sample depthwise filters.

    Returns:
        ``(B, C, H, W)``.

    Raises:
        ModelError: batch/channel counts differ or filters are not square.
    """
    # Plain ints: when traced for export the sizes become constants, which
    # ONNX needs for the kernel shape and the group count.
    b, c, h, w = (int(s) for s in x.shape)
    if filters.shape[0] != b or filters.shape[1] != c or filters.shape[2] != filters.shape[3]:
        raise ModelError(f"filters {tuple(filters.shape)} do not fit features {tuple(x.shape)}")
    k = int(filters.shape[-1])
    pad = (k - 1) // 2
    # F.pad order: (left, right, top, bottom)
    padding = (pad, pad, pad, pad) if k % 2 == 1 else (pad + 1, pad, pad + 1, pad)
    x = F.pad(x.reshape(1, b * c, h, w), padding)
    out = F.conv2d(x, filters.reshape(b * c, 1, k, k), groups=b * c)
    return out.reshape(b, c, h, w)


class DynamicConvModule(nn.Module):
    """One DCM: ``O_k = Conv1×1(f_k(F1) ⊛ g_k(F2))`` (paper Eq. 1).

    Args:
        in_channels: c, channels of F1 and F2.
        channels: c', channels of the reduced map and of O_k.
        kernel_size: k, size of the generated filters (any k ≥ 1).
    """

    def __init__(self, in_channels: int, channels: int, kernel_size: int) -> None:
        super().__init__()
        if kernel_size < 1:
            raise ModelError(f"DCM kernel size must be >= 1, got {kernel_size}")
        self.kernel_size = kernel_size
        self.filter_gen = nn.Conv2d(in_channels, channels, 1)  # g_k after pooling
        self.reduce = ConvBNReLU(in_channels, channels, 1)  # f_k
        self.norm = nn.BatchNorm2d(channels)
        self.act = nn.ReLU(inplace=True)
        self.fuse = ConvBNReLU(channels, channels, 1)  # the 1×1 conv giving O_k

    def filters(self, f2: Tensor) -> Tensor:
        """``g_k(F2)``: ``(B, c, h, w)`` → per-sample filters ``(B, c', k, k)``."""
        filters: Tensor = self.filter_gen(adaptive_avg_pool_matmul(f2, self.kernel_size))
        return filters

    def forward(self, f1: Tensor, f2: Tensor) -> Tensor:
        """``(B, c, h, w)`` ×2 → O_k ``(B, c', h, w)``."""
        out = dynamic_depthwise_conv(self.reduce(f1), self.filters(f2))
        o_k: Tensor = self.fuse(self.act(self.norm(out)))
        return o_k


class DynamicMultiscaleHead(nn.Module):
    """Parallel DCMs and the DMNet bottleneck/classifier.

    Args:
        in_channels: c of F1/F2.
        channels: c' of each DCM and width of the 3×3 bottleneck (512 in DMNet).
        kernel_sizes: the DCM filter sizes.
        bottleneck_channels: output channels of the 3×3 bottleneck.
        num_classes: output classes.
        dropout: channel dropout before the classifier.
        concat_f2: also concatenate F2: [F1, F2, O_1..O_7] (default [F1, O_1..O_7]).
    """

    def __init__(
        self,
        in_channels: int,
        channels: int,
        kernel_sizes: Sequence[int],
        bottleneck_channels: int,
        num_classes: int,
        dropout: float,
        *,
        concat_f2: bool = False,
    ) -> None:
        super().__init__()
        self.concat_f2 = concat_f2
        self.dcms = nn.ModuleList(DynamicConvModule(in_channels, channels, k) for k in kernel_sizes)
        concatenated = (2 if concat_f2 else 1) * in_channels + len(kernel_sizes) * channels
        self.bottleneck = ConvBNReLU(concatenated, bottleneck_channels, 3)
        self.dropout = nn.Dropout2d(dropout)
        self.classifier = nn.Conv2d(bottleneck_channels, num_classes, 1)
        nn.init.normal_(self.classifier.weight, std=0.01)  # mmseg's conv_seg init
        if self.classifier.bias is not None:
            nn.init.zeros_(self.classifier.bias)

    def forward(self, f1: Tensor, f2: Tensor) -> Tensor:
        """F1, F2 ``(B, c, h, w)`` → logits ``(B, num_classes, h, w)``."""
        kept = [f1, f2] if self.concat_f2 else [f1]
        features = torch.cat([*kept, *(dcm(f1, f2) for dcm in self.dcms)], dim=1)
        logits: Tensor = self.classifier(self.dropout(self.bottleneck(features)))
        return logits


def input_adapter() -> nn.Conv2d:
    """1 → 3 channel 1×1 conv starting as (D, D, D): timm's sum-of-RGB-kernels rule."""
    conv = nn.Conv2d(1, 3, 1, bias=False)
    nn.init.ones_(conv.weight)
    return conv
