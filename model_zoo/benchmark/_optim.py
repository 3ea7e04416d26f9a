"""The optimiser, the learning-rate schedule and the loss of a training run.

SGD with momentum is the paper's (section V-A). AdamW (Loshchilov & Hutter,
ICLR 2019; torch's defaults β = (0.9, 0.999), ε = 1e-8) is the CPU recipe's:
tiny models from random weights on a few hundred steps (see
:mod:`model_zoo.benchmark.recipes`). Either way weight decay applies to the
weights only, never to biases or normalisation parameters.

The loss is the cross-entropy over the two classes (the paper's), plus, with
``dice_weight`` > 0, that times the soft Dice loss of the traversable class
(Milletari et al., 3DV 2016: ``1 − (2Σpt + 1) / (Σp + Σt + 1)`` over the batch's
labelled pixels). The trail covers about a tenth of a frame: with
cross-entropy alone a model from random weights first learns to say "no
trail" everywhere and stays there for a while (on the demo's world, no trail
pixel was predicted for the first 120–200 steps); the Dice term weighs the
trail as much as the rest from the first step. Both are standard in
semantic-segmentation toolboxes (mmsegmentation's ``CrossEntropyLoss`` +
``DiceLoss``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ._trainconfig import TrainConfig
from .metrics import IGNORE_INDEX

__all__ = ["build_optimizer", "build_scheduler", "dice_loss", "segmentation_loss"]


def _param_groups(model: nn.Module, weight_decay: float) -> list[dict[str, object]]:
    decay: list[nn.Parameter] = []
    no_decay: list[nn.Parameter] = []
    for name, p in model.named_parameters():
        (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]


def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.Optimizer:
    """``cfg.optimizer`` over ``model``'s parameters (``momentum`` is SGD's only)."""
    groups = _param_groups(model, cfg.weight_decay)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(groups, lr=cfg.lr)
    return torch.optim.SGD(groups, lr=cfg.lr, momentum=cfg.momentum)


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: TrainConfig, total: int
) -> torch.optim.lr_scheduler.LRScheduler:
    """``poly``: ``lr·(1 − t/total)^poly_power`` (torch's PolynomialLR); ``constant``: lr."""
    if cfg.schedule == "poly":
        return torch.optim.lr_scheduler.PolynomialLR(
            optimizer, total_iters=total, power=cfg.poly_power
        )
    return torch.optim.lr_scheduler.ConstantLR(optimizer, factor=1.0, total_iters=0)


def dice_loss(logits: Tensor, mask: Tensor) -> Tensor:
    """Soft Dice loss of class 1 over the labelled pixels of the batch (0: perfect).

    Args:
        logits: ``(B, 2, H, W)``; mask: ``(B, H, W)`` int64 (0, 1, or ``IGNORE_INDEX``).
    """
    valid = (mask != IGNORE_INDEX).to(logits.dtype)
    p = logits.float().softmax(1)[:, 1] * valid
    t = (mask == 1).to(p.dtype) * valid
    return 1.0 - (2.0 * (p * t).sum() + 1.0) / (p.sum() + t.sum() + 1.0)


def segmentation_loss(logits: Tensor, mask: Tensor, dice_weight: float = 0.0) -> Tensor:
    """Cross-entropy (pixels marked ``IGNORE_INDEX`` left out) + ``dice_weight`` × Dice.

    An unlabelled batch gives a zero that still touches every parameter (DDP sync).
    """
    if not bool((mask != IGNORE_INDEX).any()):
        return logits.sum() * 0.0
    loss = F.cross_entropy(logits, mask, ignore_index=IGNORE_INDEX)
    if dice_weight:
        loss = loss + dice_weight * dice_loss(logits, mask)
    return loss
