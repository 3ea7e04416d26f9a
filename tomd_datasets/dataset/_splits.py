"""Assigning labelled frames to splits: seeded ratios, time ranges of a split file, sequences.

The rules of :mod:`.plan`: ``annotated`` cuts a seeded permutation of the
sorted annotation keys by the ratios (or assigns them by the time ranges of a
split file), ``annotated_by_sequence`` assigns whole sequences.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from tomd_datasets.dataset._errors import EmptySplitError
from tomd_datasets.errors import ConfigError

__all__ = [
    "SKIP",
    "SPLIT_NAMES",
    "assign_by_sequence",
    "assign_from_ranges",
    "assign_random",
    "min_frames",
    "read_split_file",
]


def _counts(n: int, ratios: Sequence[float]) -> list[int]:
    """Largest-remainder allocation of n items to the ratios (ties to the earlier split)."""
    total = float(sum(ratios))
    exact = [n * r / total for r in ratios]
    base = [math.floor(x) for x in exact]
    order = sorted(range(len(ratios)), key=lambda i: (-(exact[i] - base[i]), i))
    for i in order[: n - sum(base)]:
        base[i] += 1
    return base


def assign_random(n: int, ratios: Sequence[float], seed: int) -> npt.NDArray[np.int8]:
    """Split ids (0 train, 1 validation, 2 test) of n keys taken in sorted order.

    A seeded permutation of the keys; the first ``n·8/10`` (largest-remainder
    rounding) go to train, the next ``n/10`` to validation, the rest to test.
    """
    counts = _counts(n, ratios)
    perm = np.random.default_rng(seed).permutation(n)
    out = np.empty(n, np.int8)
    out[perm[: counts[0]]] = 0
    out[perm[counts[0] : counts[0] + counts[1]]] = 1
    out[perm[counts[0] + counts[1] :]] = 2
    return out


#: Split names of a split file, by split id; ``skip`` leaves a frame out.
SPLIT_NAMES: tuple[str, ...] = ("train", "validation", "test", "skip")
SKIP = 3


def read_split_file(path: Path) -> list[tuple[str, int, int, int]]:
    """``(sequence, start_ns, end_ns, split id)`` ranges of a split file.

    The file is CSV with the header ``sequence,start_ns,end_ns,split``: a
    labelled frame of ``sequence`` whose annotation stamp ``t`` has
    ``start_ns <= t < end_ns`` goes to ``split`` (``train``, ``validation``,
    ``test``, or ``skip`` to leave it out). Raises :class:`ConfigError` naming
    the file and line on a malformed row or overlapping ranges.
    """
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read the split file ({err.strerror})") from err
    rows = list(csv.reader(text.splitlines()))
    want = ["sequence", "start_ns", "end_ns", "split"]
    if not rows or [c.strip() for c in rows[0]] != want:
        raise ConfigError(f"{path}: a split file starts with the header {','.join(want)}")
    out: list[tuple[str, int, int, int]] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        try:
            seq, a, b, name = (c.strip() for c in row)
            start, end = int(a), int(b)
        except ValueError:
            raise ConfigError(
                f"{path}:{line}: expected sequence,start_ns,end_ns,split (integers in ns), "
                f"got {','.join(row)!r}"
            ) from None
        if name not in SPLIT_NAMES:
            choices = ", ".join(SPLIT_NAMES)
            raise ConfigError(f"{path}:{line}: split {name!r} is not one of {choices}")
        if end <= start:
            raise ConfigError(f"{path}:{line}: end_ns {end} is not after start_ns {start}")
        out.append((seq, start, end, SPLIT_NAMES.index(name)))
    ordered = sorted(out)
    for (s1, _, e1, _), (s2, b2, _, _) in itertools.pairwise(ordered):
        if s1 == s2 and b2 < e1:
            raise ConfigError(f"{path}: ranges of sequence {s1!r} overlap at {b2} ns")
    return out


def assign_from_ranges(
    keys: Sequence[tuple[str, int, str]], ranges: Sequence[tuple[str, int, int, int]], where: Path
) -> npt.NDArray[np.int8]:
    """Split ids (0/1/2, 3 = skip) of ``(sequence, stamp, path)`` keys from time ranges.

    Raises :class:`EmptySplitError` when a labelled frame falls in no range
    (named, with the count), or when train, validation or test gets no frame.
    """
    by_seq: dict[str, list[tuple[int, int, int]]] = {}
    for seq, a, b, k in ranges:
        by_seq.setdefault(seq, []).append((a, b, k))
    out = np.full(len(keys), -1, np.int8)
    for i, (seq, stamp, _) in enumerate(keys):
        for a, b, k in by_seq.get(seq, ()):
            if a <= stamp < b:
                out[i] = k
                break
    missing = np.flatnonzero(out < 0)
    if missing.size:
        seq, stamp, path = keys[int(missing[0])]
        raise EmptySplitError(
            f"{where}: {missing.size} labelled frames fall in no range, the first {path} "
            f"({seq} at {stamp} ns); cover them, or give them the split 'skip'"
        )
    for k in range(3):
        if not (out == k).any():
            raise EmptySplitError(f"{where}: no labelled frame falls in a {SPLIT_NAMES[k]} range")
    return out


def assign_by_sequence(
    sizes: dict[str, int], ratios: Sequence[float], seed: int
) -> dict[str, int] | None:
    """Whole sequences to splits (0/1/2), each split non-empty, closest to the ratios.

    Exhaustive for up to 10 sequences (3^10 assignments), greedy beyond.
    Returns ``None`` when fewer than three sequences have frames.
    """
    names = [s for s in sorted(sizes) if sizes[s] > 0]
    if len(names) < 3:
        return None
    order = [names[i] for i in np.random.default_rng(seed).permutation(len(names))]
    total = float(sum(sizes[s] for s in order))
    target = [r / float(sum(ratios)) for r in ratios]

    def cost(assign: Sequence[int]) -> float:
        got = [0.0, 0.0, 0.0]
        for s, a in zip(order, assign, strict=True):
            got[a] += sizes[s]
        return sum(abs(g / total - t) for g, t in zip(got, target, strict=True))

    if len(order) <= 10:
        best: tuple[int, ...] | None = None
        best_cost = math.inf
        for assign in itertools.product(range(3), repeat=len(order)):
            if len(set(assign)) < 3:
                continue
            c = cost(assign)
            if c < best_cost - 1e-12:
                best, best_cost = assign, c
        assert best is not None
        return dict(zip(order, best, strict=True))
    # greedy: smallest sequences seed validation and test, then largest deficit first
    by_size = sorted(order, key=lambda s: (-sizes[s], order.index(s)))
    out = {by_size[-1]: 1, by_size[-2]: 2}
    got = [0.0, float(sizes[by_size[-1]]), float(sizes[by_size[-2]])]
    for s in by_size[:-2]:
        k = max(range(3), key=lambda i: (target[i] * total - got[i], -i))
        out[s] = k
        got[k] += sizes[s]
    return out


def min_frames(ratios: Sequence[float]) -> int:
    """Fewest labelled frames that leave no random split empty."""
    n = 3
    while min(_counts(n, ratios)) == 0:
        n += 1
    return n
