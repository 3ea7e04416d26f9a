"""Where a training process stands in a ``torchrun`` job, and the collective calls it makes.

Split from :mod:`model_zoo.benchmark.train`, which re-exports :class:`DistEnv`.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
import torch.distributed as tdist
from torch import Tensor

from ._errors import TrainingError

__all__ = ["DistEnv", "barrier", "broadcast_from_main", "init_process_group", "mean_over_ranks"]

T = TypeVar("T")


@dataclass(frozen=True)
class DistEnv:
    """Where this process stands in a ``torchrun`` job.

    Attributes:
        rank: global rank (0 without torchrun).
        world_size: number of processes (1 without torchrun).
        local_rank: rank on this machine (picks the GPU).
        launched: started by torchrun (``RANK`` and ``WORLD_SIZE`` set), even
            with one process: the DistributedDataParallel path is then taken.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    launched: bool = False

    @property
    def distributed(self) -> bool:
        """Whether a process group is (to be) used."""
        return self.launched or self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0: the one that writes and reports."""
        return self.rank == 0

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> DistEnv:
        """Read ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` (torchrun's variables).

        Raises:
            TrainingError: the variables are not integers or are inconsistent.
        """
        env = os.environ if env is None else env
        try:
            world = int(env.get("WORLD_SIZE", "1"))
            rank = int(env.get("RANK", "0"))
            local = int(env.get("LOCAL_RANK", str(rank)))
        except ValueError as err:
            raise TrainingError(f"bad torchrun environment: {err}") from err
        if world < 1 or not 0 <= rank < world or local < 0:
            raise TrainingError(f"bad torchrun environment: RANK={rank} WORLD_SIZE={world}")
        return cls(rank, world, local, "RANK" in env and "WORLD_SIZE" in env)


def init_process_group(dist: DistEnv, device: torch.device) -> bool:
    """Join the torchrun job; returns whether this call created the group.

    ``torch._dynamo`` is imported first: ``DistributedDataParallel`` imports it
    on construction, and on the way ``torch.distributed.nn.functional`` takes
    the group that exists then as the default argument of ten functions. Those
    references kept the gloo backend, and its worker threads, alive past
    :func:`torch.distributed.destroy_process_group`; a worker that released
    the last broadcast's tensors after the interpreter had begun to finalise
    needed the GIL and aborted the process ("terminate called without an
    active exception", rank 1 under CPU load). Imported before the group,
    those defaults are ``None`` and destroying the group joins the threads.
    """
    if not dist.distributed or tdist.is_initialized():
        return False
    importlib.import_module("torch._dynamo")  # before the group (see above); DDP needs it anyway

    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    tdist.init_process_group(backend=backend, rank=dist.rank, world_size=dist.world_size)
    return True


def barrier() -> None:
    tdist.barrier()


def mean_over_ranks(value: Tensor, dist: DistEnv) -> Tensor:
    """``value`` averaged over the job's ranks (itself without a process group)."""
    if not dist.distributed:
        return value
    tdist.all_reduce(value)
    return value / dist.world_size


def broadcast_from_main(obj: T, dist: DistEnv) -> T:
    """Rank 0's ``obj`` on every rank (``obj`` itself without a process group).

    The other ranks block until rank 0 sends it (under the process group's
    timeout: 30 minutes by default).
    """
    if not dist.distributed:
        return obj
    box: list[Any] = [obj]
    tdist.broadcast_object_list(box, src=0)
    return box[0]  # type: ignore[no-any-return]
