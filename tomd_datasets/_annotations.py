"""Annotation files matched to frames by the timestamp in their names.

Re-exported by :mod:`tomd_datasets.frames`, the names' public home:
:class:`AnnotationMatch` and :func:`match_annotations`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tomd_datasets.errors import DecodeError
from tomd_datasets.timestamps import parse_timestamp

__all__ = ["AnnotationMatch", "match_annotations"]

_MS = 1_000_000


@dataclass
class AnnotationMatch:
    """Annotation files matched to frames.

    Attributes:
        by_frame: frame timestamp (LiDAR clock, ns) → annotation path.
        unmatched: annotation files that match no frame.
        unreadable: files whose name is not a timestamp or image name.
    """

    by_frame: dict[int, Path] = field(default_factory=dict)
    unmatched: list[Path] = field(default_factory=list)
    unreadable: list[Path] = field(default_factory=list)


def match_annotations(
    files: Iterable[Path],
    frames: Sequence[tuple[int, int]],
    *,
    tolerance_ns: int = 1 * _MS,
) -> AnnotationMatch:
    """Match annotation files to frames by the timestamp in their names.

    A file is named by timestamp (``<ns>.png``, or any form
    :func:`~tomd_datasets.timestamps.parse_timestamp` reads) or like its
    image (same stem). It matches the frame whose left-image or LiDAR stamp is
    nearest, within ``tolerance_ns``.

    Args:
        files: annotation file paths.
        frames: (LiDAR timestamp, left-image timestamp) per frame, in ns.
    """
    out = AnnotationMatch()
    if not frames:
        out.unmatched = sorted(files)
        return out
    keys = np.asarray([k for f in frames for k in f], np.int64)
    owners = np.asarray([f[0] for f in frames for _ in (0, 1)], np.int64)
    order = np.argsort(keys, kind="stable")
    keys, owners = keys[order], owners[order]
    for p in sorted(files):
        try:
            ts = parse_timestamp(p.stem)
        except DecodeError:
            out.unreadable.append(p)
            continue
        j = int(np.searchsorted(keys, ts))
        best: int | None = None
        for k in (j - 1, j):
            if not (0 <= k < len(keys)) or abs(int(keys[k]) - ts) > tolerance_ns:
                continue
            if best is None or abs(int(keys[k]) - ts) < abs(int(keys[best]) - ts):
                best = k
        if best is None:
            out.unmatched.append(p)
            continue
        owner = int(owners[best])
        if owner in out.by_frame:
            out.unmatched.append(p)  # a second file for the same frame
            continue
        out.by_frame[owner] = p
    return out
