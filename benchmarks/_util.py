"""Helpers shared by the benchmark scripts: a realistic synthetic scan, timing, peak memory.

Nothing here is imported by the package or the tests.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["median_ms", "ouster_scan", "peak_memory_mib", "peak_rss_of_child"]

ROOT = Path(__file__).resolve().parents[1]


def ouster_scan(
    rows: int = 128,
    cols: int = 2048,
    *,
    vfov_deg: float = 45.0,
    height_m: float = 0.55,
    half_width_m: float = 3.5,
    front_m: float = 28.0,
    back_m: float = 15.0,
    max_range_m: float = 120.0,
    dropout: float = 0.05,
    seed: int = 0,
) -> npt.NDArray[np.float32]:
    """A ray-cast OS1-like scan of a trail: ground plane, two side walls, end walls.

    ``rows`` beams spread evenly over ``vfov_deg`` (centred on the horizon),
    ``cols`` azimuths over 360°, in the LiDAR frame (x forward, y left, z up,
    metres) with the sensor ``height_m`` above the ground. The side walls stop
    at 3 m height so that upward beams see "sky": no return, stored as (0, 0, 0),
    like the real driver; ``dropout`` of the remaining returns are zeroed too.
    Returns a ``(rows * cols, 3)`` float32 array in scan order.
    """
    rng = np.random.default_rng(seed)
    elev = np.deg2rad(np.linspace(vfov_deg / 2, -vfov_deg / 2, rows))
    azim = np.deg2rad(np.arange(cols) * (360.0 / cols))
    el, az = np.meshgrid(elev, azim, indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    d = d.reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, -height_m / d[:, 2], np.inf)
        t_side = np.where(d[:, 1] != 0, half_width_m / np.abs(d[:, 1]), np.inf)
        wall_top = 3.0 - height_m
        side_z = t_side * d[:, 2]
        t_side = np.where(side_z < wall_top, t_side, np.inf)
        t_end = np.where(d[:, 0] > 0, front_m / d[:, 0], back_m / -d[:, 0])
        end_z = t_end * d[:, 2]
        t_end = np.where(end_z < 8.0 - height_m, t_end, np.inf)
    t = np.minimum(np.minimum(t_ground, t_side), t_end)
    hit = np.isfinite(t) & (t <= max_range_m) & (rng.random(t.shape) >= dropout)
    t = np.where(hit, t + rng.normal(0.0, 0.01, t.shape), 0.0)
    pts = d * t[:, None]
    pts[~hit] = 0.0
    return pts.astype(np.float32)


def median_ms(fn: Callable[[], Any], repeats: int, *, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeats`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def peak_memory_mib(fn: Callable[[], Any]) -> float:
    """Peak Python-tracked allocation (numpy buffers included) of one ``fn()`` call, MiB."""
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 2**20


#: Run first in a measuring child: ``_status(key)`` reads ``/proc/self/status`` (bytes), and
#: a daemon thread samples the peak ``RssAnon`` every 20 ms into ``_peak["anon"]``.
_CHILD_PRELUDE = r"""
import json, sys, threading, time
from pathlib import Path

def _status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    return 0

_peak = {"anon": 0}
_stop = threading.Event()
def _sample():
    while not _stop.is_set():
        _peak["anon"] = max(_peak["anon"], _status("RssAnon"))
        time.sleep(0.02)
threading.Thread(target=_sample, daemon=True).start()
result = {}
"""
#: Run last: the body's ``result`` and the two peaks, as one JSON line.
_CHILD_EPILOGUE = r"""
_stop.set()
print(json.dumps({**result, "vmhwm": _status("VmHWM"), "rss_anon_peak": _peak["anon"]}))
"""


def peak_rss_of_child(body: str, args: Sequence[str]) -> dict[str, Any]:
    """Run ``body`` in a fresh interpreter and report its peak memory (Linux).

    ``body`` is Python source that reads its arguments from ``sys.argv[1:]``
    (``args``) and may put JSON-able values in the dict ``result``. The child
    reports ``vmhwm`` (its peak resident set, ``VmHWM`` from ``/proc/self/status``;
    not ``ru_maxrss``, which a child inherits across ``exec``) and
    ``rss_anon_peak`` (the peak ``RssAnon``, sampled every 20 ms: the heap,
    without file-backed pages of memory-mapped files, which the kernel can
    drop at will), in bytes, beside ``result``'s keys. The repository is on
    the child's ``PYTHONPATH``.

    Raises:
        SystemExit: the child failed (with the end of its stderr).
    """
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
    )
    source = _CHILD_PRELUDE + body + _CHILD_EPILOGUE
    done = subprocess.run(
        [sys.executable, "-c", source, *args], env=env, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise SystemExit(f"measured child {list(args)} failed:\n{done.stderr[-3000:]}")
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))
