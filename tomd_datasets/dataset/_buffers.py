"""Output arrays of :class:`~tomd_datasets.dataset.Decoder` batches, reused once released.

A full-size batch of every modality is hundreds of megabytes; fresh memory
costs the kernel's zeroing of every page on first touch (numpy maps large
arrays anew each time), about a tenth of decoding the PNGs. A decoder
therefore keeps the arrays of its last few batches and decodes the next
batch into a set that nothing references any more: the batch's tensors (and
every view of them, every tensor made from them) hold a reference to the
array they came from, so an array whose only references are the pool's is
free. The values written are the same as into fresh arrays (every element of
a batch is written).
"""

from __future__ import annotations

import sys
import threading
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["BatchBuffers", "Shapes"]

#: Shape and dtype of each output array of a batch, by key.
Shapes = dict[str, tuple[tuple[int, ...], type[np.generic]]]


def _most_refs(arrays: dict[str, npt.NDArray[Any]]) -> int:
    """The largest reference count among ``arrays``' values (as seen from here)."""
    return max(sys.getrefcount(a) for a in arrays.values())


def _unused(arrays: dict[str, npt.NDArray[Any]]) -> bool:
    """Whether only the dict ``arrays`` references its arrays.

    Compared with the count of an array that only a dict holds, taken the same
    way, rather than with a constant: how many references the interpreter's
    own frames hold differs between Python versions.
    """
    return _most_refs(arrays) <= _most_refs({"": np.empty(0)})


def _fits(arrays: dict[str, npt.NDArray[Any]], shapes: Shapes) -> bool:
    """Whether ``arrays`` hold ``shapes``: the same dtypes and shapes, but for at least
    as many leading rows (a batch's first rows are a contiguous view)."""
    return arrays.keys() == shapes.keys() and all(
        arrays[k].dtype == dt
        and arrays[k].shape[1:] == shape[1:]
        and arrays[k].shape[0] >= shape[0]
        for k, (shape, dt) in shapes.items()
    )


class BatchBuffers:
    """Sets of output arrays, handed out again once nothing outside references them.

    Keeps at most ``keep`` sets (the most recently handed out; a smaller batch,
    an epoch's last, gets the first rows of a larger set): with a
    DataLoader in the same process the previous batch is still held while the
    next one is decoded, so two sets take turns; a worker's batch is copied to
    shared memory and released, so one set serves every batch. The memory
    kept, ``keep`` batches at most, stays with the decoder until it is dropped.
    Not pickled: a copy (a DataLoader worker's) starts empty.
    """

    def __init__(self, keep: int = 2) -> None:
        self.keep = keep
        self._sets: list[dict[str, npt.NDArray[Any]]] = []
        self._lock = threading.Lock()

    def take(self, shapes: Shapes) -> dict[str, npt.NDArray[Any]]:
        """Arrays of ``shapes`` (uninitialised values) that nothing else uses."""
        with self._lock:
            for i, arrays in enumerate(self._sets):
                if _fits(arrays, shapes) and _unused(arrays):
                    self._sets.append(self._sets.pop(i))
                    return {k: a[: shapes[k][0][0]] for k, a in arrays.items()}
            # numpy allocates (transparent huge pages for large arrays: far fewer page
            # faults than torch's CPU allocator); torch wraps the arrays without a copy
            fresh = {k: np.empty(shape, dt) for k, (shape, dt) in shapes.items()}
            self._sets.append(fresh)
            del self._sets[: max(len(self._sets) - self.keep, 0)]
            return dict(fresh)

    def __getstate__(self) -> dict[str, Any]:
        return {"keep": self.keep}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.keep = int(state["keep"])
        self._sets = []
        self._lock = threading.Lock()
