"""``OUT/checkpoints/last.pt``: written atomically, checked against the run that resumes it.

Split from :mod:`model_zoo.benchmark.train`, which re-exports :data:`CHECKPOINT_VERSION`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from ._errors import CheckpointError
from ._trainconfig import TrainConfig

__all__ = [
    "CHECKPOINT_VERSION",
    "check_schedule",
    "checkpoint_path",
    "load_checkpoint",
    "save_checkpoint",
]

#: Bumped when the content of ``last.pt`` changes meaning (2: scheduler, scaler, backbone init;
#: 3: the validation history, best step and best IoU).
CHECKPOINT_VERSION = 3

#: Settings that must match between a checkpoint and the run resuming it.
_RESUME_KEYS = (
    "model",
    "data",
    "config",
    "split",
    "size",
    "tiny",
    "model_kwargs",
    "batch_size",
    "seed",
    "lr",
    "optimizer",
    "dice_weight",
    "momentum",
    "weight_decay",
    "schedule",
    "poly_power",
    "pretrained_backbone",
    "backbone_weights",
    # the best IoU so far compares across evaluations of the same frames only
    "val_split",
    "val_limit",
)


def checkpoint_path(out: Path) -> Path:
    return out / "checkpoints" / "last.pt"


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)  # a crash mid-write never leaves a half checkpoint


def check_schedule(scheduler: torch.optim.lr_scheduler.LRScheduler, total: int, path: Path) -> None:
    """A poly schedule resumed must end where the checkpointed run's ends."""
    ends = getattr(scheduler, "total_iters", total)
    if isinstance(scheduler, torch.optim.lr_scheduler.PolynomialLR) and ends != total:
        raise CheckpointError(
            f"{path}: its poly schedule ends at step {ends}, this run at step {total}; "
            "resume with the same --epochs/--max-steps"
        )


def load_checkpoint(path: Path, cfg: TrainConfig) -> dict[str, Any]:
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint to resume from")
    try:
        payload: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a bad file
        raise CheckpointError(f"{path}: unreadable checkpoint ({err})") from err
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {payload.get('version')!r}, "
            f"this release writes {CHECKPOINT_VERSION}; start the run afresh (without --resume) "
            "or resume it with the release that wrote it"
        )
    saved = payload.get("config", {})
    mine = cfg.to_json()
    diff = [k for k in _RESUME_KEYS if saved.get(k) != mine.get(k)]
    if diff:
        detail = ", ".join(f"{k}: {saved.get(k)!r} vs {mine.get(k)!r}" for k in diff)
        raise CheckpointError(f"{path}: checkpoint is from another run ({detail})")
    return payload
