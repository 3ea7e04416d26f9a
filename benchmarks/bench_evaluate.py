"""Evaluation throughput: frames/s of ``evaluate_model`` and of the metric itself.

Measures, on a converted repository's test split (``--data``, e.g. the demo's
``tomd-demo/tomd``; without it a small synthetic set is made first):

* end-to-end frames/s of :func:`model_zoo.benchmark.evaluate_model` (decoding,
  model, upsampling to the stored size, confusion counts), wall clock, for the
  demo's two tiny models at the demo's input size, with random weights (speed
  does not depend on them), and the model-only frames/s the result records;
* the baseline in the same process: decoding the same frames only (what any
  evaluation must pay), and the ratio evaluation / decoding;
* the metric alone: :func:`confusion` on a 1920×1080 mask pair against a
  ``numpy.bincount`` confusion matrix (the usual implementation), median ms.

Usage::

    python benchmarks/bench_evaluate.py --data tomd-demo/tomd
    python benchmarks/bench_evaluate.py --quick          # a small synthetic set
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _util import median_ms

MODELS = ("dmf_none_rgb_rgb", "dmf_mixed_rgb_rgdd")


def _make_data(root: Path, quick: bool) -> Path:
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = SynthConfig(duration_s=3.0 if quick else 10.0)
    write_synth(root / "synth", cfg, SynthOptions(), progress=False)
    repo = root / "tomd"
    convert([root / "synth" / "bags"], repo, ConvertOptions(configs=("annotated",), progress=False))
    return repo


def _decode_only(data: Path, keys: tuple[str, ...], size: tuple[int, int]) -> float:
    from tomd_datasets.dataset import load

    native = load(data, "annotated", split="test", modalities=())
    view = load(data, "annotated", split="test", size=size, modalities=keys)
    t = time.perf_counter()
    for i in range(len(native)):
        native[i]
        view[i]
    return len(native) / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--data", type=Path, help="converted repository (default: synthesise one)")
    p.add_argument("--size", default="160x96", help="model input WxH (default 160x96)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="small synthetic set")
    p.add_argument("--json", type=Path, help="write the figures here")
    args = p.parse_args()

    import numpy as np
    import torch

    import model_zoo
    from model_zoo.benchmark import confusion, evaluate_model

    torch.set_num_threads(args.threads)
    w, h = (int(x) for x in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or _make_data(Path(tmp), args.quick)
        report: dict[str, Any] = {"data": str(data), "size": [w, h], "threads": args.threads}
        for name in MODELS:
            spec = model_zoo.get_model_spec(name)
            torch.manual_seed(0)
            model = model_zoo.create_model(name, **spec.tiny_kwargs).eval()
            evaluate_model(
                model,
                data,
                input_size=(w, h),
                batch_size=args.batch_size,
                progress=False,
                limit=args.batch_size,
            )
            t = time.perf_counter()
            res = evaluate_model(
                model, data, input_size=(w, h), batch_size=args.batch_size, progress=False
            )
            wall = time.perf_counter() - t
            frames = res["dataset"]["frames"]
            decode = _decode_only(data, tuple(spec.inputs), (w, h))
            report[name] = {
                "frames": frames,
                "evaluate_fps": frames / wall,
                "model_fps": res["speed"]["fps"],
                "decode_only_fps": decode,
                "ratio_evaluate_vs_decode": (frames / wall) / decode,
            }
            print(
                f"{name:20s} {frames} frames at {w}x{h} (scored at "
                f"{res['dataset']['resolution'][0]}x{res['dataset']['resolution'][1]}): "
                f"evaluate {frames / wall:6.1f} frames/s, model only {res['speed']['fps']:6.1f}, "
                f"decode only (baseline) {decode:6.1f}; evaluate/decode = {(frames / wall) / decode:.2f}"
            )

    rng = np.random.default_rng(0)
    gt = rng.integers(0, 2, (1080, 1920))
    pred = rng.integers(0, 2, (1080, 1920))
    gt_t, pred_t = torch.from_numpy(gt), torch.from_numpy(pred)
    ours = median_ms(lambda: confusion(pred_t, gt_t), 10)
    base = median_ms(lambda: np.bincount(2 * gt.ravel() + pred.ravel(), minlength=4), 10)
    report["metric_ms_1080p"] = {"confusion": ours, "numpy_bincount": base, "ratio": ours / base}
    print(
        f"metric on a 1920x1080 pair: confusion {ours:.2f} ms, numpy bincount (baseline) {base:.2f} ms; ratio {ours / base:.2f}"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
