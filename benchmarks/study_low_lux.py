"""Why does (or doesn't) fusion beat RGB-only at low lux on the synthetic world?

A small study behind the demo's Table IV, run on CPU: synthesise a mini-TOMD,
convert it, train each model for several seeds and report the test IoU per
illumination level as mean ± standard deviation over seeds. Two diagnostics
separate the world from the model:

- ``dmf_none_dd_dd`` (dense depth only) says how strong a cue depth is in the
  world at all (on TOMD, depth alone beats RGB: paper Table IV (d));
- each two-input model is evaluated a second time with Input 2 taken from
  another frame of the batch (``in2 shuffled``): if the IoU does not drop, the
  model does not use its second input.

World options (``--beams``, ``--trail-depth``, ``--sequences``, ``--duration``)
let the same study run on a world where depth is a stronger cue.

    python benchmarks/study_low_lux.py [--seeds 0,1] [--beams 32] [--trail-depth 0.05]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

DEFAULT_MODELS = "dmf_none_rgb_rgb,dmf_none_dd_dd,dmf_early_rgdd_rgdd,dmf_mixed_rgb_rgdd"
LEVELS = ("overall", "low", "medium", "high")


def _world(out: Path, args: argparse.Namespace) -> Path:
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = replace(
        SynthConfig(seed=args.world_seed),
        sequences=args.sequences,
        duration_s=args.duration,
        lidar_beams=args.beams,
        trail_depth_m=args.trail_depth,
    ).validated()
    write_synth(out, cfg, SynthOptions(formats=("bag",), overwrite=True), progress=False)
    repo = out / "tomd"
    convert([out / "bags"], repo, ConvertOptions(configs=("annotated",), progress=False))
    return repo


def _ious(res: dict[str, Any]) -> dict[str, float]:
    out = {"overall": 100 * float(res["overall"]["iou"])}
    for level in LEVELS[1:]:
        got = res["by_illumination"].get(level)
        out[level] = float("nan") if got is None else 100 * float(got["iou"])
    out["low_frames"] = float(res["by_illumination"].get("low", {}).get("frames", 0))
    return out


def _shuffle_input2(model: Any) -> None:
    """From now on, Input 2 of each sample comes from the next sample of the batch."""
    import torch

    inner = model.forward_features

    def shuffled(inputs: Any) -> Any:
        moved = dict(inputs)
        moved[model.input2] = torch.roll(inputs[model.input2], 1, dims=0)
        return inner(moved)

    model.forward_features = shuffled


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default=DEFAULT_MODELS, help=f"default {DEFAULT_MODELS}")
    ap.add_argument("--seeds", default="0,1", help="training seeds (default 0,1)")
    ap.add_argument("--world-seed", type=int, default=0, help="world seed (default 0)")
    ap.add_argument("--sequences", type=int, default=6, help="default 6 (two per light regime)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per sequence")
    ap.add_argument("--beams", type=int, default=32, help="LiDAR beams (default 32, as the demo)")
    ap.add_argument("--trail-depth", type=float, default=0.05, help="trail depth (m)")
    ap.add_argument("--epochs", type=int, default=10, help="default 10 (as the demo)")
    ap.add_argument("--size", default="160x96", help="training resolution WxH (as the demo)")
    ap.add_argument("--out", type=Path, help="keep the world and runs here")
    args = ap.parse_args()

    import datasets

    from model_zoo.benchmark import TrainConfig, evaluate_model, train

    datasets.disable_progress_bars()
    w, h = (int(v) for v in args.size.lower().split("x"))
    seeds = [int(s) for s in args.seeds.split(",")]
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    with tempfile.TemporaryDirectory(prefix="tomd-study-") as tmp:
        root = args.out or Path(tmp)
        t0 = time.perf_counter()
        repo = _world(root / "world", args)
        print(
            f"world: {args.sequences} sequences x {args.duration:g} s, {args.beams} beams, "
            f"trail {args.trail_depth:g} m deep ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
        rows: dict[str, list[dict[str, float]]] = {}
        for name in models:
            for seed in seeds:
                t1 = time.perf_counter()
                run = train(
                    TrainConfig(
                        model=name,
                        data=str(repo),
                        out=root / "runs" / f"{name}-{seed}",
                        size=(w, h),
                        tiny=True,
                        epochs=args.epochs,
                        batch_size=8,
                        lr=0.01,
                        seed=seed,
                        progress=False,
                    )
                )
                res = _ious(evaluate_model(run.model, str(repo), input_size=(w, h), progress=False))
                rows.setdefault(name, []).append(res)
                line = f"{name} seed {seed}: " + ", ".join(f"{k} {res[k]:.2f}" for k in LEVELS)
                if getattr(run.model, "input2", None) not in (None, run.model.input1):
                    _shuffle_input2(run.model)
                    sh = _ious(
                        evaluate_model(run.model, str(repo), input_size=(w, h), progress=False)
                    )
                    rows.setdefault(f"{name} (in2 shuffled)", []).append(sh)
                    line += " | in2 shuffled: " + ", ".join(f"{k} {sh[k]:.2f}" for k in LEVELS)
                print(f"{line} ({time.perf_counter() - t1:.0f} s)", flush=True)
        low_frames = int(next(iter(rows.values()))[0]["low_frames"])
        print()
        print(
            f"Test IoU (%), mean ± sd over seeds {args.seeds}; "
            f"{low_frames} low-lux test frames; {time.perf_counter() - t0:.0f} s in all"
        )
        print("| model | " + " | ".join(LEVELS) + " |")
        print("|---|" + "---|" * len(LEVELS))
        for name, rs in rows.items():
            cells = []
            for k in LEVELS:
                v = [r[k] for r in rs]
                sd = statistics.stdev(v) if len(v) > 1 else 0.0
                cells.append(f"{statistics.fmean(v):.2f} ± {sd:.2f}")
            print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
