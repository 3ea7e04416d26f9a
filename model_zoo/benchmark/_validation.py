"""What ``tomd train`` does beside the optimiser steps: validation, the best model, the curves.

Split from :mod:`model_zoo.benchmark.train`, which calls :class:`Watch` after every step.

* **Validation** (``TrainConfig.val_split``; every ``val_every`` steps, by default
  at every epoch end, and at the last step) scores the model with the metric of
  ``tomd evaluate`` (:mod:`.metrics`, through :mod:`.evaluate`'s frames and
  :func:`._result.build_result`): one confusion matrix pooled over every pixel at
  the stored mask resolution, logits upsampled bilinearly, overall and per
  illumination level; the same figures ``evaluate_model`` gives for the same
  weights, frames, input size and batch size. Model inputs are decoded at the
  training ``size`` (from the resized copy where training reads one). The loss is
  the mean cross-entropy per labelled pixel on the same upsampled logits.
* **The best model** (highest overall validation IoU; the first of equals) is
  written to ``OUT/model`` whenever a new best appears, so an interrupted run
  keeps it; the last model goes to ``OUT/model_last`` at the end. Without
  validation ``OUT/model`` is the last model. Each model folder holds
  ``training.json`` (:data:`TRAINING_FILE`): the step its weights come from, how
  they were chosen, and that step's validation.
* **Early stopping** (``patience``): the run stops once that many evaluations in
  a row brought no new best. The decision follows from the history, which is in
  the checkpoint: a resumed run stops (or goes on) exactly as the uninterrupted one.
* **Curves**: TensorBoard scalars ``train/loss``, ``train/lr``, ``val/loss`` and
  ``val/iou_<level>`` (``low``, ``medium``, ``high``, ``overall``) under
  ``OUT/tensorboard/``, and ``OUT/curves.png`` (:func:`.figures.training_curves`),
  redrawn at every validation.

Under ``torchrun`` rank 0 validates the unwrapped model while the other ranks wait
for its result (:func:`._distributed.broadcast_from_main`), so every rank holds
the same history and stops at the same step; only rank 0 writes files.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final, Protocol

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from tqdm import tqdm

import model_zoo
from model_zoo.errors import ModelError
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.illumination import ILLUMINATION_LEVELS

from ._distributed import DistEnv, broadcast_from_main
from ._errors import BenchmarkError, SubmissionError, TrainingError
from ._result import DatasetIdentity, FrameJSON, Result, build_result, dataset_identity
from ._trainconfig import AUTO_VAL_SPLIT, TrainConfig, TrainResult, ValEntry
from .evaluate import _collate, _EvalFrames, _frame_record, _open, _submission_of_model
from .metrics import IGNORE_INDEX, confusion, logits_to_classes

__all__ = [
    "CURVES_FILE",
    "TENSORBOARD_DIR",
    "TRAINING_FILE",
    "ValHistory",
    "Watch",
    "format_iou",
    "resolve_validation",
    "score",
]

#: In each saved model folder: the step of its weights, how they were chosen, its validation.
TRAINING_FILE: Final = "training.json"
#: The curves' picture in the run folder.
CURVES_FILE: Final = "curves.png"
#: TensorBoard's event files in the run folder.
TENSORBOARD_DIR: Final = "tensorboard"
#: Keys of a :class:`ValEntry`'s ``iou`` and ``frames``, in table order.
VAL_KEYS: Final = (*ILLUMINATION_LEVELS, "overall")
_TB_MISSING: Final = (
    "TensorBoard events skipped: tensorboard is not installed "
    "(pip install 'tomd-datasets[tensorboard]'; --no-tensorboard silences this line)"
)


def resolve_validation(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with ``val_split`` resolved: ``auto`` becomes ``validation`` or ``None``.

    Raises:
        TrainingError: the dataset config has no such split (or no such config),
            or ``patience`` is set while ``auto`` finds no validation split.
        RepositoryNotFoundError, FormatVersionError, RecordError: ``cfg.data``'s
            ``tomd_info.json`` cannot be read.
    """
    if cfg.val_split is None:
        return cfg
    info = DatasetInfo.read(cfg.data)
    if cfg.config not in info.configs:
        raise TrainingError(f"{cfg.data}: no config {cfg.config!r}; it has {sorted(info.configs)}")
    splits = sorted(info.configs[cfg.config].splits)
    if cfg.val_split == AUTO_VAL_SPLIT:
        found = "validation" if "validation" in splits else None
        if found is None and cfg.patience is not None:
            raise TrainingError(
                f"patience needs validation, but config {cfg.config!r} of {cfg.data} has no "
                f"validation split ({splits}); name one with --val-split"
            )
        return replace(cfg, val_split=found)
    if cfg.val_split not in splits:
        raise TrainingError(
            f"{cfg.data}: config {cfg.config!r} has no split {cfg.val_split!r} to validate on "
            f"(it has {splits}); --val-split none turns validation off"
        )
    return cfg


# -- the history ------------------------------------------------------------------------------


@dataclass
class ValHistory:
    """Every validation of a run, and the best so far (all in the checkpoint).

    Attributes:
        entries: the evaluations, in step order.
        best_step: the step of the highest overall IoU (``None`` before any IoU).
        best_iou: that IoU (a fraction).
    """

    entries: list[ValEntry] = field(default_factory=list)
    best_step: int | None = None
    best_iou: float | None = None

    def add(self, entry: ValEntry) -> bool:
        """Append ``entry``; whether its overall IoU beats the best (strictly)."""
        self.entries.append(entry)
        iou = entry["iou"]["overall"]
        if iou is None or (self.best_iou is not None and iou <= self.best_iou):
            return False
        self.best_step, self.best_iou = entry["step"], iou
        return True

    def stale(self) -> int:
        """Evaluations since the best one (all of them while none has had an IoU)."""
        if self.best_step is None:
            return len(self.entries)
        return sum(1 for e in self.entries if e["step"] > self.best_step)

    def payload(self) -> dict[str, Any]:
        """The checkpoint's (and ``train_log.json``'s) keys: validation, best_step, best_iou."""
        return {
            "validation": [dict(e) for e in self.entries],
            "best_step": self.best_step,
            "best_iou": self.best_iou,
        }

    @classmethod
    def from_payload(cls, payload: Mapping[str, Any]) -> ValHistory:
        """Inverse of :meth:`payload` (a checkpoint's)."""
        entries = [_entry_of_json(e) for e in payload.get("validation", [])]
        best = payload.get("best_iou")
        step = payload.get("best_step")
        return cls(
            entries, None if step is None else int(step), None if best is None else float(best)
        )


def _entry_of_json(e: Mapping[str, Any]) -> ValEntry:
    return ValEntry(
        step=int(e["step"]),
        loss=None if e["loss"] is None else float(e["loss"]),
        iou={k: None if v is None else float(v) for k, v in e["iou"].items()},
        frames={k: int(v) for k, v in e["frames"].items()},
    )


# -- scoring ----------------------------------------------------------------------------------


@dataclass
class ValSet:
    """The validation frames (rank 0), batched as ``tomd evaluate`` batches them."""

    frames: _EvalFrames
    loader: torch.utils.data.DataLoader[dict[str, Any]]
    identity: DatasetIdentity
    keys: tuple[str, ...]
    input_size: tuple[int, int] | None

    @classmethod
    def open(cls, cfg: TrainConfig, keys: Sequence[str], batch_size: int) -> ValSet:
        """``cfg.val_split`` (resolved, not ``None``); ``val_limit`` frames of it, evenly spread.

        Raises:
            TrainingError: the split is empty. DatasetError: it cannot be read.
        """
        split = str(cfg.val_split)
        try:
            identity = dataset_identity(cfg.data, cfg.config, split)
            frames = _open(
                cfg.data,
                cfg.config,
                split,
                keys,
                cfg.size,
                cfg.val_limit,
                cache_resized=cfg.uses_resized_copy(),
                spread=True,
            )
        except SubmissionError as err:
            raise TrainingError(f"validation split: {err}") from err
        loader = torch.utils.data.DataLoader(
            frames,
            batch_size=batch_size,
            collate_fn=_collate,
            num_workers=cfg.num_workers,
            persistent_workers=cfg.num_workers > 0,
        )
        return cls(frames, loader, identity, tuple(keys), cfg.size)


def _upsample(logits: Tensor, masks: Tensor) -> Tensor:
    """Logits at the masks' size, as :func:`.metrics.logits_to_classes` upsamples them."""
    hw = (int(masks.shape[-2]), int(masks.shape[-1]))
    if tuple(logits.shape[-2:]) == hw:
        return logits
    return F.interpolate(logits.float(), size=hw, mode="bilinear", align_corners=False)


def _pieces(logits: Tensor, masks: Any) -> list[tuple[Tensor, Tensor]]:
    """(upsampled logits, masks) of a batch: whole, or per frame where stored sizes differ."""
    if isinstance(masks, Tensor):
        return [(_upsample(logits, masks), masks)]
    return [(_upsample(logits[i : i + 1], m), m.unsqueeze(0)) for i, m in enumerate(masks)]


def score(model: nn.Module, data: ValSet, device: torch.device) -> tuple[Result, float | None]:
    """``model``'s result on ``data`` (``evaluate_model``'s, without speed) and its mean loss.

    The loss is the cross-entropy per labelled pixel (nats) of the logits
    upsampled to the stored mask size, ``None`` when no pixel is labelled.
    Leaves ``model`` in eval mode.

    Raises:
        BenchmarkError: a mask holds values other than 0, 1 and ``IGNORE_INDEX``.
    """
    model.eval()
    per_frame: list[FrameJSON] = []
    loss, pixels = 0.0, 0
    resolution = (0, 0)
    with torch.inference_mode():
        for batch in data.loader:
            logits = model({k: batch[k].to(device) for k in data.keys})
            i = 0
            for up, masks in _pieces(logits, batch["mask"]):
                target = masks.to(device).long()
                ce = F.cross_entropy(up, target, ignore_index=IGNORE_INDEX, reduction="sum")
                loss += float(ce)
                pixels += int((target != IGNORE_INDEX).sum())
                hw = (int(masks.shape[-2]), int(masks.shape[-1]))
                for pred, gt in zip(logits_to_classes(up, hw).cpu(), masks, strict=True):
                    per_frame.append(_frame_record(batch, i, confusion(pred, gt)))
                    resolution = (int(gt.shape[-1]), int(gt.shape[-2]))
                    i += 1
    submission = _submission_of_model(model, None, data.input_size)
    result = build_result(data.identity, submission, per_frame, resolution, None)
    return result, (loss / pixels if pixels else None)


def entry_of(step: int, result: Result, loss: float | None) -> ValEntry:
    """The history's record of one validation (per level; overall)."""
    by = result["by_illumination"]
    iou = {k: by[k]["iou"] if k in by else None for k in ILLUMINATION_LEVELS}
    frames = {k: by[k]["frames"] if k in by else 0 for k in ILLUMINATION_LEVELS}
    iou["overall"] = result["overall"]["iou"]
    frames["overall"] = result["overall"]["frames"]
    return ValEntry(step=step, loss=loss, iou=iou, frames=frames)


def format_iou(iou: Mapping[str, float | None]) -> str:
    """``low 45.1 / medium 60.2 / high - / overall 52.3`` (per cent; ``-``: undefined)."""

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}"

    return " / ".join(f"{k} {pct(iou.get(k))}" for k in VAL_KEYS)


# -- model folders ----------------------------------------------------------------------------


def _save_model(model: nn.Module, folder: Path, about: Mapping[str, Any]) -> None:
    """``save_pretrained`` into ``folder`` (replaced whole, written beside it first) and
    its ``training.json``."""
    tmp = folder.with_name(f".{folder.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    saver: Any = model
    saver.save_pretrained(tmp)
    (tmp / TRAINING_FILE).write_text(json.dumps(about, indent=1) + "\n", encoding="utf-8")
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(tmp, folder)


def _load_best(folder: Path, step: int, device: torch.device) -> Any:
    """The best model, loaded back from ``folder``, in eval mode on ``device``.

    Raises:
        TrainingError: the folder is missing or does not load.
    """
    if not (folder / "config.json").is_file():
        raise TrainingError(f"{folder}: the best model (step {step}) is missing")
    try:
        model = model_zoo.from_pretrained(str(folder))
    except ModelError as err:
        raise TrainingError(f"{folder}: the best model (step {step}) does not load: {err}") from err
    return model.to(device).eval()


def _selection(cfg: TrainConfig, step: int, how: str, entry: ValEntry | None) -> dict[str, Any]:
    """The content of a model folder's ``training.json``."""
    return {
        "step": step,
        "selected_by": how,
        "val_split": cfg.val_split,
        "val_limit": cfg.val_limit,
        "validation": None if entry is None else dict(entry),
    }


# -- the watcher ------------------------------------------------------------------------------


class Plan(Protocol):
    """What :class:`Watch` reads of a run's schedule (``train._Schedule``)."""

    @property
    def per_rank(self) -> int: ...
    @property
    def steps_per_epoch(self) -> int: ...
    @property
    def total(self) -> int: ...


class RunState(Protocol):
    """What :class:`Watch` reads of a run (``train._Run``)."""

    model: nn.Module
    step: int
    losses: list[float]
    lrs: list[float]
    history: ValHistory


class Watch:
    """Validation, the best model, TensorBoard and the curves of one run (see the module).

    Args:
        cfg: the run's settings (``val_split`` resolved).
        dist, device: where this process stands, where the model is.
        keys: the model's inputs.
        plan: the run's schedule: its last step, steps per epoch (the default
            validation interval), and frames per rank and step (also the
            validation batch).
        start: the step the run (re)starts from.

    Raises:
        TrainingError: the validation split is empty. DatasetError: unreadable.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        dist: DistEnv,
        device: torch.device,
        keys: Sequence[str],
        plan: Plan,
        *,
        start: int,
    ) -> None:
        self.cfg, self.dist, self.device, self.total = cfg, dist, device, plan.total
        self.every = cfg.val_every or plan.steps_per_epoch
        on = cfg.val_split is not None and dist.is_main
        self.data = ValSet.open(cfg, keys, plan.per_rank) if on else None
        self.writer = _tensorboard(cfg, dist, start)
        self.figures = True

    def stopped(self, history: ValHistory) -> bool:
        """Whether ``patience`` evaluations in a row have brought no new best."""
        patience = self.cfg.patience
        return patience is not None and bool(history.entries) and history.stale() >= patience

    def after_step(self, run: RunState) -> bool:
        """After optimiser step ``run.step``: scalars, a validation when due; whether to stop.

        Raises:
            BenchmarkError: a validation mask holds values the metric refuses.
        """
        if self.writer is not None:
            self.writer.add_scalar("train/loss", run.losses[-1], run.step)
            self.writer.add_scalar("train/lr", run.lrs[-1], run.step)
        due = run.step % self.every == 0 or run.step == self.total
        if self.cfg.val_split is None or not due:
            return False
        entry = None
        if self.data is not None:
            result, loss = score(run.model, self.data, self.device)
            entry = entry_of(run.step, result, loss)
        entry = broadcast_from_main(entry, self.dist)  # the other ranks wait here
        if entry is None:  # pragma: no cover - rank 0 always sends one
            raise TrainingError("validation: rank 0 sent no result")
        best = run.history.add(entry)
        if self.dist.is_main:
            self._report(run, entry, best)
        run.model.train()
        return self.stopped(run.history)

    def _report(self, run: RunState, entry: ValEntry, best: bool) -> None:
        """Rank 0: the best model, TensorBoard, the curves and a line on the console."""
        if best:
            about = _selection(self.cfg, run.step, "best overall validation IoU", entry)
            _save_model(run.model, self.cfg.out / "model", about)
        if self.writer is not None:
            if entry["loss"] is not None:
                self.writer.add_scalar("val/loss", entry["loss"], run.step)
            for k, v in entry["iou"].items():
                if v is not None:
                    self.writer.add_scalar(f"val/iou_{k}", v, run.step)
            self.writer.flush()
        self._curves(run)
        if self.cfg.progress:
            loss = "-" if entry["loss"] is None else f"{entry['loss']:.4f}"
            tqdm.write(
                f"validation at step {run.step}: loss {loss}, IoU % {format_iou(entry['iou'])}"
                + (" (best)" if best else "")
            )

    def _curves(self, run: RunState) -> None:
        if not self.figures:
            return
        from . import figures  # heavy: matplotlib, imported when the figure is drawn

        try:
            figures.training_curves(
                self.cfg.out / CURVES_FILE,
                run.losses,
                run.history.entries,
                best_step=run.history.best_step,
            )
        except BenchmarkError as err:  # no matplotlib: training goes on without the picture
            self.figures = False
            print(f"{CURVES_FILE} skipped: {err}", file=sys.stderr)

    def close(self) -> None:
        """Flush and close the TensorBoard events."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def finish(self, run: RunState, started: float) -> TrainResult:
        """The run's end: ``OUT/model`` (and ``OUT/model_last``), the curves, the result.

        Raises:
            TrainingError: the best model, written earlier, is missing or does not load.
        """
        self.close()
        run.model.eval()
        model: Any = run.model
        model_dir = last_dir = None
        h = run.history
        if self.dist.is_main:
            model_dir = self.cfg.out / "model"
            last = h.entries[-1] if h.entries and h.entries[-1]["step"] == run.step else None
            about = _selection(self.cfg, run.step, "last step", last)
            if h.best_step is None:  # no validation (or no IoU yet): the last model, as before
                _save_model(run.model, model_dir, about)
            else:
                last_dir = self.cfg.out / "model_last"
                _save_model(run.model, last_dir, about)
                model = _load_best(model_dir, h.best_step, self.device)
            self._curves(run)
        return TrainResult(
            model=model,
            losses=run.losses,
            steps=run.step,
            out=self.cfg.out,
            model_dir=model_dir,
            seconds=time.perf_counter() - started,
            best_step=h.best_step,
            best_iou=h.best_iou,
            validation=list(h.entries),
            stopped_early=run.step < self.total,
            last_dir=last_dir,
        )


def log_fields(history: ValHistory, stopped_early: bool) -> dict[str, Any]:
    """``train_log.json``'s validation keys: validation, best_step, best_iou, stopped_early."""
    return {**history.payload(), "stopped_early": stopped_early}


def _tensorboard(cfg: TrainConfig, dist: DistEnv, start: int) -> Any:
    """A ``SummaryWriter`` on ``OUT/tensorboard`` (rank 0), or ``None``."""
    if not (cfg.tensorboard and dist.is_main):
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter  # heavy: tensorboard, protobuf
    except ImportError:
        print(_TB_MISSING, file=sys.stderr)
        return None
    # events past ``start`` that an interrupted run (or an earlier run) left are hidden
    return SummaryWriter(log_dir=str(cfg.out / TENSORBOARD_DIR), purge_step=start + 1)
