"""``tomd predict``'s stages over the cores: prepare, model and write run side by side.

Three stages, each in its own thread, joined by bounded queues:

* **prepare** (a worker thread): read the next frame, make D_s, D_d and the model's
  inputs;
* **model** (the calling thread, so Ctrl-C lands there): the forward pass;
* **write** (a worker thread): masks, the overlay video, the recording.

numpy, OpenCV, PyAV, torch and ONNX Runtime release the GIL for their heavy work,
so threads overlap without copying frames between processes. Items pass through
every stage in the order they were produced (one thread per stage, FIFO queues),
so frames come out in order, and each queue holds at most ``depth`` items: at
most ``2 * depth + 3`` items are alive at once, whatever the recording's length
(:attr:`PipelineStats.peak_in_flight` counts them).

The end, also on Ctrl-C or an error in any stage: the prepare thread stops at its
next item (its iterator closed in its own thread), what the model has finished is
still written, the threads are joined, and only then does the error or interrupt
propagate, so the caller closes its files after the last write. An error raised
while preparing reaches the caller after the items prepared before it are written,
as on the sequential path.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Final, Generic, TypeVar

__all__ = ["DEPTH", "PipelineStats", "run_pipeline", "run_sequential"]

T = TypeVar("T")
U = TypeVar("U")

#: Items each queue holds: enough to cover one stage's jitter, small enough for memory.
DEPTH: Final = 2
_POLL_S: Final = 0.05


@dataclass
class PipelineStats:
    """What a run held: ``peak_in_flight`` items produced and not yet written, at most."""

    depth: int
    produced: int = 0
    written: int = 0
    peak_in_flight: int = 0


def _close(items: Iterator[object]) -> None:
    """Close a generator (its ``finally`` blocks run now, in this thread)."""
    close = getattr(items, "close", None)
    if close is not None:
        close()


class _Done:
    """The end of the prepare stage's items."""


@dataclass
class _Failed:
    """The prepare stage's error, passed along in order."""

    error: BaseException


class _Stages(Generic[T, U]):
    """The two worker threads and their queues; the model runs in the caller's thread."""

    def __init__(self, items: Iterator[T], write: Callable[[U], None], depth: int) -> None:
        self.items = items
        self.write = write
        self.stats = PipelineStats(depth)
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.prepared: queue.Queue[T | _Done | _Failed] = queue.Queue(maxsize=depth)
        self.modelled: queue.Queue[U | _Done] = queue.Queue(maxsize=depth)
        self.write_error: BaseException | None = None
        self.threads = [
            threading.Thread(target=self._prepare, name="predict-prepare", daemon=True),
            threading.Thread(target=self._write, name="predict-write", daemon=True),
        ]

    def _put(self, q: queue.Queue[T | _Done | _Failed], item: T | _Done | _Failed) -> bool:
        """Put ``item`` unless the run stops first; whether it was put."""
        while not self.stop.is_set():
            try:
                q.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _prepare(self) -> None:
        try:
            for item in self.items:
                with self.lock:
                    self.stats.produced += 1
                    in_flight = self.stats.produced - self.stats.written
                    self.stats.peak_in_flight = max(self.stats.peak_in_flight, in_flight)
                if not self._put(self.prepared, item):
                    return
            self._put(self.prepared, _Done())
        except BaseException as err:  # handed to the caller's thread, raised there
            self._put(self.prepared, _Failed(err))
        finally:
            _close(self.items)

    def _write(self) -> None:
        while True:
            item = self.modelled.get()
            if isinstance(item, _Done):
                return
            if self.write_error is not None:
                continue  # drain: the caller stops putting soon
            try:
                self.write(item)
            except BaseException as err:  # raised in the caller's thread
                self.write_error = err
                self.stop.set()
            with self.lock:
                self.stats.written += 1

    def take(self) -> T | _Done | _Failed:
        """The next prepared item; raise the write stage's error, if it had one."""
        while True:
            if self.write_error is not None:
                raise self.write_error
            try:
                return self.prepared.get(timeout=_POLL_S)
            except queue.Empty:
                continue

    def hand_on(self, item: U) -> None:
        """Queue ``item`` for writing; raise the write stage's error, if it had one."""
        while True:
            if self.write_error is not None:
                raise self.write_error
            try:
                self.modelled.put(item, timeout=_POLL_S)
                return
            except queue.Full:
                continue

    def finish(self) -> None:
        """Stop preparing, write what is queued, join both threads."""
        self.stop.set()
        while True:  # unblock the prepare thread; what it prepared is dropped
            try:
                self.prepared.get_nowait()
            except queue.Empty:
                break
        self.threads[0].join()
        self.modelled.put(_Done())  # the writer drains the queue, so this put returns
        self.threads[1].join()


def run_pipeline(
    items: Iterator[T],
    model: Callable[[T], U],
    write: Callable[[U], None],
    *,
    depth: int = DEPTH,
) -> PipelineStats:
    """``write(model(item))`` for each of ``items``, in order, over three threads (see module).

    Raises:
        Whatever a stage raised (the first), or ``KeyboardInterrupt``, after the threads end.
    """
    stages: _Stages[T, U] = _Stages(items, write, depth)
    for t in stages.threads:
        t.start()
    try:
        while True:
            got = stages.take()
            if isinstance(got, _Done):
                break
            if isinstance(got, _Failed):
                raise got.error
            stages.hand_on(model(got))
    finally:
        stages.finish()
    if stages.write_error is not None:
        raise stages.write_error
    return stages.stats


def run_sequential(
    items: Iterator[T], model: Callable[[T], U], write: Callable[[U], None]
) -> PipelineStats:
    """The same stages one after another, in the caller's thread (``--no-pipeline``)."""
    stats = PipelineStats(depth=0)
    try:
        for item in items:
            stats.produced += 1
            stats.peak_in_flight = 1
            write(model(item))
            stats.written += 1
    finally:
        _close(items)
    return stats
