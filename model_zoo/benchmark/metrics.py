"""The evaluation metric, frozen and versioned: one pooled confusion matrix per split.

Definition (``METRIC_VERSION`` = ``"1.0"``, the ORFD convention the TOMD paper follows):

* **Resolution.** Every frame is scored at the resolution its ground-truth mask is
  stored at (the converted repository's image size; 1920×1080 for the real data).
  A model that runs at a smaller input size has its logits upsampled bilinearly
  (``align_corners=False``) to the mask's size *before* the decision; a folder of
  predicted masks must already be at that size (anything else is rejected).
* **Decision.** Class 1 (traversable) where its logit is strictly larger than class
  0's (``argmax``; a tie is non-traversable), i.e. softmax probability > 0.5.
  Predicted mask files: non-zero / the palette's traversable colour is class 1.
* **Ignored pixels.** Only ground-truth pixels whose value is neither 0 nor 1
  (``IGNORE_INDEX`` = -100: an unlabelled frame or pixel) are left out. TOMD's
  annotated frames are fully labelled, so in practice no pixel is ignored; there
  is no void border and no ignore band around the trail edge.
* **Accumulation.** One 2×2 confusion matrix (TP, FP, FN, TN of the traversable
  class, int64 counts) summed over *all pixels of all frames* of the split, then
  the figures computed once from it: no per-image means. A per-illumination matrix
  sums the frames of that level, so the levels' matrices add up to the overall one.
* **Figures**, traversable class, fractions in [0, 1] (tables print per cent)::

      accuracy  = (TP + TN) / (TP + FP + FN + TN)     both classes
      precision = TP / (TP + FP)
      recall    = TP / (TP + FN)
      IoU       = TP / (TP + FP + FN)
      F1        = 2 TP / (2 TP + FP + FN)             = 2PR / (P + R) = 2 IoU / (1 + IoU)

  A ratio whose denominator is zero is undefined and reported as NaN (``null``
  in JSON), never as 0 or 1: e.g. precision when nothing is predicted
  traversable. F1 and IoU stay defined while any pixel is traversable in either
  the prediction or the ground truth.

A note on the paper's tables. With pooled counts F1 is a function of IoU alone,
F1 = 2·IoU/(1 + IoU). Of the TOMD paper's Table III/IV rows only "Mixed RGB/rgD_d,
overall" (IoU 89.16 → F1 94.27) and OFF-Net (84.70 → 91.72 vs 91.70 printed) satisfy
it; the others look like per-image averages, and the "high, RGB" row prints F1 =
IoU = 79.58 (likely a typo). The figures here are the pooled convention throughout,
so they compare with each other and with ORFD, not necessarily with every paper row.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import torch
from torch import Tensor

from ._errors import BenchmarkError

__all__ = [
    "IGNORE_INDEX",
    "METRIC_DEFINITION",
    "METRIC_NAMES",
    "METRIC_VERSION",
    "Confusion",
    "confusion",
    "logits_to_classes",
    "pooled",
]

#: Version of the metric definition above; recorded in every result and checked by
#: the leaderboard. Bump it whenever any bullet of the definition changes.
METRIC_VERSION: Final = "1.0"
#: Ground-truth value of unlabelled pixels (the data side's, and cross-entropy's default).
IGNORE_INDEX: Final = -100
#: The figures of a :class:`Confusion`, in table order.
METRIC_NAMES: Final = ("accuracy", "precision", "recall", "iou", "f1")

#: The definition in words, written into every result file beside the version.
METRIC_DEFINITION: Final[Mapping[str, str]] = {
    "name": "tomd-pooled-traversable",
    "resolution": "the stored ground-truth mask's; model logits are bilinearly upsampled "
    "(align_corners=False) to it before the decision",
    "decision": "traversable where logit[1] > logit[0] (argmax, ties non-traversable); "
    "mask files: non-zero / palette (128, 64, 128) is traversable",
    "ignored": "ground-truth pixels that are neither 0 nor 1 (-100, unlabelled); none in "
    "TOMD's annotated frames",
    "accumulation": "one confusion matrix summed over all pixels of all frames of the split "
    "(no per-image means); per-illumination matrices sum to the overall one",
    "figures": "traversable class, fractions: accuracy (both classes), precision, recall, "
    "IoU = TP/(TP+FP+FN), F1 = 2TP/(2TP+FP+FN); a zero denominator gives null",
}


def _ratio(num: int, den: int) -> float:
    return num / den if den else math.nan


@dataclass(frozen=True)
class Confusion:
    """A 2×2 confusion matrix of the traversable class (pixel counts).

    Attributes:
        tp: traversable predicted traversable.
        fp: non-traversable predicted traversable.
        fn: traversable predicted non-traversable.
        tn: non-traversable predicted non-traversable.
    """

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __post_init__(self) -> None:
        for name in ("tp", "fp", "fn", "tn"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise BenchmarkError(
                    f"confusion count {name} must be a non-negative int, got {value!r}"
                )

    def __add__(self, other: Confusion) -> Confusion:
        return Confusion(
            self.tp + other.tp, self.fp + other.fp, self.fn + other.fn, self.tn + other.tn
        )

    @property
    def pixels(self) -> int:
        """Pixels counted (ignored ones excluded)."""
        return self.tp + self.fp + self.fn + self.tn

    @property
    def accuracy(self) -> float:
        """(TP + TN) / all counted pixels; NaN when nothing was counted."""
        return _ratio(self.tp + self.tn, self.pixels)

    @property
    def precision(self) -> float:
        """TP / (TP + FP); NaN when nothing is predicted traversable."""
        return _ratio(self.tp, self.tp + self.fp)

    @property
    def recall(self) -> float:
        """TP / (TP + FN); NaN when nothing is traversable in the ground truth."""
        return _ratio(self.tp, self.tp + self.fn)

    @property
    def iou(self) -> float:
        """TP / (TP + FP + FN); NaN when neither side has a traversable pixel."""
        return _ratio(self.tp, self.tp + self.fp + self.fn)

    @property
    def f1(self) -> float:
        """2TP / (2TP + FP + FN) (= 2PR/(P+R) where both are defined); NaN as :attr:`iou`."""
        return _ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn)

    def metrics(self) -> dict[str, float]:
        """``{name: value}`` for :data:`METRIC_NAMES` (fractions, NaN where undefined)."""
        return {name: float(getattr(self, name)) for name in METRIC_NAMES}

    def to_dict(self) -> dict[str, int]:
        """``{"tp": .., "fp": .., "fn": .., "tn": ..}``."""
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "tn": self.tn}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Confusion:
        """Inverse of :meth:`to_dict`.

        Raises:
            BenchmarkError: a count is missing, negative or not an integer.
        """
        try:
            return cls(**{k: data[k] for k in ("tp", "fp", "fn", "tn")})
        except (KeyError, TypeError) as err:
            raise BenchmarkError(f"confusion matrix needs integer tp, fp, fn, tn: {err}") from err


def confusion(pred: Tensor, target: Tensor, *, ignore_index: int = IGNORE_INDEX) -> Confusion:
    """Count one prediction against its ground truth.

    Args:
        pred: class map, ``(..., H, W)`` bool or integer, 1/True = traversable
            (any non-zero value counts as traversable).
        target: ground truth of the same shape, integer: 1 traversable, 0 not,
            ``ignore_index`` unlabelled (left out).

    Returns:
        The pixel counts (summed over any leading batch dimensions).

    Raises:
        BenchmarkError: shapes differ, or ``target`` holds values other than 0, 1
            and ``ignore_index``.
    """
    if tuple(pred.shape) != tuple(target.shape):
        raise BenchmarkError(
            f"prediction is {tuple(pred.shape)} but ground truth is {tuple(target.shape)}"
        )
    t = target.detach().reshape(-1).cpu().numpy().astype(np.int64, copy=False)
    p = (pred.detach().reshape(-1) != 0).cpu().numpy()
    valid = t != ignore_index
    if not valid.all():
        t, p = t[valid], p[valid]
    bad = (t != 0) & (t != 1)
    if bad.any():
        values = sorted({int(v) for v in np.unique(t[bad])})[:5]
        raise BenchmarkError(
            f"ground truth holds values {values}; expected 0, 1 or {ignore_index} (unlabelled)"
        )
    # one pass: code = 2·truth + prediction → counts of (tn, fp, fn, tp)
    tn, fp, fn, tp = (int(x) for x in np.bincount(2 * t + p, minlength=4))
    return Confusion(tp=tp, fp=fp, fn=fn, tn=tn)


def logits_to_classes(logits: Tensor, size: tuple[int, int] | None = None) -> Tensor:
    """Logits → class map, as the metric defines it.

    Args:
        logits: ``(B, 2, h, w)``.
        size: ``(H, W)`` of the ground truth; logits of another size are bilinearly
            upsampled (``align_corners=False``) to it first.

    Returns:
        ``(B, H, W)`` int64, 1 = traversable (ties give 0).

    Raises:
        BenchmarkError: ``logits`` is not ``(B, 2, h, w)``.
    """
    if logits.dim() != 4 or logits.shape[1] != 2:
        raise BenchmarkError(f"logits must be (B, 2, H, W), got {tuple(logits.shape)}")
    if size is not None and tuple(logits.shape[-2:]) != tuple(size):
        logits = torch.nn.functional.interpolate(
            logits.float(), size=size, mode="bilinear", align_corners=False
        )
    return (logits[:, 1] > logits[:, 0]).long()


def pooled(parts: Mapping[str, Confusion]) -> Confusion:
    """The sum of several matrices (e.g. the illumination levels → overall)."""
    total = Confusion()
    for part in parts.values():
        total = total + part
    return total
