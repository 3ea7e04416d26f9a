"""Crash safety of ``tomd convert``: SIGKILL at many points, rerun, compare with a clean run.

1. Synthesise a tiny TOMD (3 sequences x 3 s, 64x36 images, 16x128 LiDAR) and
   convert it uninterrupted: the reference (sha256 of every Parquet file, the
   card and ``tomd_info.json``).
2. Kill points: ten milestones that cover every phase (work folder created;
   plan written; 1, 3 and 6 shard reports; first and half the Parquet files
   staged; stand-in card written; ``data/`` published; ``tomd_info.json``
   written), watched by polling the folder every 0.5 ms, plus ``--points`` - 10
   points spread evenly in time over the conversion proper (jitter from
   ``--seed``). For each: start ``tomd convert`` in a subprocess into a fresh
   folder, SIGKILL it at that point, then
   - check that ``datasets.load_dataset`` on the folder either fails cleanly (an
     exception, no dataset) or loads every config completely, row for row equal
     to the reference, never a partial split;
   - rerun ``tomd convert`` (``--num-proc`` alternating 1 and 2) and require
     the same hashes as the reference.
3. Print one line per kill point and a summary; exit 1 if any point failed.

    python benchmarks/crash_convert.py [--points 12] [--seed 0] [--work DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
TOMD = [sys.executable, "-m", "tomd_datasets.cli"]


def synth(out: Path) -> Path:
    from dataclasses import replace

    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = replace(
        SynthConfig(),
        sequences=3,
        duration_s=3.0,
        image_size=(64, 36),
        lidar_beams=16,
        lidar_columns=128,
    )
    write_synth(out, cfg, SynthOptions(jobs=1), progress=False)
    return out / "bags"


def convert_cmd(src: Path, out: Path, num_proc: int) -> list[str]:
    return [
        *TOMD,
        "convert",
        str(src),
        "--out",
        str(out),
        "--quiet",
        "--window",
        "1",
        "--num-proc",
        str(num_proc),
    ]


def hashes(repo: Path) -> dict[str, str]:
    files = sorted((repo / "data").rglob("*.parquet"))
    files += [repo / "README.md", repo / "tomd_info.json"]
    return {
        p.relative_to(repo).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in files
        if p.is_file()
    }


def rows(repo: Path) -> dict[str, Any] | str:
    """Every config and split as loaded by ``load_dataset``; a string if it fails."""
    import datasets

    from tomd_datasets.dataset import schema

    out: dict[str, Any] = {}
    cache = tempfile.mkdtemp(prefix="crash-cache-")
    try:
        for cfg in schema.CONFIGS:
            ds = datasets.load_dataset(str(repo), cfg, cache_dir=cache)
            out[cfg] = {
                split: [
                    (r["sequence"], r["timestamp_ns"])
                    for r in d.select_columns(["sequence", "timestamp_ns"])
                ]
                for split, d in ds.items()
            }
    except Exception as err:  # any failure is a clean refusal: nothing was loaded
        return f"{type(err).__name__}"
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return out


def _after(at: float) -> bool:
    """True once ``at`` seconds have passed since the current run started."""
    return time.perf_counter() - _after.start >= at  # type: ignore[attr-defined]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--points", type=int, default=14, help="kill points, at least the 10 milestones (14)"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, help="scratch folder (default: a temporary one)")
    args = ap.parse_args()
    os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
    os.environ["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    work = args.work or Path(tempfile.mkdtemp(prefix="tomd-crash-"))
    work.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(work / "mini", ignore_errors=True)
    src = synth(work / "mini")
    ref_dir = work / "reference"
    shutil.rmtree(ref_dir, ignore_errors=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(convert_cmd(src, ref_dir, 1), stdout=subprocess.DEVNULL)
    while proc.poll() is None and not ref_dir.exists():
        time.sleep(0.005)
    started = time.perf_counter() - t0  # imports done: the output folder appears
    if proc.wait() != 0:
        raise SystemExit("the reference conversion failed")
    duration = time.perf_counter() - t0
    ref = hashes(ref_dir)
    ref_rows = rows(ref_dir)
    assert isinstance(ref_rows, dict), ref_rows
    print(
        f"reference: {len(ref)} files; uninterrupted run {duration:.2f} s, of which "
        f"{started:.2f} s start-up before the output folder appears"
    )
    rng = random.Random(args.seed)
    work_glob = "*/reports/shard-*.json"

    def reports(out: Path) -> int:
        return len(list((out / ".tomd-work").glob(work_glob)))

    def staged(out: Path) -> int:
        return len(list((out / ".tomd-work").glob("*/data/*/*.parquet")))

    n_files = sum(1 for f in ref if f.endswith(".parquet"))
    # kill points by milestone (polled every 0.5 ms): every phase of a conversion
    milestones: list[tuple[str, Callable[[Path], bool]]] = [
        ("work folder created", lambda o: (o / ".tomd-work").is_dir()),
        ("plan written", lambda o: any((o / ".tomd-work").glob("*/plan.json"))),
        ("1 shard report written", lambda o: reports(o) >= 1),
        ("3 shard reports", lambda o: reports(o) >= 3),
        ("6 shard reports", lambda o: reports(o) >= 6),
        ("first Parquet file staged", lambda o: staged(o) >= 1),
        ("half the Parquet files staged", lambda o: staged(o) >= n_files // 2),
        ("stand-in card written", lambda o: (o / "README.md").is_file()),
        ("data/ published", lambda o: (o / "data").is_dir()),
        ("tomd_info.json written", lambda o: (o / "tomd_info.json").is_file()),
    ]
    span = duration - started
    for k in range(max(0, args.points - len(milestones))):  # the rest: spread in time
        at = started + span * (k + rng.uniform(0.2, 0.8)) / max(1, args.points - len(milestones))
        milestones.append((f"{at:.2f} s after start", lambda o, at=at: _after(at)))
    failures = 0
    for k, (what, ready) in enumerate(milestones):
        out = work / f"killed-{k}"
        shutil.rmtree(out, ignore_errors=True)
        _after.start = time.perf_counter()  # type: ignore[attr-defined]
        proc = subprocess.Popen(
            convert_cmd(src, out, 1), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        while proc.poll() is None and not ready(out):
            time.sleep(0.0005)
        finished = proc.poll() is not None
        if not finished:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        state = sorted(p.name for p in out.iterdir()) if out.exists() else []
        seen = rows(out) if out.exists() else "no folder"
        if isinstance(seen, dict):
            between = "loads complete" if seen == ref_rows else "PARTIAL"
        else:
            between = f"refused ({seen})"
        num_proc = 1 + k % 2
        rerun = subprocess.run(convert_cmd(src, out, num_proc), capture_output=True, text=True)
        same = rerun.returncode == 0 and hashes(out) == ref
        ok = same and between != "PARTIAL"
        failures += not ok
        print(
            f"kill {k:2d} at {what}{' (run had finished)' if finished else ''}: left "
            f"{state or 'nothing'}; load_dataset {between}; rerun --num-proc {num_proc}: "
            f"{'identical' if same else 'DIFFERENT: ' + rerun.stderr[-300:]}",
            flush=True,
        )
    args.points = len(milestones)
    print(f"{args.points - failures}/{args.points} kill points recovered to identical content")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
