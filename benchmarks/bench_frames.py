"""Frame assembly over a whole synthetic sequence: frames/s, bag and released layout.

Synthesises one sequence (default: 30 s at 10 Hz, 320×180 images, 32×512 LiDAR,
400 Hz IMU) as a ROS1 bag and as the released layout, then times, in the same
process and median of ``--repeat`` runs:

- baseline: reading every sample of the source and decoding it (no matching);
- ``assemble_frames``: the LiDAR-clock assembly with the default tolerances.

    python benchmarks/bench_frames.py [--duration 30] [--full-size]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def read_all(spec) -> int:
    from tomd_datasets.sources import open_source

    n = 0
    with open_source(spec) as src:
        for s in src.samples():
            s.value()
            n += 1
    return n


def assemble(spec) -> int:
    from tomd_datasets.frames import FrameReport, assemble_frames
    from tomd_datasets.sources import open_source

    rep = FrameReport(spec.name)
    with open_source(spec) as src:
        n = sum(1 for _ in assemble_frames(src, spec.name, report=rep))
    assert rep.kept + rep.dropped_total == rep.read
    return n


def median_time(fn, spec, repeat: int) -> tuple[float, int]:
    times, out = [], 0
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn(spec)
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=30.0, help="sequence length in s")
    ap.add_argument("--full-size", action="store_true", help="1920x1080 images, 128x2048 LiDAR")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from tomd_datasets.sources import discover_sources
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = SynthConfig(sequences=1, duration_s=args.duration)
    if args.full_size:
        cfg = replace(cfg, image_size=(1920, 1080), lidar_beams=128, lidar_columns=2048)
    with tempfile.TemporaryDirectory(prefix="tomd-bench-frames-") as tmp:
        out = Path(tmp)
        t = time.perf_counter()
        write_synth(out, cfg, SynthOptions(jobs=1), progress=False)
        print(
            f"synth: 1 sequence, {args.duration:.0f} s, {cfg.image_size[0]}x{cfg.image_size[1]}, "
            f"LiDAR {cfg.lidar_beams}x{cfg.lidar_columns}: {time.perf_counter() - t:.1f} s"
        )
        for label, sub in (("bag", "bags"), ("released", "TOMD")):
            spec = discover_sources([out / sub])[0]
            t_read, n_msgs = median_time(read_all, spec, args.repeat)
            t_frames, n_frames = median_time(assemble, spec, args.repeat)
            print(
                f"{label:8s}: read+decode all {n_msgs} samples {t_read * 1e3:7.1f} ms; "
                f"assemble_frames {n_frames} frames {t_frames * 1e3:7.1f} ms = "
                f"{n_frames / t_frames:7.1f} frames/s ({t_read / t_frames:.2f}x of the bare read)"
            )


if __name__ == "__main__":
    main()
