"""Where the shards run: this process, local worker processes, or Ray tasks.

Every engine runs the same function, :func:`~.shard.run_shard`, on the same
specs and skips finished shards, so the files do not depend on the engine or
on the number of workers. One progress bar counts LiDAR sweeps over all
shards (advanced per sweep in this process, per finished shard elsewhere).

Ray is an optional extra (``pip install tomd-datasets[ray]``): ``address``
joins a running cluster (``ray start --head`` on one node, ``ray start
--address HEAD:PORT`` on the others, ``--out`` on storage every node sees);
without one a private local cluster of ``num_proc`` CPUs is started. A shard
whose worker process or node dies is run again by Ray (up to
:data:`RAY_RETRIES` times): a shard is idempotent, its rerun writes the same
bytes. An error the shard itself raises is not retried.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from tomd_datasets.dataset._errors import ShardLostError
from tomd_datasets.errors import ConfigError, TomdError

if TYPE_CHECKING:
    from tomd_datasets.dataset.builder import ShardSpec
    from tomd_datasets.dataset.shard import ShardRun

__all__ = ["RAY_RETRIES", "run_local", "run_ray"]

#: Times Ray reruns a shard whose worker process or node died (Ray's ``max_retries``).
RAY_RETRIES: Final = 3


def _bar(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="convert", disable=not enabled or None)


def run_local(
    shards: Sequence[ShardSpec], work: Path, num_proc: int, progress: bool
) -> list[ShardRun]:
    """Run ``shards`` in this process (``num_proc`` 1) or in ``num_proc`` worker processes.

    Returns the shards' reports in shard order (``skipped`` marks those finished before).

    Raises:
        TomdError: the first shard's error, as the shard raised it.
    """
    from tomd_datasets.dataset.shard import run_shard

    bar = _bar(sum(s.frames for s in shards), progress)
    out: dict[int, ShardRun] = {}
    try:
        if num_proc <= 1 or len(shards) <= 1:
            for s in shards:
                out[s.index] = run_shard(s, work, bar.update)
            return [out[s.index] for s in shards]
        # spawn: a forked child would inherit Arrow's and OpenCV's thread pools mid-state
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(num_proc, len(shards)), mp_context=ctx) as pool:
            futures: dict[Future[ShardRun], ShardSpec] = {
                pool.submit(run_shard, s, str(work)): s for s in shards
            }
            pending = set(futures)
            try:
                while pending:
                    finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in finished:
                        s = futures[f]
                        out[s.index] = f.result()
                        bar.update(s.frames)
            except BaseException:
                for f in pending:
                    f.cancel()
                raise
        return [out[s.index] for s in shards]
    finally:
        bar.close()


def _import_ray() -> Any:
    from tomd_datasets._telemetry import ray_usage_stats_off

    ray_usage_stats_off()  # before Ray reads its environment: we send nothing anywhere
    try:
        import ray
    except ImportError as err:
        raise ConfigError(
            "--engine ray needs Ray: pip install 'tomd-datasets[ray]' (or pip install ray)"
        ) from err
    return ray


def _unwrap_ray(err: BaseException) -> BaseException:
    """The shard's own exception inside a ``RayTaskError`` (Ray keeps it as ``cause``)."""
    cause = getattr(err, "cause", None)
    if isinstance(cause, TomdError):
        return cause
    seen: BaseException | None = err
    while seen is not None:
        if isinstance(seen, TomdError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return err


def run_ray(
    shards: Sequence[ShardSpec],
    work: Path,
    address: str | None,
    num_cpus: int,
    progress: bool,
) -> list[ShardRun]:
    """Run ``shards`` as Ray tasks (one CPU each) on the cluster at ``address``.

    ``work`` must be on storage every node of the cluster sees.

    Raises:
        ConfigError: Ray is not installed.
        ShardLostError: a shard's worker or node died on each of its
            ``1 + RAY_RETRIES`` tries.
        TomdError: the first failed shard's error (Ray's task error unwrapped).
    """
    import logging

    from tomd_datasets.dataset.shard import run_shard

    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {
            "logging_level": logging.WARNING,
            "log_to_driver": False,
            "include_dashboard": False,
        }
        if address is None:
            kwargs["num_cpus"] = num_cpus
        else:
            kwargs["address"] = address
        ray.init(**kwargs)
        started = True
    bar = _bar(sum(s.frames for s in shards), progress)
    try:
        # retries cover a dead worker or node only (retry_exceptions=False)
        task = ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(run_shard)
        lost = (
            ray.exceptions.WorkerCrashedError,
            ray.exceptions.NodeDiedError,
            ray.exceptions.OutOfMemoryError,
        )
        refs = {task.remote(s, str(work)): s for s in shards}
        out: dict[int, ShardRun] = {}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                s = refs[ref]
                try:
                    out[s.index] = ray.get(ref)
                except Exception as err:
                    for r in pending:
                        ray.cancel(r, force=True)
                    if isinstance(err, lost):
                        raise ShardLostError(
                            f"shard {s.index} ({s.sequence}, window {s.window}): its Ray "
                            f"worker or node died on all {1 + RAY_RETRIES} tries "
                            f"({type(err).__name__}); see the Ray logs of the cluster"
                        ) from err
                    cause = _unwrap_ray(err)
                    if cause is err:
                        raise
                    raise cause from err
                bar.update(s.frames)
        return [out[s.index] for s in shards]
    finally:
        bar.close()
        if started:
            ray.shutdown()
