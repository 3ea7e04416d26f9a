"""Peak memory of ``tomd convert`` on a bag 1x and 4x as long: it should stay flat.

Each conversion runs in a fresh subprocess that reports its own ``VmHWM`` (peak
resident set) and peak ``RssAnon`` (heap, without the file-backed pages of
memory-mapped Arrow and Parquet files), as ``_util.peak_rss_of_child`` measures. One sequence of 320x180
images and a 32x512 LiDAR, ``--seconds`` long (default 32, so that the 1x files already hold full 32-row groups) and four times that.

    python benchmarks/bench_convert_memory.py [--seconds 32]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import peak_rss_of_child

from tomd_datasets.synth.world import SynthConfig
from tomd_datasets.synth.writers import SynthOptions, write_synth

_CHILD = r"""
from tomd_datasets.dataset import ConvertOptions, convert
res = convert([sys.argv[1]], sys.argv[2], ConvertOptions(
    configs=("sequences",), explicit_configs=True, progress=False, window_s=5.0))
result["frames"] = sum(v.num_examples for v in res.info.configs["sequences"].splits.values())
"""


def synth(out: Path, seconds: float) -> Path:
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
    return peak_rss_of_child(_CHILD, [str(bag), str(out)])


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
