"""Training any registered model on a converted TOMD repository (``tomd train``).

The paper's recipe is the default (section V-A): SGD with momentum, learning rate
0.001, momentum 0.9, batch size 40; cross-entropy over the two classes (pixels
marked ``IGNORE_INDEX`` left out); the DRN-A-50 backbone starts from torchvision's
ImageNet weights (``timm/resnet50.tv_in1k``, through the Hub, or a local file).
What the paper does not state is a documented default here: a poly schedule
``lr·(1 − step/steps)^0.9`` (``torch.optim.lr_scheduler.PolynomialLR``), weight
decay 1e-4 (DMNet's), 50 epochs, horizontal flips and a brightness gain. On CUDA
the forward pass runs under autocast (bfloat16, or float16 with a GradScaler
where the GPU has no bfloat16); on the CPU nothing changes.

Layout of a run folder ``OUT``::

    OUT/checkpoints/last.pt     model, optimiser, lr scheduler, grad scaler, step
                                (written atomically, rank 0)
    OUT/model/                  config.json + model.safetensors (save_pretrained) + training.json:
                                the best model by validation IoU (written at each new
                                best), else the last one, at the end
    OUT/model_last/             the last model, at the end (with validation)
    OUT/train_log.json          settings, backbone initialisation, precision, per-step
                                loss and learning rate, validations, best step, wall time
    OUT/curves.png, OUT/tensorboard/   the curves (see model_zoo.benchmark._validation)

Resuming (``resume=True``) reloads ``last.pt`` and continues at the next step with
the same data order and augmentation: both are a function of (seed, epoch, frame),
not of a random state carried along, and the scheduler's state comes back with the
optimiser's, so an interrupted run resumed equals an uninterrupted one (up to
floating-point reduction order on GPUs). The backbone is not fetched again: its
weights are in the checkpoint.

Several GPUs: start the same command under ``torchrun --nproc_per_node N``. The
``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` variables it sets switch on
DistributedDataParallel (NCCL on GPUs, gloo on CPU) and a ``DistributedSampler``;
``batch_size`` stays the *global* batch (each rank takes ``batch_size / N``), only
rank 0 writes files or shows progress.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
import torch.distributed as tdist
from torch import Tensor, nn
from tqdm import tqdm

import model_zoo
from tomd_datasets.dataset.loading import collate, load

from ._augment import augment_sample
from ._checkpoint import (
    CHECKPOINT_VERSION,
    check_schedule,
    checkpoint_path,
    load_checkpoint,
    save_checkpoint,
)
from ._distributed import DistEnv, barrier, init_process_group, mean_over_ranks
from ._errors import CheckpointError, TrainingError
from ._optim import build_optimizer, build_scheduler, segmentation_loss
from ._trainconfig import TrainConfig, TrainResult
from ._validation import ValHistory, Watch, log_fields, resolve_validation

__all__ = [
    "CHECKPOINT_VERSION",
    "AmpPolicy",
    "DistEnv",
    "TrainConfig",
    "TrainResult",
    "amp_policy",
    "augment_sample",
    "build_model",
    "train",
]


# -- device ---------------------------------------------------------------------------------


def _device(cfg: TrainConfig, dist: DistEnv) -> torch.device:
    if cfg.device:
        return torch.device(cfg.device)
    if torch.cuda.is_available():
        return torch.device("cuda", dist.local_rank % torch.cuda.device_count())
    return torch.device("cpu")


# -- data -----------------------------------------------------------------------------------


class _Frames(torch.utils.data.Dataset[dict[str, Tensor]]):
    """Decoded frames; indexed by ``(row, augmentation seed)`` (seed < 0: no augmentation)."""

    def __init__(self, ds: Any, keys: Sequence[str], cfg: TrainConfig) -> None:
        self.ds = ds
        self.keys = tuple(keys)
        self.hflip = cfg.hflip
        self.gain = cfg.gain
        self.crop = cfg.crop
        self.crop_max_ratio = cfg.crop_max_ratio

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, item: tuple[int, int]) -> dict[str, Tensor]:  # type: ignore[override]
        index, seed = item
        row = self.ds[int(index)]
        sample = {k: row[k] for k in (*self.keys, "mask")}
        if seed >= 0 and (self.hflip or self.gain is not None or self.crop is not None):
            g = torch.Generator().manual_seed(seed)
            sample = augment_sample(
                sample,
                g,
                hflip=self.hflip,
                gain=self.gain,
                crop=self.crop,
                crop_max_ratio=self.crop_max_ratio,
            )
        return sample


def _sample_seed(seed: int, epoch: int, index: int) -> int:
    return (seed * 1_000_003 + epoch * 7_919 + index * 104_729 + 1) % (2**62)


def _open_split(cfg: TrainConfig, keys: Sequence[str], dist: DistEnv) -> Any:
    modalities = tuple(k for k in keys if k != "mask")
    copy = cfg.uses_resized_copy()
    # the resized copy is written once, by rank 0; the other ranks then load it from cache
    sync = copy and dist.distributed
    if sync and not dist.is_main:
        barrier()
    ds = load(
        cfg.data,
        cfg.config,
        split=cfg.split,
        size=cfg.size,
        modalities=modalities,
        cache_resized=copy,
        # an eighth of int64's bytes through workers and pinned memory; widened on the device
        mask_dtype="int8",
    )
    if sync and dist.is_main:
        barrier()
    if cfg.limit is not None and cfg.limit < len(ds):
        ds = ds.select(range(cfg.limit))
    if len(ds) == 0:
        raise TrainingError(f"{cfg.data}: split {cfg.split!r} of {cfg.config!r} is empty")
    return ds


# -- model, schedule, precision --------------------------------------------------------------


def build_model(cfg: TrainConfig) -> Any:
    """The model a run starts from: registry entry, tiny/overrides, backbone initialisation.

    Weights are seeded with ``cfg.seed``; the backbone then gets the ImageNet
    weights when :meth:`TrainConfig.wants_pretrained_backbone` says so (from
    ``cfg.backbone_weights``, else the Hub). The model's ``backbone_init``
    records which.

    Raises:
        TrainingError: ImageNet weights asked for a model without such a backbone.
        ModelError: the model cannot be built; BackboneWeightsNotFoundError /
            BackboneWeightsError: the weights are unavailable or do not fit.
    """
    spec = model_zoo.get_model_spec(cfg.model)
    torch.manual_seed(cfg.seed)
    kwargs = {**(spec.tiny_kwargs if cfg.tiny else {}), **cfg.model_kwargs}
    model = model_zoo.create_model(cfg.model, **kwargs)
    if cfg.wants_pretrained_backbone():
        load = getattr(model, "load_backbone_weights", None)
        if load is None:
            raise TrainingError(f"{cfg.model} has no backbone with ImageNet weights to load")
        load(cfg.backbone_weights)
    return model


@dataclass(frozen=True)
class AmpPolicy:
    """How the forward pass runs: full precision, or autocast to ``dtype``.

    Attributes:
        enabled: autocast on.
        dtype: the autocast dtype (``None`` when off).
        scaler: scale the loss (GradScaler): float16's range needs it, bfloat16's does not.
    """

    enabled: bool
    dtype: torch.dtype | None
    scaler: bool


def amp_policy(
    device: torch.device, amp: bool | None, *, bf16_supported: bool | None = None
) -> AmpPolicy:
    """The precision for ``device``: autocast on CUDA unless ``amp`` is False, never on the CPU.

    CPU autocast (bfloat16) would change the CPU results and rarely speeds up
    convolutions there, so ``amp`` is ignored on the CPU.

    Args:
        device: where the model runs.
        amp: the ``--amp`` setting (``None``: on for CUDA).
        bf16_supported: whether the GPU has bfloat16 (default: ask torch.cuda).
    """
    if device.type != "cuda" or amp is False:
        return AmpPolicy(enabled=False, dtype=None, scaler=False)
    if bf16_supported is None:
        bf16_supported = bool(torch.cuda.is_bf16_supported())
    if bf16_supported:
        return AmpPolicy(enabled=True, dtype=torch.bfloat16, scaler=False)
    return AmpPolicy(enabled=True, dtype=torch.float16, scaler=True)


def _autocast(policy: AmpPolicy, device: torch.device) -> contextlib.AbstractContextManager[Any]:
    if not policy.enabled:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=policy.dtype)


# -- the loop ---------------------------------------------------------------------------------


def _epoch_batches(
    sampler: Any, epoch: int, per_rank: int, steps_per_epoch: int, seed: int
) -> list[list[tuple[int, int]]]:
    sampler.set_epoch(epoch)
    order = [int(i) for i in sampler]
    return [
        [(i, _sample_seed(seed, epoch, i)) for i in order[b * per_rank : (b + 1) * per_rank]]
        for b in range(steps_per_epoch)
    ]


def _batches(
    sampler: Any, start: int, total: int, per_rank: int, steps_per_epoch: int, seed: int
) -> Iterator[list[tuple[int, int]]]:
    step = start
    while step < total:
        epoch, within = divmod(step, steps_per_epoch)
        batches = _epoch_batches(sampler, epoch, per_rank, steps_per_epoch, seed)
        for batch in batches[within:]:
            if step >= total:
                return
            yield batch
            step += 1


def train(
    cfg: TrainConfig,
    *,
    on_step: Callable[[int, float], None] | None = None,
) -> TrainResult:
    """Train ``cfg.model`` on ``cfg.split`` (see the module docstring).

    Args:
        cfg: the run's settings.
        on_step: called as ``on_step(step, loss)`` after every optimiser step
            (tests interrupt a run from here).

    Returns:
        A :class:`TrainResult`.

    Raises:
        TrainingError: bad settings, an empty split, a batch larger than the split.
        CheckpointError: ``resume`` without a checkpoint, or one from another run.
        ModelError: the model cannot be built; DatasetError: the data cannot be read.
    """
    cfg = resolve_validation(cfg.validated())
    started = time.perf_counter()
    dist = DistEnv.from_env()
    device = _device(cfg, dist)
    created_group = init_process_group(dist, device)
    try:
        return _train(cfg, dist, device, on_step, started)
    finally:
        if created_group:
            tdist.destroy_process_group()


@dataclass(frozen=True)
class _Schedule:
    """How the run's steps are laid out: frames per rank and step, steps per epoch, in total."""

    per_rank: int
    steps_per_epoch: int
    total: int


@dataclass
class _Run:
    """What a checkpoint holds: the model, its optimiser, schedule and scaler, the history."""

    model: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    scaler: torch.amp.GradScaler
    step: int = 0
    losses: list[float] = field(default_factory=list)
    lrs: list[float] = field(default_factory=list)
    history: ValHistory = field(default_factory=ValHistory)

    def payload(self, cfg: TrainConfig) -> dict[str, Any]:
        """The content of ``last.pt`` (see :data:`CHECKPOINT_VERSION`)."""
        return {
            "version": CHECKPOINT_VERSION,
            "config": cfg.to_json(),
            "step": self.step,
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            "backbone_init": getattr(self.model, "backbone_init", None),
            "losses": self.losses,
            "lrs": self.lrs,
            **self.history.payload(),
        }

    def restore(self, payload: dict[str, Any], total: int, path: Path) -> None:
        """Continue from a checkpoint's ``payload`` (read from ``path``).

        Raises:
            CheckpointError: its schedule ends elsewhere, or it is past ``total`` steps.
        """
        self.model.load_state_dict(payload["model"])
        self.optimizer.load_state_dict(payload["optimizer"])
        self.scheduler.load_state_dict(payload["scheduler"])
        check_schedule(self.scheduler, total, path)
        if payload["scaler"]:  # empty when the checkpointed run did not scale
            self.scaler.load_state_dict(payload["scaler"])
        if hasattr(self.model, "backbone_init"):
            self.model.backbone_init = payload["backbone_init"]
        self.step = int(payload["step"])
        self.losses = [float(x) for x in payload["losses"]]
        self.lrs = [float(x) for x in payload["lrs"]]
        self.history = ValHistory.from_payload(payload)
        if self.step > total:
            raise CheckpointError(
                f"{path}: checkpoint is at step {self.step}, past the {total} asked"
            )


def _sampler(
    frames: int, cfg: TrainConfig, dist: DistEnv
) -> torch.utils.data.DistributedSampler[int]:
    return torch.utils.data.DistributedSampler(
        range(frames),  # type: ignore[arg-type]
        num_replicas=dist.world_size,
        rank=dist.rank,
        shuffle=True,
        seed=cfg.seed,
        drop_last=True,
    )


def _per_rank(cfg: TrainConfig, dist: DistEnv) -> int:
    """Frames of a batch on each rank.

    Raises:
        TrainingError: the batch does not split evenly over the ranks.
    """
    if cfg.batch_size % dist.world_size:
        raise TrainingError(
            f"batch size {cfg.batch_size} does not split over {dist.world_size} processes"
        )
    return cfg.batch_size // dist.world_size


def _schedule(cfg: TrainConfig, per_rank: int, frames: int, sampled: int) -> _Schedule:
    """Steps of the run; ``sampled``: the frames the sampler gives one rank in an epoch.

    Raises:
        TrainingError: the split has fewer frames than a batch.
    """
    if frames < cfg.batch_size:
        raise TrainingError(
            f"split {cfg.split!r} has {frames} frames, fewer than the batch size {cfg.batch_size}"
        )
    # drop the last, smaller batch: a batch of one breaks BatchNorm on 1x1 maps
    steps_per_epoch = sampled // per_rank
    total = cfg.max_steps if cfg.max_steps is not None else cfg.epochs * steps_per_epoch
    return _Schedule(per_rank, steps_per_epoch, total)


def _step(
    net: nn.Module,
    batch: dict[str, Tensor],
    run: _Run,
    precision: AmpPolicy,
    device: torch.device,
    cfg: TrainConfig,
    dist: DistEnv,
) -> float:
    """One optimiser step on ``batch``; the loss, averaged over ranks.

    Raises:
        TrainingError: the loss is not finite.
    """
    lr = float(run.optimizer.param_groups[0]["lr"])
    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    mask = batch.pop("mask").long()  # cross_entropy's targets are int64
    # dropout draws depend on (seed, step, rank) only: a resumed run repeats them
    torch.manual_seed(_sample_seed(cfg.seed + 7 * dist.rank, run.step, 2**20))
    with _autocast(precision, device):
        logits = net(batch)
        loss = segmentation_loss(logits, mask, cfg.dice_weight)
    run.optimizer.zero_grad(set_to_none=True)
    # a disabled scaler (CPU, bfloat16) passes the loss and the step through unchanged
    run.scaler.scale(loss).backward()  # type: ignore[no-untyped-call]
    run.scaler.step(run.optimizer)
    run.scaler.update()
    run.scheduler.step()
    loss_value = float(mean_over_ranks(loss.detach(), dist))
    if not math.isfinite(loss_value):
        raise TrainingError(f"loss became {loss_value} at step {run.step + 1} (lr {lr:g})")
    run.losses.append(loss_value)
    run.lrs.append(lr)
    run.step += 1
    return loss_value


def _loop(
    net: nn.Module,
    loader: Iterable[dict[str, Tensor]],
    run: _Run,
    plan: _Schedule,
    precision: AmpPolicy,
    device: torch.device,
    cfg: TrainConfig,
    dist: DistEnv,
    on_step: Callable[[int, float], None] | None,
    watch: Watch,
) -> None:
    """Train on every batch of ``loader``, checkpointing at epoch ends (and as asked)."""
    if watch.stopped(run.history):  # resumed after patience had stopped it
        return
    bar = tqdm(
        total=plan.total,
        initial=run.step,
        desc=f"train {cfg.model}",
        unit="step",
        disable=not (cfg.progress and dist.is_main) or None,
        dynamic_ncols=True,
    )
    net.train()
    try:
        for batch in loader:
            loss_value = _step(net, batch, run, precision, device, cfg, dist)
            bar.update(1)
            bar.set_postfix(loss=f"{loss_value:.4f}", lr=f"{run.lrs[-1]:.2g}")
            stop = watch.after_step(run)  # validation first: the checkpoint then holds it
            every = cfg.checkpoint_every and run.step % cfg.checkpoint_every == 0
            if every or run.step % plan.steps_per_epoch == 0:
                _checkpoint(run, cfg, dist)
            if on_step is not None:
                on_step(run.step, loss_value)
            if stop:
                break
    finally:
        bar.close()
        watch.close()


def _checkpoint(run: _Run, cfg: TrainConfig, dist: DistEnv) -> None:
    if dist.is_main:
        save_checkpoint(checkpoint_path(cfg.out), run.payload(cfg))


def _write_log(
    run: _Run,
    cfg: TrainConfig,
    dist: DistEnv,
    device: torch.device,
    precision: AmpPolicy,
    plan: _Schedule,
    frames: int,
    started: float,
) -> None:
    """``OUT/train_log.json``: the settings, the backbone's start, precision, the history."""
    log = {
        "config": cfg.to_json(),
        "world_size": dist.world_size,
        "device": str(device),
        "resized_copy": cfg.uses_resized_copy(),
        "backbone_init": getattr(run.model, "backbone_init", None),
        "amp": None if precision.dtype is None else str(precision.dtype).removeprefix("torch."),
        "steps": run.step,
        "steps_per_epoch": plan.steps_per_epoch,
        "frames": frames,
        "losses": run.losses,
        "lrs": run.lrs,
        **log_fields(run.history, run.step < plan.total),
        "seconds": time.perf_counter() - started,
    }
    (cfg.out / "train_log.json").write_text(json.dumps(log, indent=1), encoding="utf-8")


def _train(
    cfg: TrainConfig,
    dist: DistEnv,
    device: torch.device,
    on_step: Callable[[int, float], None] | None,
    started: float,
) -> TrainResult:
    spec = model_zoo.get_model_spec(cfg.model)
    per_rank = _per_rank(cfg, dist)
    # Built before the data is read, so that a missing ImageNet weight fails at
    # once; a resumed run takes every weight from its checkpoint instead.
    fresh = replace(cfg, pretrained_backbone=False, backbone_weights=None) if cfg.resume else cfg
    model: nn.Module = build_model(fresh).to(device)
    frames = _Frames(_open_split(cfg, spec.inputs, dist), spec.inputs, cfg)
    sampler = _sampler(len(frames), cfg, dist)
    plan = _schedule(cfg, per_rank, len(frames), len(sampler))
    optimizer = build_optimizer(model, cfg)
    precision = amp_policy(device, cfg.amp)
    run = _Run(
        model,
        optimizer,
        build_scheduler(optimizer, cfg, plan.total),
        torch.amp.GradScaler(device.type, enabled=precision.scaler),
    )
    if cfg.resume:
        ckpt = checkpoint_path(cfg.out)
        run.restore(load_checkpoint(ckpt, cfg), plan.total, ckpt)
    net: nn.Module = model
    if dist.distributed:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    batches = _batches(sampler, run.step, plan.total, plan.per_rank, plan.steps_per_epoch, cfg.seed)
    loader = torch.utils.data.DataLoader(
        frames,
        batch_sampler=batches,  # type: ignore[arg-type]
        collate_fn=collate,
        num_workers=cfg.num_workers,
        pin_memory=device.type == "cuda",
    )
    watch = Watch(cfg, dist, device, spec.inputs, plan, start=run.step)
    _loop(net, loader, run, plan, precision, device, cfg, dist, on_step, watch)
    _checkpoint(run, cfg, dist)
    result = watch.finish(run, started)  # OUT/model, OUT/model_last
    if dist.is_main:
        _write_log(run, cfg, dist, device, precision, plan, len(frames), started)
    return result
