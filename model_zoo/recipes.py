"""Training recipes: the one home of the settings that ``tomd demo``, the study and
``tomd train --recipe`` share.

A recipe is a named set of :class:`~model_zoo.benchmark.TrainConfig` fields.
Two exist:

* ``paper`` — the paper's (section V-A): SGD with momentum 0.9, lr 0.001,
  batch 40, the full-size models with an ImageNet backbone. ``tomd train``'s
  defaults are this recipe.
* ``cpu`` — what makes the tiny models learn from random weights on two CPU
  cores, chosen on the validation split of the study's world (see the README's
  study section for the evidence): whole frames rather than crops (a crop hides
  where in the frame it was cut, and the class-ratio redraw shows the trail far
  more often than a frame does), AdamW (Loshchilov & Hutter, ICLR 2019) at lr
  0.002 with a poly decay, batch 8, the cross-entropy plus the soft Dice loss
  of the trail (see :mod:`model_zoo.benchmark._optim`: without it a model
  from random weights predicts no trail at all for its first 120–200 steps),
  and validation that keeps the best model.

This module imports nothing heavy: parsers read its defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Final, Literal

__all__ = ["CPU_RECIPE", "PAPER_RECIPE", "RECIPES", "Recipe"]


@dataclass(frozen=True)
class Recipe:
    """A named set of training settings (each a ``TrainConfig`` field of the same name).

    Attributes:
        name: what ``--recipe`` takes.
        description: one line for ``--help``.
        tiny: the models' tiny variants (small backbone and widths).
        optimizer: ``sgd`` or ``adamw``.
        lr: initial learning rate.
        batch_size: global batch.
        weight_decay: on weights only.
        crop: ``(width, height)`` random crops, or ``None``: whole frames.
        schedule: ``poly`` or ``constant``.
        dice_weight: weight of the Dice term beside the cross-entropy (0: none).
    """

    name: str
    description: str
    tiny: bool
    optimizer: Literal["sgd", "adamw"]
    lr: float
    batch_size: int
    weight_decay: float = 1e-4
    crop: tuple[int, int] | None = None
    schedule: Literal["poly", "constant"] = "poly"
    dice_weight: float = 0.0

    def settings(self) -> dict[str, Any]:
        """The ``TrainConfig`` keyword arguments of this recipe (every field but the names)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _LABELS}


#: The fields of a :class:`Recipe` that name it rather than set anything.
_LABELS: Final = ("name", "description")


PAPER_RECIPE: Final = Recipe(
    name="paper",
    description="the paper's: SGD (momentum 0.9), lr 0.001, batch 40, full-size models",
    tiny=False,
    optimizer="sgd",
    lr=0.001,
    batch_size=40,
)

CPU_RECIPE: Final = Recipe(
    name="cpu",
    description="tiny models from random weights on a CPU: whole frames, AdamW lr 0.002, "
    "batch 8, cross-entropy + Dice",
    tiny=True,
    optimizer="adamw",
    lr=0.002,
    batch_size=8,
    dice_weight=1.0,
)

#: ``--recipe`` choices.
RECIPES: Final = {r.name: r for r in (PAPER_RECIPE, CPU_RECIPE)}
