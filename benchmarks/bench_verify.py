"""What verifying a repository's files costs: seconds per GB of size + sha256 checks.

``tomd convert --publish`` checks every shard file against its report, and
``tomd push`` every file against ``tomd_info.json`` (sizes only with
``--no-verify``), before anything is published or uploaded. On a realistic
repository (the full-size recording, e.g. ``tomd synth OUT --sequences 1
--duration 3 --image-size 1920x1080 --lidar 128x2048 --format released``),
this script

1. converts the released layout with ``--shard 0/1`` (shards run, nothing
   published) in this process, timing it: the cost the verification adds to;
2. times, over the staged shard files, a plain read of every byte (1 MiB
   reads, no hashing: the floor any check that reads the bytes pays), then
   the publish step's verification with 1 thread and with the default
   threads, each with the page cache warm (as right after a conversion) and
   cold (pages evicted with ``posix_fadvise(DONTNEED)``, as on a node that did
   not write the files);
3. publishes, then times ``tomd push``'s local check (sizes + sha256, and
   sizes only as with ``--no-verify``) with no upload.

Prints the median of ``--repeats`` runs per measurement as seconds per GB
(10^9 bytes) and as ratios against the plain read and the conversion.

    python benchmarks/bench_verify.py --synth DIR [--repeats 5] [--window 0.5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from tomd_datasets.dataset import ConvertOptions, convert, schema
from tomd_datasets.dataset._integrity import Recorded, find_mismatches, hash_workers
from tomd_datasets.dataset.export import publish_only
from tomd_datasets.dataset.hub import _check_local
from tomd_datasets.dataset.publish import find_work
from tomd_datasets.dataset.shard import read_report, shard_files

_CHUNK = 1 << 20


def _evict(paths: list[Path]) -> None:
    """Drop the files' pages from the page cache (clean pages only: sync first)."""
    os.sync()
    for p in paths:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def _read_all(paths: list[Path]) -> None:
    buf = bytearray(_CHUNK)
    view = memoryview(buf)
    for p in paths:
        with p.open("rb", buffering=0) as f:
            while f.readinto(view):
                pass


def _median_s(fn: Callable[[], Any], repeats: int, cold: list[Path] | None) -> float:
    times = []
    fn()  # warm-up (and the warm cache)
    for _ in range(repeats):
        if cold is not None:
            _evict(cold)
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _staged_files(work: Path, shards: int) -> list[Recorded]:
    out: list[Recorded] = []
    for i in range(shards):
        data = read_report(work, i)
        assert data is not None, f"shard {i} has no report"
        out.extend(shard_files(work, data.pieces))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", type=Path, required=True, help="a full-size tomd synth output")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--window", type=float, default=0.5, help="shard window (s)")
    args = ap.parse_args()
    results: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-verify-") as tmp_s:
        out = Path(tmp_s) / "tomd"
        # one sequence has one illumination level: the other lux splits are left out
        opts = ConvertOptions(
            window_s=args.window, shard=(0, 1), empty_splits="omit", progress=False
        )
        t = time.perf_counter()
        cpu = time.process_time()
        res = convert([args.synth / "TOMD"], out, opts)
        results["convert_wall_s"] = time.perf_counter() - t
        results["convert_cpu_s"] = time.process_time() - cpu
        work = find_work(out)
        files = _staged_files(work, res.shards_run)
        paths = [f.path for f in files if f.path is not None]
        nbytes = sum(f.size for f in files)
        gb = nbytes / 1e9
        print(
            f"repository: {len(files)} files, {nbytes / 1e6:.1f} MB, {res.shards_run} shards; "
            f"conversion {results['convert_wall_s']:.1f} s wall, "
            f"{results['convert_cpu_s']:.1f} s CPU",
            flush=True,
        )
        threads = hash_workers()
        for cache, cold in (("warm", None), ("cold", paths)):
            results[f"read {cache}"] = _median_s(lambda: _read_all(paths), args.repeats, cold)
            for n in sorted({1, threads}):
                results[f"verify {n} thread(s) {cache}"] = _median_s(
                    partial(find_mismatches, files, workers=n), args.repeats, cold
                )
        publish_only(out)
        published = [out / f.rel for f in files]
        results["push check warm"] = _median_s(lambda: _check_local(out), args.repeats, None)
        results["push check cold"] = _median_s(lambda: _check_local(out), args.repeats, published)
        results["push --no-verify"] = _median_s(
            lambda: _check_local(out, verify=False), args.repeats, None
        )
        assert not find_mismatches(
            [Recorded(f.rel, out / f.rel, f.size, f.sha256) for f in files]
        ), "the published files differ from their reports"
        results["bytes"] = nbytes
    conv = results["convert_wall_s"]
    print(f"{'measurement':32s} {'s':>8s} {'s/GB':>8s} {'x read':>7s} {'% of conversion':>16s}")
    for key, s in results.items():
        if key.startswith(("convert", "bytes")):
            continue
        cache = "cold" if key.endswith("cold") else "warm"
        base = results[f"read {cache}"]
        print(f"{key:32s} {s:8.3f} {s / gb:8.2f} {s / base:7.2f} {100 * s / conv:15.1f}%")
    print(f"(threads by default: {threads}; {os.cpu_count()} CPUs; GB = 1e9 bytes)")
    print(json.dumps({"schema": schema.FORMAT_VERSION, **results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
