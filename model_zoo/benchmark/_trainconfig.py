"""The settings of a training run (:class:`TrainConfig`) and what it returns (:class:`TrainResult`).

Split from :mod:`model_zoo.benchmark.train`, which re-exports both.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final, Literal, TypedDict

import model_zoo

from ._errors import TrainingError

__all__ = ["AUTO_VAL_SPLIT", "TrainConfig", "TrainResult", "ValEntry"]

#: ``TrainConfig.val_split``'s default: ``validation`` where the dataset config has it, else none.
AUTO_VAL_SPLIT: Final = "auto"


@dataclass(frozen=True)
class TrainConfig:
    """One training run; every field is a ``tomd train`` option.

    Attributes:
        model: registry name (``model_zoo.list_models()``).
        data: converted repository: local folder or Hub id ``ORG/NAME``.
        out: run folder (checkpoints, final model, log).
        config: dataset config (``annotated`` by default).
        split: split to train on.
        size: ``(width, height)`` of the training tensors; ``None`` keeps the
            stored size (the paper trains at full resolution).
        cache_resized: read the frames from a copy of the split stored at
            ``size`` (``tomd_datasets.dataset.resized_copy``: ``Dataset.map``,
            made once, cached by ``datasets``' fingerprint, reused by later runs)
            instead of decoding and resizing full-size frames at every epoch; the
            tensors are the same. ``None``: on whenever ``size`` is set and
            ``limit`` is not (a smoke test on a few frames would copy the split).
        crop: ``(width, height)`` of a random crop taken from each (resized)
            training frame, as semantic-segmentation recipes train on crops and
            score whole frames; ``None``: whole frames.
        crop_max_ratio: redraw a crop (up to 10 draws) while one class covers
            more than this fraction of it, as mmsegmentation's ``RandomCrop``
            (``cat_max_ratio=0.75``) does: the trail is a small part of a
            frame, and crops of grass and sky alone teach a model to say "no
            trail" everywhere. ``None``: any crop.
        tiny: build the model with its spec's ``tiny_kwargs`` (small backbone and
            widths; CPU demos and tests).
        model_kwargs: further keyword overrides of the model class.
        epochs: passes over the split (ignored when ``max_steps`` is set).
        max_steps: stop after this many optimiser steps in total.
        batch_size: global batch size (paper: 40), split evenly over ranks.
        lr: initial learning rate (paper: 0.001).
        optimizer: ``sgd`` (the paper's SGD with momentum) or ``adamw`` (AdamW with
            torch's default betas; ``momentum`` is then unused): see :mod:`._optim`.
        momentum: SGD momentum (paper: SGDM; 0.9).
        dice_weight: add this times the soft Dice loss of the trail to the
            cross-entropy (:func:`._optim.segmentation_loss`; 0: cross-entropy alone,
            the paper's).
        weight_decay: L2 weight decay (not stated in the paper; DMNet's 1e-4).
        schedule: ``poly`` (``lr·(1 − t/T)^poly_power`` over the run's T steps,
            ``torch.optim.lr_scheduler.PolynomialLR``) or ``constant``.
        poly_power: exponent of the poly schedule.
        pretrained_backbone: start the backbone from ImageNet weights
            (``timm/resnet50.tv_in1k`` for the paper's ResNet-50, fetched through
            the Hub and cached). ``None``: on for full-size models that have such
            a backbone (DMF), off for ``tiny`` variants and for OFF-Net.
        backbone_weights: the ImageNet weights from this local file instead
            (safetensors or a torch state dict of the plain timm model); implies
            ``pretrained_backbone``.
        amp: mixed precision on CUDA (bfloat16, or float16 + GradScaler);
            ``None``: on for CUDA. Always off on the CPU.
        hflip: flip image, depth, rgD and mask together with probability 0.5
            (and mirror the principal point of K).
        gain: RGB brightness gain drawn uniformly from this range (rgD's
            chromaticity is recomputed from the changed RGB; depth unchanged);
            ``None`` turns it off.
        seed: seed of weight init, data order and augmentation.
        num_workers: DataLoader worker processes.
        device: ``cpu``, ``cuda``, ``cuda:1``...; default: the GPU of this rank if
            there is one, else the CPU.
        checkpoint_every: also checkpoint every N steps (0: at each epoch end only).
        resume: continue from ``OUT/checkpoints/last.pt``.
        limit: use only the first N frames of the split (smoke tests).
        progress: show a progress bar with the loss (rank 0), and a line per validation.
        val_split: split scored while training (:mod:`._validation`: the metric of
            ``tomd evaluate``); ``"auto"`` (:data:`AUTO_VAL_SPLIT`): ``validation``
            where the dataset config has such a split, else none; ``None``: no
            validation (``OUT/model`` is then the last model).
        val_every: validate every N optimiser steps (and at the last step);
            ``None``: at the end of every epoch.
        val_limit: score only N frames of ``val_split``, evenly spaced over it (every
            ``len/N``-th row from the first; rows are in sequence and time order, so
            the first N would be one sequence's): speed, smoke tests.
        patience: stop after this many evaluations in a row that do not beat the
            best validation IoU (overall); ``None``: never stop early.
        tensorboard: write TensorBoard events to ``OUT/tensorboard/`` (rank 0;
            skipped, with one line saying so, when ``tensorboard`` is not installed).
    """

    model: str
    data: str
    out: Path
    config: str = "annotated"
    split: str = "train"
    size: tuple[int, int] | None = None
    cache_resized: bool | None = None
    crop: tuple[int, int] | None = None
    crop_max_ratio: float | None = 0.75
    tiny: bool = False
    model_kwargs: Mapping[str, Any] = field(default_factory=dict)
    epochs: int = 50
    max_steps: int | None = None
    batch_size: int = 40
    lr: float = 0.001
    optimizer: Literal["sgd", "adamw"] = "sgd"
    momentum: float = 0.9
    dice_weight: float = 0.0
    weight_decay: float = 1e-4
    schedule: Literal["poly", "constant"] = "poly"
    poly_power: float = 0.9
    pretrained_backbone: bool | None = None
    backbone_weights: Path | None = None
    amp: bool | None = None
    hflip: bool = True
    gain: tuple[float, float] | None = (0.8, 1.25)
    seed: int = 0
    num_workers: int = 0
    device: str | None = None
    checkpoint_every: int = 0
    resume: bool = False
    limit: int | None = None
    progress: bool = True
    val_split: str | None = AUTO_VAL_SPLIT
    val_every: int | None = None
    val_limit: int | None = None
    patience: int | None = None
    tensorboard: bool = True

    def validated(self) -> TrainConfig:
        """``self`` if every setting makes sense.

        Raises:
            TrainingError: naming the first bad setting.
        """
        model_zoo.get_model_spec(self.model)
        checks = [
            (self.batch_size >= 1, f"batch size must be at least 1, got {self.batch_size}"),
            (self.epochs >= 1, f"epochs must be at least 1, got {self.epochs}"),
            (
                self.max_steps is None or self.max_steps >= 1,
                f"max steps must be at least 1, got {self.max_steps}",
            ),
            (self.lr > 0 and math.isfinite(self.lr), f"lr must be positive, got {self.lr}"),
            (0 <= self.momentum < 1, f"momentum must be in [0, 1), got {self.momentum}"),
            (self.weight_decay >= 0, f"weight decay must be >= 0, got {self.weight_decay}"),
            (self.schedule in ("poly", "constant"), f"unknown schedule {self.schedule!r}"),
            (self.optimizer in ("sgd", "adamw"), f"unknown optimizer {self.optimizer!r}"),
            (
                self.dice_weight >= 0 and math.isfinite(self.dice_weight),
                f"dice weight must be >= 0, got {self.dice_weight}",
            ),
            (self.num_workers >= 0, "num_workers must be >= 0"),
            (self.checkpoint_every >= 0, "checkpoint_every must be >= 0"),
            (self.limit is None or self.limit >= 1, "limit must be at least 1"),
            (
                self.size is None or (len(self.size) == 2 and min(self.size) > 0),
                f"size must be positive (width, height), got {self.size}",
            ),
            (
                not self.cache_resized or self.size is not None,
                "a resized copy needs a training size (--size WxH)",
            ),
            (
                self.crop is None or (len(self.crop) == 2 and min(self.crop) > 0),
                f"crop must be positive (width, height), got {self.crop}",
            ),
            (
                self.crop is None
                or self.size is None
                or (self.crop[0] <= self.size[0] and self.crop[1] <= self.size[1]),
                f"crop {self.crop} is larger than the training size {self.size}",
            ),
            (
                self.crop_max_ratio is None or 0.5 <= self.crop_max_ratio <= 1.0,
                f"crop_max_ratio must be within 0.5-1, got {self.crop_max_ratio}",
            ),
            (
                self.gain is None or 0 < self.gain[0] <= self.gain[1],
                f"gain must be a range 0 < low <= high, got {self.gain}",
            ),
            (self.poly_power >= 0, f"poly power must be >= 0, got {self.poly_power}"),
            (
                self.backbone_weights is None or self.pretrained_backbone is not False,
                "backbone weights given but the pretrained backbone is switched off",
            ),
            *self._validation_checks(),
        ]
        for ok, why in checks:
            if not ok:
                raise TrainingError(why)
        return self

    def _validation_checks(self) -> list[tuple[bool, str]]:
        return [
            (self.val_split != "", "val split must name a split (or be none)"),
            (
                self.val_every is None or self.val_every >= 1,
                f"val every must be at least 1 optimiser step, got {self.val_every}",
            ),
            (
                self.val_limit is None or self.val_limit >= 1,
                f"val limit must be at least 1 frame, got {self.val_limit}",
            ),
            (
                self.patience is None or self.patience >= 1,
                f"patience must be at least 1 evaluation, got {self.patience}",
            ),
            (
                self.patience is None or self.val_split is not None,
                "patience needs validation, but the validation split is off (--val-split none)",
            ),
        ]

    def to_json(self) -> dict[str, Any]:
        """JSON-able form (the log and the checkpoint record it)."""
        out = asdict(self)
        out["out"] = str(self.out)
        out["size"] = None if self.size is None else list(self.size)
        out["crop"] = None if self.crop is None else list(self.crop)
        out["gain"] = None if self.gain is None else list(self.gain)
        out["model_kwargs"] = dict(self.model_kwargs)
        out["backbone_weights"] = (
            None if self.backbone_weights is None else str(self.backbone_weights)
        )
        return out

    def uses_resized_copy(self) -> bool:
        """Whether frames come from a copy stored at ``size`` (resolves ``None``, see above)."""
        if self.cache_resized is not None:
            return self.cache_resized and self.size is not None
        return self.size is not None and self.limit is None

    def wants_pretrained_backbone(self) -> bool:
        """Whether the backbone starts from ImageNet weights (resolves ``None``, see above)."""
        if self.backbone_weights is not None:
            return True
        if self.pretrained_backbone is not None:
            return self.pretrained_backbone
        return not self.tiny and model_zoo.get_model_spec(self.model).family == "dmf"


class ValEntry(TypedDict):
    """One validation of a run (``train_log.json``'s ``validation`` list).

    ``loss``: mean cross-entropy per labelled pixel at the stored mask resolution
    (nats; ``None`` when no pixel is labelled). ``iou``: pooled IoU of the
    traversable class (a fraction) per illumination level and ``overall``,
    ``None`` where undefined or where a level has no frames. ``frames``: frames
    scored per level and ``overall``.
    """

    step: int
    loss: float | None
    iou: dict[str, float | None]
    frames: dict[str, int]


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        model: the model (unwrapped from DDP), in eval mode, on its device: the
            best one by validation IoU, loaded back from ``OUT/model``, when
            validation ran on rank 0; otherwise (no validation, or ranks other
            than 0) the last one.
        losses: training loss of every step run so far (a resumed run includes
            the steps before the checkpoint), mean over ranks.
        steps: optimiser steps done in total.
        out: the run folder; ``model_dir`` holds ``save_pretrained`` output
            (``None`` on ranks other than 0): the best model with validation,
            else the last one.
        seconds: wall time of this invocation.
        best_step: the step ``model_dir``'s weights come from with validation
            (``None`` without, or while no evaluation had an IoU).
        best_iou: their overall validation IoU (a fraction).
        validation: every evaluation of the run, in step order (a resumed run's
            include those before the checkpoint).
        stopped_early: ``patience`` ended the run before its last step.
        last_dir: ``OUT/model_last``, the last model, when validation chose
            ``model_dir`` (``None`` otherwise).
    """

    model: Any
    losses: list[float]
    steps: int
    out: Path
    model_dir: Path | None
    seconds: float
    best_step: int | None = None
    best_iou: float | None = None
    validation: list[ValEntry] = field(default_factory=list)
    stopped_early: bool = False
    last_dir: Path | None = None
