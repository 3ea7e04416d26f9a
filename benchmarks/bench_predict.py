"""Speed and memory of ``tomd predict`` where the robot runs it: on the CPU.

On ROS1 bags written here (an OS1-128 sweep of 128x2048 points, ray-cast by
``_util.ouster_scan``, and a left image, at 10 Hz) and the demo's model (the tiny
``dmf_mixed_rgb_rgdd``: mixed RGB + rgD_d fusion, seeded weights), it measures

* frames/s of ``predict`` with torch eager and with ONNX Runtime (fp32, the graph
  exported before the timed run), at 640x360 and at the ZED X's full 1920x1080
  (the camera's size; the model reads the image at its own size), and their
  ratio, in one run; the real-time factor against the LiDAR's 10 Hz; where the
  time of one frame goes (``predict.json``'s per-stage medians: read, D_s, D_d,
  model inputs, model, outputs); and the model's cost next to D_d's completion;
* with ``--int8``: ONNX Runtime's static int8 quantisation (QDQ, calibrated on the
  first half of the frames' own inputs), its speed, and how far its masks move
  from fp32's on the other half (IoU of the two);
* peak memory of ``tomd predict`` (with ``--recording``) on a recording 1x and 4x
  as long: each run in a fresh subprocess that reports its own ``VmHWM`` (peak
  resident set) and peak ``RssAnon`` (``_util.peak_rss_of_child``). The 1x run is 50 frames: libx264 holds up to its lookahead (40
  frames by default) for the overlay video, so the resident set rises over the
  first ~50 frames and is flat after (it is flat from the start with
  ``--no-overlay``).

frames/s is the steady rate (1 / the median frame's summed stage times); the
report's whole-loop rate, first-frame warm-up included, is printed beside it.

With ``--pipelined``, at 640x360 only: ``predict`` sequential (``pipeline=False``)
and pipelined (the default) in the same run, for torch eager, ONNX Runtime fp32 and
int8 (static, calibrated as ``--int8``), and the model's own cost knobs as variants
of the pipelined run (torch: channels_last, torch.compile, 1 thread; ONNX Runtime:
graph optimisation levels, 1 thread, intra-op spinning on and off). The rate there
is the steady throughput: frames over the time between the model finishing frame 2
and the last (stage times overlap, so their sum is no rate); the real-time factor
is against the 10 Hz LiDAR; every run's mask files are compared, byte for byte, with
the sequential run of its backend; peak memory is ``tomd predict`` (with
``--recording``) in a fresh process, 1x and 4x as long, both ways.

Usage::

    python benchmarks/bench_predict.py --threads 2            # the README's figures
    python benchmarks/bench_predict.py --quick                # a smoke run
    python benchmarks/bench_predict.py --int8 --json out.json
    python benchmarks/bench_predict.py --pipelined --threads 2  # sequential vs pipelined
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import model_zoo
from model_zoo import from_pretrained
from model_zoo.export import export_onnx
from model_zoo.predict import PredictConfig, RuntimeOptions, predict
from tomd_datasets.labels import load_mask
from tomd_datasets.sources import OUSTER_DTYPE, Stream
from tomd_datasets.synth.writers import BagSink

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import ouster_scan, peak_rss_of_child

MODEL = "dmf_mixed_rgb_rgdd"
SIZES = ((640, 360), (1920, 1080))
STAGES = ("read", "sparse_depth", "dense_depth", "inputs", "model", "write")

_CHILD = r"""
import torch
torch.set_num_threads(int(sys.argv[1]))
from model_zoo.cli import main
result["rc"] = main(sys.argv[2:])
"""


def write_bag(path: Path, frames: int, size: tuple[int, int]) -> Path:
    """``frames`` sweeps at 10 Hz, each with a left image of ``size`` 2 ms later."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx * 255 // w, yy * 255 // h, (xx + yy) * 255 // (w + h)], -1)
    rng = np.random.default_rng(0)
    t0 = 1_718_359_200_000_000_000
    with BagSink(path, image_encoding="bgr8") as sink:
        for k in range(frames):
            pts = ouster_scan(seed=k).reshape(128, 2048, 3)
            cloud = np.zeros((128, 2048), OUSTER_DTYPE)
            cloud["x"], cloud["y"], cloud["z"] = pts[..., 0], pts[..., 1], pts[..., 2]
            cloud["ring"] = np.arange(128)[:, None]
            cloud["range"] = (np.linalg.norm(pts, axis=-1) * 1000).astype(np.uint32)
            t = t0 + k * 100_000_000
            sink.write(t, Stream.LIDAR, cloud)
            noise = rng.integers(-12, 13, base.shape)
            sink.write(t + 2_000_000, Stream.LEFT, np.clip(base + noise, 0, 255).astype(np.uint8))
    return path


def make_weights(out: Path) -> Path:
    torch.manual_seed(0)
    kwargs = dict(model_zoo.get_model_spec(MODEL).tiny_kwargs)
    model_zoo.create_model(MODEL, **kwargs).save_pretrained(out)
    return out


def _summary(report: Any) -> dict[str, Any]:
    d = report.to_dict()
    lat = {s: d["latency"][s]["median_ms"] for s in (*STAGES, "frame")}
    return {
        "frames": d["frames"],
        "loop_fps": d["fps"],
        "fps": 1000.0 / lat["frame"],
        "realtime_factor": 1000.0 / lat["frame"] / 10.0,
        "median_ms": lat,
        "backend": d["model"]["backend"],
    }


def _masks(folder: Path) -> dict[str, np.ndarray]:
    return {p.name: load_mask(p) for p in sorted(folder.rglob("*.png"))}


def _iou(a: dict[str, np.ndarray], b: dict[str, np.ndarray], keys: list[str]) -> float:
    inter = sum(int((a[k] & b[k]).sum()) for k in keys)
    union = sum(int((a[k] | b[k]).sum()) for k in keys)
    return inter / union if union else 1.0


def quantise(fp32: Path, out: Path, feeds: list[dict[str, np.ndarray]]) -> Path:
    """ONNX Runtime static int8 (QDQ, per-channel weights), calibrated on ``feeds``."""
    # only with --int8: the quantisation tools are not needed otherwise
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):  # type: ignore[misc]
        def __init__(self) -> None:
            self.it = iter(feeds)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.it, None)

    pre = out.with_name("model.pre.onnx")
    with contextlib.chdir(out.parent):  # its shape inference leaves files in the cwd on failure
        quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
        quantize_static(
            str(pre),
            str(out),
            Reader(),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
        )
    return out


def speed(work: Path, frames: int, size: tuple[int, int], int8: bool) -> dict[str, Any]:
    w, h = size
    bag = write_bag(work / f"speed-{w}x{h}.bag", frames, size)
    weights = work / "model"
    seen: list[Any] = []

    def run(name: str, weights_arg: str, **kw: Any) -> Any:
        cfg = PredictConfig(
            sources=(bag,),
            weights=weights_arg,
            out=work / f"out-{w}x{h}-{name}",
            scale_calibration=True,
            progress=False,
            **kw,
        )
        return predict(cfg, on_frame=seen.append if name == "torch" else None)

    res: dict[str, Any] = {"size": [w, h]}
    res["torch"] = _summary(run("torch", str(weights), backend="torch"))
    onnx = work / f"model-{w}x{h}.onnx"
    export_onnx(from_pretrained(weights), seen[0].inputs, onnx)
    res["onnx_fp32"] = _summary(run("onnx", str(onnx)))
    res["onnx_over_torch"] = res["onnx_fp32"]["fps"] / res["torch"]["fps"]
    torch_masks = _masks(work / f"out-{w}x{h}-torch" / "masks")
    onnx_masks = _masks(work / f"out-{w}x{h}-onnx" / "masks")
    keys = sorted(torch_masks)
    res["onnx_vs_torch_iou"] = _iou(torch_masks, onnx_masks, keys)
    if int8:
        half = len(seen) // 2
        feeds = [{k: v.numpy() for k, v in f.inputs.items()} for f in seen[:half]]
        q = quantise(onnx, work / f"model-{w}x{h}.int8.onnx", feeds)
        res["onnx_int8"] = _summary(run("int8", str(q)))
        res["int8_over_fp32"] = res["onnx_int8"]["fps"] / res["onnx_fp32"]["fps"]
        int8_masks = _masks(work / f"out-{w}x{h}-int8" / "masks")
        held_out = keys[half:]
        res["int8_vs_fp32_iou_held_out"] = _iou(onnx_masks, int8_masks, held_out)
        res["trail_fraction_fp32"] = float(
            np.mean([onnx_masks[k].mean() for k in held_out]) if held_out else 0.0
        )
    return res


def memory(work: Path, frames: int, threads: int, pipeline: bool = True) -> list[dict[str, Any]]:
    out = []
    for n in (frames, 4 * frames):
        bag = work / f"mem-{n}.bag"
        if not bag.exists():
            write_bag(bag, n, SIZES[0])
        tag = "" if pipeline else "-seq"
        argv = [
            "predict",
            str(bag),
            "--weights",
            str(work / "model"),
            "--out",
            str(work / f"mem-out-{n}{tag}"),
            "--scale-calib",
            "--recording",
            str(work / f"mem-{n}{tag}.mcap"),
            "--quiet",
            *([] if pipeline else ["--no-pipeline"]),
        ]
        start = time.perf_counter()
        got = peak_rss_of_child(_CHILD, [str(threads), *argv])
        if got["rc"] != 0:
            raise SystemExit(f"tomd predict on {bag} exited {got['rc']}")
        out.append(
            {
                "pipeline": pipeline,
                "frames": n,
                "seconds": time.perf_counter() - start,
                "bag_mib": bag.stat().st_size / 2**20,
                "vmhwm_mib": got["vmhwm"] / 2**20,
                "rss_anon_peak_mib": got["rss_anon_peak"] / 2**20,
            }
        )
    return out


#: (name, backend, pipelined, runtime settings): the runs of ``--pipelined``.
VARIANTS: tuple[tuple[str, str, bool, RuntimeOptions], ...] = (
    ("sequential", "torch", False, RuntimeOptions()),
    ("pipelined", "torch", True, RuntimeOptions()),
    ("pipelined, channels_last", "torch", True, RuntimeOptions(channels_last=True)),
    ("pipelined, 1 thread", "torch", True, RuntimeOptions(threads=1)),
    ("pipelined, torch.compile", "torch", True, RuntimeOptions(compile=True)),
    ("sequential", "onnx_fp32", False, RuntimeOptions()),
    ("pipelined", "onnx_fp32", True, RuntimeOptions()),
    ("pipelined, no spinning", "onnx_fp32", True, RuntimeOptions(spin=False)),
    ("pipelined, 1 thread", "onnx_fp32", True, RuntimeOptions(threads=1)),
    ("pipelined, graph basic", "onnx_fp32", True, RuntimeOptions(graph_optimization="basic")),
    ("pipelined, graph extended", "onnx_fp32", True, RuntimeOptions(graph_optimization="extended")),
    ("sequential", "onnx_int8", False, RuntimeOptions()),
    ("pipelined", "onnx_int8", True, RuntimeOptions()),
    ("pipelined, no spinning", "onnx_int8", True, RuntimeOptions(spin=False)),
    ("pipelined, 1 thread", "onnx_int8", True, RuntimeOptions(threads=1)),
)


def _steady_fps(done: list[float]) -> float:
    """Frames per second between the model finishing frame 2 (warm-up, export) and the last."""
    k = min(2, len(done) - 2)
    return (len(done) - 1 - k) / (done[-1] - done[k]) if len(done) > 1 + k >= 1 else 0.0


def _variant(
    bag: Path, out: Path, weights: str, pipeline: bool, runtime: RuntimeOptions, threads: int
) -> dict[str, Any]:
    done: list[float] = []
    try:
        report = predict(
            PredictConfig(
                sources=(bag,),
                weights=weights,
                out=out,
                scale_calibration=True,
                progress=False,
                pipeline=pipeline,
                runtime=runtime,
                backend="torch" if not weights.endswith(".onnx") else None,
            ),
            on_frame=lambda _f: done.append(time.perf_counter()),
        )
    except Exception as err:  # a variant this machine's torch or ORT cannot run: say so
        return {"error": f"{type(err).__name__}: {str(err).splitlines()[0][:200]}"}
    finally:
        torch.set_num_threads(threads)  # a 1-thread variant sets it process-wide
    fps = _steady_fps(done)
    return {
        "frames": report.frames,
        "fps": fps,
        "loop_fps": report.fps,
        "realtime_factor": fps / 10,
    }


def pipelined(work: Path, frames: int, threads: int, memory_frames: int | None) -> dict[str, Any]:
    """``--pipelined``: the variants at 640x360, masks compared, and peak memory both ways."""
    size = SIZES[0]
    bag = write_bag(work / "pipe-640x360.bag", frames, size)
    seen: list[Any] = []
    predict(
        PredictConfig(
            sources=(bag,),
            weights=str(work / "model"),
            out=work / "pipe-inputs",
            progress=False,
            scale_calibration=True,
            overlay=False,
            pipeline=False,
        ),
        on_frame=seen.append,
    )
    fp32 = work / "pipe.onnx"
    export_onnx(from_pretrained(work / "model"), seen[0].inputs, fp32)
    feeds = [{k: v.numpy() for k, v in f.inputs.items()} for f in seen[: max(1, len(seen) // 2)]]
    weights = {
        "torch": str(work / "model"),
        "onnx_fp32": str(fp32),
        "onnx_int8": str(quantise(fp32, work / "pipe.int8.onnx", feeds)),
    }
    runs: list[dict[str, Any]] = []
    reference: dict[str, dict[str, bytes]] = {}
    for i, (name, backend, pipeline, runtime) in enumerate(VARIANTS):
        out = work / f"pipe-out-{i}"
        got = _variant(bag, out, weights[backend], pipeline, runtime, threads)
        masks = {p.name: p.read_bytes() for p in sorted((out / "masks").rglob("*.png"))}
        reference.setdefault(backend, masks)  # each backend's sequential run comes first
        if "error" not in got:
            got["masks_identical"] = masks == reference[backend]
        runs.append({"variant": name, "backend": backend, **got})
    for r in runs:
        base = next(b for b in runs if b["backend"] == r["backend"])
        if "fps" in r and base.get("fps"):
            r["over_sequential"] = r["fps"] / base["fps"]
    mem = []
    if memory_frames:
        for pipeline in (False, True):
            mem += memory(work, memory_frames, threads, pipeline)
    return {"size": list(size), "frames": frames, "runs": runs, "memory": mem}


def render_pipelined(p: dict[str, Any]) -> str:
    w, h = p["size"]
    lines = [f"\n--pipelined: {w}x{h}, {p['frames']} frames (steady frames/s)"]
    lines.append(
        f"  {'backend':<10} {'variant':<26} {'fps':>6} {'RTF@10Hz':>8} {'x seq':>6} "
        f"{'loop fps':>8}  masks"
    )
    for r in p["runs"]:
        if "error" in r:
            lines.append(f"  {r['backend']:<10} {r['variant']:<26} failed: {r['error']}")
            continue
        same = "identical" if r["masks_identical"] else "DIFFER"
        lines.append(
            f"  {r['backend']:<10} {r['variant']:<26} {r['fps']:>6.2f} "
            f"{r['realtime_factor']:>8.2f} {r.get('over_sequential', 0):>6.2f} "
            f"{r['loop_fps']:>8.2f}  {same}"
        )
    for m in p["memory"]:
        way = "pipelined " if m["pipeline"] else "sequential"
        lines.append(
            f"  peak memory, {way} {m['frames']:>4} frames: VmHWM {m['vmhwm_mib']:.0f} MiB, "
            f"peak RssAnon {m['rss_anon_peak_mib']:.0f} MiB ({m['seconds']:.0f} s)"
        )
    return "\n".join(lines)


def render(result: dict[str, Any]) -> str:
    lines = [
        f"tomd predict, {MODEL} (tiny, the demo's), CPU, {result['threads']} threads, "
        f"load at start {result['load']}"
    ]
    for r in result["speed"]:
        w, h = r["size"]
        lines.append(f"\n{w}x{h}, {r['torch']['frames']} frames")
        lines.append(
            f"  {'backend':<10} {'fps':>6} {'loop fps':>8} {'RTF@10Hz':>8}  "
            + " ".join(f"{s:>12}" for s in STAGES)
            + f" {'frame':>8}  (median ms)"
        )
        for key in ("torch", "onnx_fp32", "onnx_int8"):
            if key not in r:
                continue
            s = r[key]
            lines.append(
                f"  {key:<10} {s['fps']:>6.2f} {s['loop_fps']:>8.2f} {s['realtime_factor']:>8.2f}  "
                + " ".join(f"{s['median_ms'][st]:>12.1f}" for st in STAGES)
                + f" {s['median_ms']['frame']:>8.1f}"
            )
        t = r["torch"]["median_ms"]
        lines.append(
            f"  ONNX Runtime / torch: {r['onnx_over_torch']:.2f}x frames/s; masks IoU "
            f"{100 * r['onnx_vs_torch_iou']:.2f} %; model / D_d (torch): "
            f"{t['model'] / t['dense_depth']:.2f}"
        )
        if "onnx_int8" in r:
            lines.append(
                f"  int8 / fp32: {r['int8_over_fp32']:.2f}x frames/s; masks IoU int8 vs fp32 "
                f"(held-out half) {100 * r['int8_vs_fp32_iou_held_out']:.2f} %"
            )
    lines.append("\npeak memory of `tomd predict --recording` (640x360, torch)")
    for m in result["memory"]:
        lines.append(
            f"  {m['frames']:>4} frames ({m['bag_mib']:.0f} MiB bag, {m['seconds']:.0f} s): "
            f"VmHWM {m['vmhwm_mib']:.0f} MiB, peak RssAnon {m['rss_anon_peak_mib']:.0f} MiB"
        )
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    p.add_argument("--frames", type=int, nargs=2, default=(40, 10), metavar=("N360", "N1080"))
    p.add_argument(
        "--memory-frames", type=int, default=50, help="1x length (default 50; 4x is the other)"
    )
    p.add_argument("--int8", action="store_true", help="also ONNX Runtime static int8")
    p.add_argument("--quick", action="store_true", help="4 and 2 frames, no memory runs")
    p.add_argument(
        "--pipelined",
        action="store_true",
        help="only sequential vs pipelined at 640x360, with the cost knobs as variants",
    )
    p.add_argument(
        "--pipelined-frames", type=int, default=60, help="frames of --pipelined (default 60)"
    )
    p.add_argument("--json", type=Path, help="also write the figures here")
    p.add_argument("--work", type=Path, help="keep the bags and outputs here")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    counts = (4, 2) if args.quick else tuple(args.frames)
    with tempfile.TemporaryDirectory(prefix="bench-predict-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        make_weights(work / "model")
        result: dict[str, Any] = {
            "model": MODEL,
            "threads": torch.get_num_threads(),
            "cpus": os.cpu_count(),
            "load": [round(x, 2) for x in os.getloadavg()],
        }
        if args.pipelined:
            frames = 6 if args.quick else args.pipelined_frames
            mem = None if args.quick else args.memory_frames
            result["pipelined"] = pipelined(work, frames, args.threads, mem)
        else:
            result["speed"] = [
                speed(work, n, size, args.int8) for n, size in zip(counts, SIZES, strict=True)
            ]
            result["memory"] = [] if args.quick else memory(work, args.memory_frames, args.threads)
    if args.pipelined:
        text = (
            f"tomd predict, {MODEL} (tiny, the demo's), CPU, {result['threads']} threads, "
            f"{result['cpus']} CPUs, load at start {result['load']}"
        ) + render_pipelined(result["pipelined"])
    else:
        text = render(result)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
