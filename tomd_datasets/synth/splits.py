"""Split files for a synthetic set: by places along the route, or as the paper did.

The synthetic world knows where each frame was taken, so it can write the
split files that ``tomd convert --splits`` reads:

- :func:`leakfree_splits`: the route is cut by arc length. Test stretches
  (:func:`place_test_stretches`) are placed where the runs' lux meter readings
  give every illumination level the most test frames (woodland and clearing
  both), so every level is tested on the same places; ``buffer`` metres
  either side are validation, the rest is training. No test place is seen in
  training under any light.
- :func:`paper_splits`: the paper's Dataset section, on this set: one fully
  annotated sequence and three sequences annotated one frame in ten, split
  8:1:1 at random frame by frame.

:func:`distances_to_train` measures what a split leaks: how far each test frame's
camera is from the nearest training frame's.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tomd_datasets.dataset.plan import assign_random
from tomd_datasets.errors import ConfigError
from tomd_datasets.labels import ILLUMINATION_LEVELS, illumination_level
from tomd_datasets.synth._light import lighting_for
from tomd_datasets.synth.world import SynthConfig, mask_stamps, sequence_name, sequence_world

__all__ = [
    "FramePlace",
    "Splits",
    "distances_to_train",
    "frame_places",
    "leakfree_splits",
    "paper_splits",
    "place_test_stretches",
    "write_split_file",
]

#: ``(sequence, mask stamp ns)`` → ``train`` / ``validation`` / ``test`` / ``skip``.
Splits = dict[tuple[str, int], str]


@dataclass(frozen=True)
class FramePlace:
    """Where one labelled frame of the set was taken.

    Attributes:
        sequence: release-style sequence name.
        index: sequence index in the set.
        stamp_ns: the mask's (left image's) stamp.
        s_m: arc length of the left camera along the trail (m).
        xy: the left camera's centre, world ENU (m).
        lux: the lux meter's reading at the stamp.
    """

    sequence: str
    index: int
    stamp_ns: int
    s_m: float
    xy: tuple[float, float]
    lux: float


def frame_places(cfg: SynthConfig) -> list[FramePlace]:
    """Every labelled frame of the set ``cfg``, with its place on the route."""
    out = []
    for i in range(cfg.sequences):
        world = sequence_world(cfg, i)
        trail = world.trail
        name = sequence_name(cfg, i)
        for t in mask_stamps(cfg, i).tolist():
            _, centre = world.camera_pose(int(t))
            a, _ = trail.offset(centre[:1], centre[1:2])
            s = float(np.interp(float(a[0]), trail.a_table, trail.s_table))
            xy = (float(centre[0]), float(centre[1]))
            out.append(FramePlace(name, i, int(t), s, xy, world.lux_at(int(t))))
    return out


def place_test_stretches(
    cfg: SynthConfig,
    places: list[FramePlace],
    test_len: float,
    buffer: float,
    *,
    every_m: float = 30.0,
) -> list[tuple[float, float]]:
    """Test stretches ``[s0, s1)`` of arc length where every illumination level gets test frames.

    One stretch per ``every_m`` of route (at least one), each ``test_len``
    long and ``buffer`` metres inside the route on either side, at least
    ``test_len + 2·buffer`` apart. Each is placed (on a 0.25 m grid) where the
    smallest of its per-level frame counts, over all runs, is largest (the
    lux meter's readings decide, not a model), ties going to the place
    nearest an even spread. Raises :class:`ConfigError` when the route is too
    short for one stretch and its buffers.
    """
    world = sequence_world(cfg, 0)
    s_lo, s_hi = world.route_span
    if s_hi - s_lo < test_len + 2 * buffer:
        raise ConfigError(
            f"a {s_hi - s_lo:.1f} m route has no room for a {test_len:g} m test stretch with "
            f"{buffer:g} m either side; drive longer (duration_s × speed_mps)"
        )
    half = 0.5 * test_len
    s = np.array([p.s_m for p in places])
    level = np.array([ILLUMINATION_LEVELS.index(illumination_level(p.lux)) for p in places])
    grid = np.arange(s_lo + buffer + half, s_hi - buffer - half + 1e-9, 0.25)
    inside = np.abs(s[None, :] - grid[:, None]) < half  # (candidates, frames)
    counts = np.stack([(inside & (level == k)).sum(1) for k in range(3)], 1)
    score = counts.min(1)
    n = max(1, round((s_hi - s_lo) / every_m))
    chosen: list[float] = []
    for k in range(n):
        target = s_lo + (k + 0.5) * (s_hi - s_lo) / n
        free = np.array(
            [all(abs(c - x) >= test_len + 2 * buffer for x in chosen) for c in grid], bool
        )
        if not free.any():
            break
        best = score[free].max()
        pick = np.flatnonzero(free & (score == best))
        chosen.append(float(grid[pick[np.argmin(np.abs(grid[pick] - target))]]))
    return sorted((c - half, c + half) for c in chosen)


def leakfree_splits(
    places: list[FramePlace], stretches: list[tuple[float, float]], buffer: float
) -> Splits:
    """``test`` inside the stretches, ``validation`` within ``buffer`` of them, else ``train``."""
    out: Splits = {}
    for p in places:
        split = "train"
        for a, b in stretches:
            if a <= p.s_m < b:
                split = "test"
                break
            if a - buffer <= p.s_m < b + buffer:
                split = "validation"
        out[(p.sequence, p.stamp_ns)] = split
    return out


def paper_splits(
    places: list[FramePlace], cfg: SynthConfig, full: int, seed: int
) -> tuple[Splits, dict[str, str]]:
    """The paper's protocol: sequence ``full`` fully annotated, three others one frame in ten.

    The key-frame sequences are the first of each light regime other than
    ``full``'s own (three when the set has them). The chosen frames are split
    8:1:1 with the seeded permutation ``tomd convert`` uses; the others are
    ``skip``. Returns the splits and how each sequence was annotated.
    """
    if not 0 <= full < cfg.sequences:
        raise ConfigError(f"fully annotated sequence {full} is outside 0..{cfg.sequences - 1}")
    kinds = [lighting_for(cfg.seed, i).name for i in range(cfg.sequences)]
    keyed: list[int] = []
    for kind in ("sun", "overcast", "dusk"):
        others = [i for i in range(cfg.sequences) if kinds[i] == kind and i != full]
        if others and len(keyed) < 3:
            keyed.append(others[0])
    how: dict[str, str] = {}
    chosen: list[FramePlace] = []
    for i in range(cfg.sequences):
        mine = [p for p in places if p.index == i]
        if i == full:
            how[sequence_name(cfg, i)] = "fully annotated"
            chosen.extend(mine)
        elif i in keyed:
            how[sequence_name(cfg, i)] = "one frame in ten"
            chosen.extend(mine[::10])
    chosen.sort(key=lambda p: (p.sequence, p.stamp_ns))
    ids = assign_random(len(chosen), (8.0, 1.0, 1.0), seed)
    names = ("train", "validation", "test")
    out: Splits = {(p.sequence, p.stamp_ns): "skip" for p in places}
    for p, k in zip(chosen, ids.tolist(), strict=True):
        out[(p.sequence, p.stamp_ns)] = names[int(k)]
    return out, how


def write_split_file(path: Path, splits: Splits) -> Path:
    """A ``tomd convert --splits`` file (one 1 ns range per frame)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sequence", "start_ns", "end_ns", "split"])
        for (seq, t), split in sorted(splits.items()):
            w.writerow([seq, t, t + 1, split])
    return path


def distances_to_train(places: list[FramePlace], splits: Splits) -> list[float]:
    """Distance (m) from each test frame's camera to the nearest training frame's camera."""
    train = np.array([p.xy for p in places if splits[(p.sequence, p.stamp_ns)] == "train"])
    test = np.array([p.xy for p in places if splits[(p.sequence, p.stamp_ns)] == "test"])
    if not len(train) or not len(test):
        return []
    d = np.sqrt(((test[:, None, :] - train[None, :, :]) ** 2).sum(-1)).min(1)
    return [float(v) for v in d]
