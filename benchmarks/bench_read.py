"""Bag read throughput and peak memory: tomd's BagSource against a bare rosbags loop.

Writes a ROS1 bag of full-size frames (128×2048 Ouster clouds, 1920×1080 bgra8
left+right images, plus IMU/lux/GNSS/cmd_vel at their rates), then reads it:

- baseline: ``AnyReader.messages()`` + ``deserialize`` of every message, touching
  each cloud's and image's data (what anyone would write by hand);
- ours: ``BagSource.samples()`` + ``Sample.value()`` for every sample (structured
  cloud view from the message's fields, image converted to RGB);
- ours, frames: ``assemble_frames`` over the bag (what conversion does).

Each in the same process, median of ``--repeat`` runs; MB/s over the bag size and
frames/s. Then peak RSS of ``assemble_frames`` over a bag 1× and 4× as long, each
in a fresh subprocess.

    python benchmarks/bench_read.py            # 20 frames, 1x/4x memory check
    python benchmarks/bench_read.py --quick    # small images, for a smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MS = 1_000_000
T0 = 1_718_359_200_000_000_000


def write_bag(path: Path, frames: int, beams: int, cols: int, w: int, h: int, lz4: bool) -> None:
    from tomd_datasets.sources import OUSTER_DTYPE, GnssFix, ImuReading, Stream, Twist
    from tomd_datasets.synth.writers import BagSink

    rng = np.random.default_rng(0)
    cloud = np.zeros((beams, cols), OUSTER_DTYPE)
    cloud["x"] = rng.uniform(-50, 50, (beams, cols))
    cloud["y"] = rng.uniform(-50, 50, (beams, cols))
    cloud["z"] = rng.uniform(-2, 5, (beams, cols))
    cloud["intensity"] = rng.uniform(0, 1000, (beams, cols))
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    with BagSink(path, compression="lz4" if lz4 else "none") as sink:
        for k in range(frames):
            t = T0 + k * 100 * MS
            events = [(t, Stream.LIDAR, cloud), (t + 3 * MS, Stream.LEFT, img)]
            events.append((t + 3 * MS, Stream.RIGHT, img))
            events += [
                (t + j * 2_500_000, Stream.IMU, ImuReading((0, 0, 0, 1), (0, 0, 0), (0, 0, 9.81)))
                for j in range(40)
            ]
            events.append((t + 5 * MS, Stream.LUX, 1000.0))
            events.append((t + 6 * MS, Stream.GNSS, GnssFix(54.7, -1.5, 60, 2, (0.0,) * 9, 2)))
            events.append((t + 7 * MS, Stream.CMD_VEL, Twist((0.2, 0, 0), (0, 0, 0))))
            for ev in sorted(events, key=lambda e: e[0]):
                sink.write(*ev)


def bare_loop(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            data = getattr(msg, "data", None)
            if isinstance(data, np.ndarray):
                n += int(data.flat[-1])  # touch the payload
            n += 1
    return n


def ours_samples(path: Path) -> int:
    from tomd_datasets.sources.rosbag import BagSource

    n = 0
    with BagSource([path]) as src:
        for s in src.samples():
            v = s.value()
            if isinstance(v, np.ndarray):
                n += int(v.flat[-1])
            n += 1
    return n


def ours_frames(path: Path) -> int:
    from tomd_datasets.frames import assemble_frames
    from tomd_datasets.sources.rosbag import BagSource

    with BagSource([path]) as src:
        return sum(1 for _ in assemble_frames(src, "bench"))


def timed(fn, path: Path, repeat: int) -> tuple[float, int]:
    times = []
    out = 0
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(path)
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def _hwm_kib() -> int:
    """Peak RSS of this process (VmHWM; unlike ru_maxrss it is not inherited over exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def peak_rss_child(path: str) -> None:
    from tomd_datasets.frames import assemble_frames
    from tomd_datasets.sources.rosbag import BagSource

    base = _hwm_kib()
    n = 0
    with BagSource([Path(path)]) as src:
        for f in assemble_frames(src, "bench"):
            n += int(f.left.flat[-1] >= 0)
    print(json.dumps({"frames": n, "base_kib": base, "peak_kib": _hwm_kib()}))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--frames", type=int, default=20, help="LiDAR frames in the 1x bag (default 20)"
    )
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per reader (median)")
    ap.add_argument("--quick", action="store_true", help="320x180 images, 32x512 clouds")
    ap.add_argument("--lz4", action="store_true", help="lz4-compressed chunks")
    ap.add_argument("--no-memory", action="store_true", help="skip the 1x/4x memory check")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        peak_rss_child(args.child)
        return
    beams, cols, w, h = (32, 512, 320, 180) if args.quick else (128, 2048, 1920, 1080)
    with tempfile.TemporaryDirectory(prefix="tomd-bench-", dir=os.environ.get("TMPDIR")) as tmp:
        bag = Path(tmp) / "bench.bag"
        write_bag(bag, args.frames, beams, cols, w, h, args.lz4)
        size_mb = bag.stat().st_size / 1e6
        print(
            f"bag: {args.frames} frames, clouds {beams}x{cols}, images {w}x{h} bgra8, "
            f"{'lz4' if args.lz4 else 'uncompressed'}, {size_mb:.0f} MB"
        )
        ours_samples(bag)  # warm the page cache and imports
        t_bare, n_bare = timed(bare_loop, bag, args.repeat)
        t_ours, n_ours = timed(ours_samples, bag, args.repeat)
        t_frames, n_frames = timed(ours_frames, bag, args.repeat)
        print(
            f"bare rosbags loop : {t_bare * 1e3:8.1f} ms  {size_mb / t_bare:7.0f} MB/s  "
            f"{args.frames / t_bare:6.1f} frames/s"
        )
        print(
            f"BagSource samples : {t_ours * 1e3:8.1f} ms  {size_mb / t_ours:7.0f} MB/s  "
            f"{args.frames / t_ours:6.1f} frames/s  ratio {t_bare / t_ours:.2f}x of bare"
        )
        print(
            f"assemble_frames   : {t_frames * 1e3:8.1f} ms  {size_mb / t_frames:7.0f} MB/s  "
            f"{n_frames / t_frames:6.1f} frames/s  ratio {t_bare / t_frames:.2f}x of bare"
        )
        assert n_frames == args.frames, (n_frames, args.frames)
        del n_bare, n_ours
        if args.no_memory:
            return
        long_bag = Path(tmp) / "bench4x.bag"
        write_bag(long_bag, args.frames * 4, beams, cols, w, h, args.lz4)
        peaks = {}
        for label, p in (("1x", bag), ("4x", long_bag)):
            out = subprocess.run(
                [sys.executable, __file__, "--child", str(p)],
                check=True,
                capture_output=True,
                text=True,
            )
            peaks[label] = json.loads(out.stdout.strip().splitlines()[-1])
        for label, r in peaks.items():
            print(
                f"peak RSS {label}: {r['peak_kib'] / 1024:7.1f} MiB over {r['frames']} frames "
                f"(after imports {r['base_kib'] / 1024:.1f} MiB)"
            )
        ratio = peaks["4x"]["peak_kib"] / peaks["1x"]["peak_kib"]
        print(f"peak RSS 4x / 1x: {ratio:.2f} (flat = 1.0)")


if __name__ == "__main__":
    main()
