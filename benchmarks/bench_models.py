"""Speed, size and memory of the paper's fusion model against OFF-Net.

Measures, at one input size and batch size, for ``dmf_mixed_rgb_rgdd`` (the
paper's best configuration, RGB + rgD_d) and ``offnet_rgb_dd`` (OFF-Net,
RGB + D_d + K), both in their full paper configuration with random weights:

* frames per second of ``model(inputs)`` in eval mode under
  ``torch.inference_mode()`` (normalisation and, for OFF-Net, the surface
  normal estimation included), and the DMF / OFF-Net ratio — the paper
  reports 25.58 vs 15.65 FPS (ratio 1.63) on an A100;
* parameter counts and forward FLOPs (``torch.utils.flop_counter``);
* peak memory: on CPU the growth of the process's peak RSS
  (``resource.getrusage(...).ru_maxrss``) over its value after imports — each
  model runs in its own subprocess so the figures do not mix (tracemalloc
  does not see torch's allocator); on CUDA ``torch.cuda.max_memory_allocated``.

The paper does not state its input size; the default 360×640 is the ZED X's
1920×1080 at one third. CPU runs always happen; CUDA runs too when
``torch.cuda.is_available()`` (``--device`` picks one).

Usage::

    python benchmarks/bench_models.py            # 360×640, batch 1
    python benchmarks/bench_models.py --quick    # 96×160, 2 iterations: a smoke run
    python benchmarks/bench_models.py --json out.json --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

MODELS = ("dmf_mixed_rgb_rgdd", "offnet_rgb_dd")
PAPER_FPS = {"dmf_mixed_rgb_rgdd": 25.58, "offnet_rgb_dd": 15.65}
# The rig's camera matrix at 1920×1080 (tomd_datasets' default calibration).
RIG_K = ((826.947, 0.0, 1012.73), (0.0, 737.323, 573.967), (0.0, 0.0, 1.0))


def _inputs(
    keys: tuple[str, ...], batch: int, height: int, width: int, device: str
) -> dict[str, Any]:
    import torch

    g = torch.Generator().manual_seed(0)
    out: dict[str, torch.Tensor] = {}
    depth = 1.0 + 80.0 * torch.rand(batch, 1, height, width, generator=g)
    for key in keys:
        if key == "rgb":
            out[key] = torch.randint(
                0, 256, (batch, 3, height, width), generator=g, dtype=torch.uint8
            )
        elif key in ("dense_depth", "sparse_depth"):
            out[key] = depth
        elif key in ("rgd_d", "rgd_s"):
            rg = torch.rand(batch, 2, height, width, generator=g) * 0.5
            out[key] = torch.cat([rg, depth], dim=1)
        elif key == "intrinsics":
            k = torch.tensor(RIG_K)
            k[0] *= width / 1920.0
            k[1] *= height / 1080.0
            k[2, 2] = 1.0
            out[key] = k.expand(batch, 3, 3).contiguous()
    return {key: value.to(device) for key, value in out.items()}


def _max_rss_mib() -> float:
    # Linux reports ru_maxrss in KiB.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(args: argparse.Namespace) -> dict[str, Any]:
    """Measure one model on one device in this process; return the figures."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    import model_zoo

    if args.threads:
        torch.set_num_threads(args.threads)
    device = args.device
    cuda = device == "cuda"
    rss_start = _max_rss_mib()
    torch.manual_seed(0)
    model = model_zoo.create_model(args.worker).eval().to(device)
    params = sum(p.numel() for p in model.parameters())
    rss_model = _max_rss_mib()
    inputs = _inputs(model.required_inputs, args.batch, args.height, args.width, device)

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize()

    with torch.inference_mode():
        counter = FlopCounterMode(display=False)
        with counter:
            model(inputs)  # first call: also the FLOP count
        for _ in range(max(args.warmup - 1, 0)):
            model(inputs)
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        sync()
        times = []
        for _ in range(args.iters):
            start = time.perf_counter()
            model(inputs)
            sync()
            times.append(time.perf_counter() - start)
    mean = sum(times) / len(times)
    result: dict[str, Any] = {
        "model": args.worker,
        "device": device if not cuda else f"cuda ({torch.cuda.get_device_name()})",
        "threads": torch.get_num_threads(),
        "input": [args.batch, args.height, args.width],
        "params": params,
        "gflops": counter.get_total_flops() / 1e9,
        "ms_per_batch_mean": mean * 1e3,
        "ms_per_batch_min": min(times) * 1e3,
        "fps": args.batch / mean,
        "iters": args.iters,
        "peak_rss_mib": _max_rss_mib(),
        "rss_growth_model_mib": rss_model - rss_start,
        "rss_growth_total_mib": _max_rss_mib() - rss_start,
    }
    if cuda:
        result["cuda_peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
    return result


def run_in_subprocess(name: str, device: str, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        name,
        "--device",
        device,
        "--height",
        str(args.height),
        "--width",
        str(args.width),
        "--batch",
        str(args.batch),
        "--iters",
        str(args.iters),
        "--warmup",
        str(args.warmup),
        "--threads",
        str(args.threads or 0),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, env=os.environ.copy())
    if done.returncode != 0:
        raise SystemExit(f"benchmark of {name} on {device} failed:\n{done.stderr}")
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _devices(choice: str) -> list[str]:
    import torch

    has_cuda = torch.cuda.is_available()
    if choice == "cuda" and not has_cuda:
        raise SystemExit("--device cuda: no CUDA device is available")
    if choice == "auto":
        return ["cpu", "cuda"] if has_cuda else ["cpu"]
    return [choice]


def report(results: list[dict[str, Any]]) -> str:
    lines = [
        f"{'model':<20} {'device':<28} {'input':<12} {'params':>12} {'GFLOPs':>8} "
        f"{'ms/batch':>9} {'FPS':>7} {'peak mem MiB':>13}"
    ]
    for r in results:
        b, h, w = r["input"]
        memory = r.get("cuda_peak_mib", r["rss_growth_total_mib"])
        lines.append(
            f"{r['model']:<20} {r['device'][:28]:<28} {f'{b}x{h}x{w}':<12} {r['params']:>12,} "
            f"{r['gflops']:>8.1f} {r['ms_per_batch_mean']:>9.1f} {r['fps']:>7.2f} {memory:>13.0f}"
        )
    by_device: dict[str, dict[str, float]] = {}
    for r in results:
        by_device.setdefault(r["device"], {})[r["model"]] = r["fps"]
    paper = PAPER_FPS["dmf_mixed_rgb_rgdd"] / PAPER_FPS["offnet_rgb_dd"]
    for device, fps in by_device.items():
        if set(MODELS) <= set(fps):
            ratio = fps["dmf_mixed_rgb_rgdd"] / fps["offnet_rgb_dd"]
            lines.append(
                f"FPS ratio DMF / OFF-Net on {device}: {ratio:.2f} (paper, A100: {paper:.2f})"
            )
    lines.append(
        "peak mem: CPU = growth of peak RSS over the post-import baseline (model + activations); "
        "CUDA = torch.cuda.max_memory_allocated during the timed runs"
    )
    return "\n".join(lines)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=(
            "Frames/s, parameters, FLOPs and peak memory of the paper's DMF (RGB + rgD_d) and of "
            "OFF-Net at the same input size, on CPU (and CUDA when available)."
        )
    )
    parser.add_argument("--quick", action="store_true", help="96x160, 1 warm-up, 2 iterations")
    parser.add_argument("--height", type=int, default=360, help="input height (default 360)")
    parser.add_argument("--width", type=int, default=640, help="input width (default 640)")
    parser.add_argument("--batch", type=int, default=1, help="batch size (default 1)")
    parser.add_argument("--iters", type=int, default=5, help="timed iterations (default 5)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed first calls (default 1)")
    parser.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default="auto",
        help="default: cpu, and cuda if present",
    )
    parser.add_argument(
        "--threads", type=int, default=0, help="torch CPU threads (default: torch's)"
    )
    parser.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    parser.add_argument("--json", type=Path, help="also write the results as JSON here")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.quick:
        args.height, args.width, args.iters, args.warmup = 96, 160, 2, 1
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    results = []
    for device in _devices(args.device):
        for name in args.models:
            results.append(run_in_subprocess(name, device, args))
            print(f"measured {name} on {device}", file=sys.stderr, flush=True)
    print(report(results))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
