"""Peak memory of ``tomd convert`` on a bag 1x and 4x as long: it should stay flat.

Each conversion runs in a fresh subprocess that reports its own ``VmHWM`` (peak
resident set, from ``/proc/self/status``; not ``ru_maxrss``, which a child
inherits across ``exec``) and, sampled every 20 ms by a thread, its peak
``RssAnon`` (heap, without the file-backed pages of memory-mapped Arrow and
Parquet files, which the kernel can drop at will). One sequence of 320x180
images and a 32x512 LiDAR, ``--seconds`` long (default 32, so that the 1x files already hold full 32-row groups) and four times that.

    python benchmarks/bench_convert_memory.py [--seconds 32]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, sys, threading, time
from pathlib import Path

def status(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
    return 0

peak = {"anon": 0}
stop = threading.Event()
def sample():
    while not stop.is_set():
        peak["anon"] = max(peak["anon"], status("RssAnon"))
        time.sleep(0.02)
threading.Thread(target=sample, daemon=True).start()
from tomd_datasets.dataset import ConvertOptions, convert
res = convert([sys.argv[1]], sys.argv[2], ConvertOptions(
    configs=("sequences",), explicit_configs=True, progress=False, window_s=5.0))
stop.set()
n = sum(v.num_examples for v in res.info.configs["sequences"].splits.values())
print(json.dumps({"frames": n, "vmhwm": status("VmHWM"), "rss_anon_peak": peak["anon"]}))
"""


def synth(out: Path, seconds: float) -> Path:
    from dataclasses import replace

    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = replace(
        SynthConfig(),
        sequences=1,
        duration_s=seconds,
        image_size=(320, 180),
        lidar_beams=32,
        lidar_columns=512,
    )
    write_synth(out, cfg, SynthOptions(jobs=2, formats=("bag",)), progress=False)
    (bag,) = sorted((out / "bags").glob("*.bag"))
    return bag


def measure(bag: Path, out: Path) -> dict[str, int]:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run(
        [sys.executable, "-c", _CHILD, str(bag), str(out)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=32.0, help="length of the 1x bag (s)")
    args = ap.parse_args()
    mib = 1 << 20
    with tempfile.TemporaryDirectory(prefix="tomd-mem-") as tmp:
        results = {}
        for factor in (1, 4):
            bag = synth(Path(tmp) / f"x{factor}", args.seconds * factor)
            r = measure(bag, Path(tmp) / f"out{factor}")
            results[factor] = r
            print(
                f"{factor}x: bag {bag.stat().st_size / mib:7.1f} MiB, {r['frames']:4d} frames, "
                f"peak RSS (VmHWM) {r['vmhwm'] / mib:7.1f} MiB, "
                f"peak RssAnon {r['rss_anon_peak'] / mib:7.1f} MiB"
            )
        ratio = results[4]["vmhwm"] / results[1]["vmhwm"]
        anon = results[4]["rss_anon_peak"] / results[1]["rss_anon_peak"]
        print(f"4x / 1x: VmHWM {ratio:.2f}, RssAnon {anon:.2f} (1.00 = flat)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
