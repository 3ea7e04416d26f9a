"""The optimiser and the learning-rate schedule of a training run.

SGD with momentum is the paper's (section V-A). AdamW (Loshchilov & Hutter,
ICLR 2019; torch's defaults β = (0.9, 0.999), ε = 1e-8) is the CPU recipe's:
tiny models from random weights on a few hundred steps (see
:mod:`model_zoo.benchmark.recipes`). Either way weight decay applies to the
weights only, never to biases or normalisation parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from ._trainconfig import TrainConfig

__all__ = ["build_optimizer", "build_scheduler"]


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
