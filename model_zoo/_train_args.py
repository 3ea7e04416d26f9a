"""The options of ``tomd train``: the recipe, validation, and where and how it runs.

Split from :mod:`model_zoo.cli`, which builds the ``train`` verb's parser with them.
"""

from __future__ import annotations

import argparse

from model_zoo.recipes import PAPER_RECIPE, RECIPES

__all__ = ["add_recipe_args", "add_run_args", "add_validation_args", "apply_recipe"]


def _gain_arg(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--gain must look like 0.8:1.25, got {text!r}") from None
    return lo, hi


def _val_split_arg(text: str) -> str | None:
    return None if text.lower() == "none" else text


def add_validation_args(p: argparse.ArgumentParser) -> None:
    """Validation while ``tomd train`` trains, the best model, early stopping, TensorBoard."""
    g = p.add_argument_group("validation")
    g.add_argument(
        "--val-split",
        type=_val_split_arg,
        default="auto",
        metavar="NAME",
        help="split scored while training, with the metric of `tomd evaluate` (pooled IoU per "
        "illumination level and overall, and the mean loss); OUT/model is the best model by "
        "overall IoU. Default: validation when the dataset config has it; none: no validation "
        "(OUT/model is then the last model)",
    )
    g.add_argument(
        "--val-every",
        type=int,
        metavar="N",
        help="validate every N optimiser steps, and at the last step (default: each epoch end)",
    )
    g.add_argument(
        "--val-limit",
        type=int,
        metavar="N",
        help="score only N validation frames, evenly spaced over the split (speed, smoke tests)",
    )
    g.add_argument(
        "--patience",
        type=int,
        metavar="K",
        help="stop once K evaluations in a row bring no better overall IoU (default: never)",
    )
    g.add_argument(
        "--no-tensorboard",
        action="store_true",
        help="write no TensorBoard events (and no line saying tensorboard is missing)",
    )


def add_recipe_args(p: argparse.ArgumentParser) -> None:
    """The optimisation and augmentation options of ``tomd train`` (default: the paper's recipe).

    The options a recipe sets default to ``None`` here; :func:`apply_recipe` fills them.
    """
    p.add_argument(
        "--recipe",
        choices=sorted(RECIPES),
        default=PAPER_RECIPE.name,
        help="defaults for --tiny, --crop, --optimizer, --lr, --batch-size, --weight-decay, "
        "--schedule and --dice-weight (options given on the command line win): "
        + "; ".join(f"{r.name}: {r.description}" for r in RECIPES.values())
        + f" (default {PAPER_RECIPE.name})",
    )
    p.add_argument("--epochs", type=int, default=50, help="passes over the split (default 50)")
    p.add_argument("--max-steps", type=int, help="stop after this many steps in total")
    p.add_argument("--batch-size", type=int, help="global batch (paper recipe: 40)")
    p.add_argument("--lr", type=float, help="initial learning rate (paper recipe: 0.001)")
    p.add_argument(
        "--optimizer",
        choices=["sgd", "adamw"],
        help="sgd: SGD with momentum, the paper's; adamw: AdamW (torch's betas), the CPU "
        "recipe's for tiny models from random weights",
    )
    p.add_argument("--momentum", type=float, default=0.9, help="SGD momentum (0.9)")
    p.add_argument(
        "--dice-weight",
        type=float,
        help="add this times the soft Dice loss of the trail to the cross-entropy "
        "(paper recipe: 0, cross-entropy alone; cpu recipe: 1)",
    )
    p.add_argument("--weight-decay", type=float, help="weight decay (both recipes: 1e-4)")
    p.add_argument(
        "--schedule",
        choices=["poly", "constant"],
        help="lr schedule: poly, lr·(1 − step/steps)^0.9 (torch PolynomialLR; both recipes), "
        "or constant",
    )
    p.add_argument("--no-flip", action="store_true", help="no horizontal flips")
    p.add_argument(
        "--gain", type=_gain_arg, default=(0.8, 1.25), metavar="LO:HI", help="RGB gain range"
    )
    p.add_argument("--no-gain", action="store_true", help="no brightness augmentation")
    p.add_argument("--seed", type=int, default=0, help="init, order and augmentation seed")


def add_run_args(p: argparse.ArgumentParser) -> None:
    """Where and how ``tomd train`` runs: workers, device, precision, checkpoints."""
    p.add_argument("--workers", type=int, default=0, help="DataLoader workers (default 0)")
    p.add_argument("--device", help="cpu, cuda, cuda:1 (default: GPU if any)")
    p.add_argument(
        "--amp",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="mixed precision on CUDA: autocast to bfloat16 (float16 with loss scaling on GPUs "
        "without bfloat16); default on for CUDA; no effect on the CPU",
    )
    p.add_argument("--checkpoint-every", type=int, default=0, help="also checkpoint every N steps")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last.pt")
    p.add_argument("--limit", type=int, help="only the first N frames (smoke tests)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def apply_recipe(args: argparse.Namespace) -> None:
    """Fill the options ``--recipe`` sets and the command line left out (``--tiny``: either)."""
    recipe = RECIPES[args.recipe]
    for key, value in recipe.settings().items():
        if key == "tiny":
            args.tiny = args.tiny or bool(value)
        elif getattr(args, key) is None:
            setattr(args, key, value)
