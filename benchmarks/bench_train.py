"""CPU training speed of the tiny model zoo models: today's step against channels_last, compile, threads, workers.

For each model (default ``dmf_none_rgb_rgb`` and ``dmf_mixed_rgb_rgdd``, built with
their spec's ``tiny_kwargs``), in one run, each variant in its own subprocess so
that no setting (threads, memory format, compiled code) leaks into the next:

* ``baseline``: what ``model_zoo.benchmark.train`` does per optimiser step
  (``_step``): forward, ``F.cross_entropy(..., ignore_index=IGNORE_INDEX)``,
  ``zero_grad``, backward, SGD step (momentum 0.9, weight decay on weights,
  none on biases and norms, as ``_optimizer``), the RNG reseeded before each
  step; contiguous NCHW tensors, torch's default thread count;
* ``channels_last``: model and 4-D inputs in ``torch.channels_last``;
* ``compile``: ``torch.compile(model)`` (inductor, C++ kernels built with the
  system compiler, a fresh inductor cache: a cold compile). The compile time is
  the first step's time (forward and backward graphs are compiled there) less
  the steady-state step, reported apart. Inductor's ``fallback_random`` is on,
  so that dropout draws the same numbers as eager and the results can be
  compared. A compile that fails is reported in one line and the run goes on;
* ``threads=1``, ``threads=2``: ``torch.set_num_threads``;
* ``workers=0/1/2``: whole steps of ``model_zoo.benchmark.train.train`` on a
  real converted repository (``--repo``, else a small one synthesised and
  converted into a temporary folder at ``--size``), data loading and decoding
  included: the median interval between consecutive steps (``on_step``) after
  the warm-up, against 0 workers. Start-up (model, dataset, first batch) apart.

The model-only variants run on synthetic batches (``--batch-size`` x ``--size``):
uint8 RGB, depth in metres, rgD, as ``bench_models._inputs`` builds them, and a
random 0/1 mask. Steady state: 3 check steps, ``--warmup`` more, then the median
of ``--steps`` timed steps. "Equal results": each variant's losses over the 3
check steps (same seed, same weights, same batch) and its logits at the third
step against the baseline's; a variant outside ``--tol`` (losses absolute,
logits relative to the baseline's largest logit) is flagged, loudly when it
is also faster. Ratios are baseline ms / variant ms (above 1: faster).

The numbers are only meaningful on idle cores: other work on the machine makes
threads wait for each other (OpenMP spin-waits on a busy core can cost many
times a step). The load average at the start and the end is printed and, with
``--json``, recorded with the CPU model, ``os.cpu_count()`` and torch's version.

Usage::

    python benchmarks/bench_train.py                      # 320x180, batch 8, 10 steps
    python benchmarks/bench_train.py --quick              # 64x36, 2 steps: a smoke run
    python benchmarks/bench_train.py --repo tomd --json benchmarks/results/bench_train.json
    python benchmarks/bench_train.py --models dmf_mixed_rgb_rgdd --size 640x360 --steps 20
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("dmf_none_rgb_rgb", "dmf_mixed_rgb_rgdd")
CHECK_STEPS = 3
#: The model-only variants, in table order (the first is the baseline).
MODEL_VARIANTS = ("baseline", "channels_last", "compile")
SEED = 0


# -- child: one variant of one model ----------------------------------------------------------


def _optimizer(model: Any) -> Any:
    """``train._optimizer`` with the TrainConfig defaults: decay on weights only."""
    import torch

    from model_zoo.benchmark.train import TrainConfig

    defaults = TrainConfig(model="dmf_none_rgb_rgb", data="", out=Path())
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for name, p in model.named_parameters():
        (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    return torch.optim.SGD(
        [
            {"params": decay, "weight_decay": defaults.weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ],
        lr=defaults.lr,
        momentum=defaults.momentum,
    )


def model_worker(args: argparse.Namespace) -> dict[str, Any]:
    """Time one model-only variant in this process; the check's logits go to ``args.logits``."""
    import torch
    import torch.nn.functional as F
    from bench_models import _inputs

    import model_zoo
    from model_zoo.benchmark.metrics import IGNORE_INDEX

    variant = args.variant
    if variant.startswith("threads="):
        torch.set_num_threads(int(variant.split("=", 1)[1]))
    name = args.worker
    torch.manual_seed(SEED)
    model = model_zoo.create_model(name, **model_zoo.get_model_spec(name).tiny_kwargs).train()
    w, h = args.size
    inputs = _inputs(tuple(model.required_inputs), args.batch_size, h, w, "cpu")
    g = torch.Generator().manual_seed(SEED + 1)
    mask8 = torch.randint(0, 2, (args.batch_size, h, w), generator=g, dtype=torch.int8)
    if variant == "channels_last":
        model = model.to(memory_format=torch.channels_last)
        inputs = {
            k: v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v
            for k, v in inputs.items()
        }
    optimizer = _optimizer(model)
    net: Any = model
    if variant == "compile":
        import torch._inductor.config as inductor_config

        inductor_config.fallback_random = True  # dropout as eager: comparable results
        net = torch.compile(model)

    step_no = 0

    def step() -> tuple[float, Any]:
        nonlocal step_no
        torch.manual_seed(SEED + 1000 + step_no)  # as _step: dropout draws depend on the step
        step_no += 1
        mask = mask8.long()
        logits = net(inputs)
        loss = F.cross_entropy(logits, mask, ignore_index=IGNORE_INDEX)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        return float(loss.detach()), logits

    result: dict[str, Any] = {"variant": variant, "threads": torch.get_num_threads()}
    losses, first = [], []
    logits = None
    try:
        for _ in range(CHECK_STEPS):
            t0 = time.perf_counter()
            loss, logits = step()
            first.append(time.perf_counter() - t0)
            losses.append(loss)
    except Exception as e:  # compile failures: reported, not raised
        line = next((s for s in str(e).splitlines() if s.strip()), "")
        result["error"] = f"{type(e).__name__}: {line}"[:300]
        return result
    assert logits is not None
    torch.save(logits.detach().contiguous().clone(), args.logits)
    for _ in range(args.warmup):
        step()
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    result |= {
        "ms_per_step": median * 1e3,
        "ms_per_step_min": min(times) * 1e3,
        "steps_per_s": 1.0 / median,
        "first_step_s": first[0],
        "check_losses": losses,
        "memory_format_out": "channels_last"
        if logits.is_contiguous(memory_format=torch.channels_last) and not logits.is_contiguous()
        else "contiguous",
    }
    if variant == "compile":
        result["compile_s"] = first[0] - median
        try:
            from torch._dynamo.utils import counters

            result["graph_breaks"] = sum(counters["graph_break"].values())
        except Exception:  # a private counter: absent in some versions
            pass
    return result


def loader_worker(args: argparse.Namespace) -> dict[str, Any]:
    """Whole ``train()`` steps with ``args.num_workers`` DataLoader workers."""
    import datasets
    import torch

    from model_zoo.benchmark.train import TrainConfig, train

    datasets.disable_progress_bars()
    stamps: list[float] = []
    cfg = TrainConfig(
        model=args.worker,
        data=str(args.repo),
        out=Path(args.logits),  # the run folder, inside the parent's temporary folder
        size=tuple(args.size),
        tiny=True,
        batch_size=args.batch_size,
        max_steps=1 + args.warmup + args.steps,
        num_workers=args.num_workers,
        seed=SEED,
        progress=False,
    )
    started = time.perf_counter()
    done = train(cfg, on_step=lambda _step, _loss: stamps.append(time.perf_counter()))
    intervals = [b - a for a, b in itertools.pairwise(stamps)][args.warmup :]
    median = statistics.median(intervals)
    return {
        "variant": f"workers={args.num_workers}",
        "threads": torch.get_num_threads(),
        "ms_per_step": median * 1e3,
        "ms_per_step_min": min(intervals) * 1e3,
        "steps_per_s": 1.0 / median,
        "startup_s": stamps[0] - started,  # model, dataset, workers, first batch and step
        "train_seconds": done.seconds,
        "losses": done.losses,
    }


# -- parent --------------------------------------------------------------------------------------


def _child_env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["TORCHINDUCTOR_CACHE_DIR"] = str(tmp / "inductor")  # a cold compile every run
    env["HF_DATASETS_CACHE"] = str(tmp / "hf-datasets")
    env["HF_DATASETS_DISABLE_PROGRESS_BARS"] = "1"
    return env


def run_child(
    name: str, variant: str, args: argparse.Namespace, tmp: Path, extra: list[str]
) -> dict[str, Any]:
    """One variant in a fresh interpreter; a crash becomes ``{"error": last stderr line}``."""
    w, h = args.size
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        name,
        "--variant",
        variant,
        "--size",
        f"{w}x{h}",
        "--batch-size",
        str(args.batch_size),
        "--steps",
        str(args.steps),
        "--warmup",
        str(args.warmup),
        *extra,
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, env=_child_env(tmp))
    if done.returncode != 0:
        lines = [s for s in done.stderr.strip().splitlines() if s.strip()] or ["(no stderr)"]
        return {"variant": variant, "error": f"exit {done.returncode}: {lines[-1][:300]}"}
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def make_repo(tmp: Path, size: tuple[int, int], quick: bool) -> Path:
    """A small converted repository (as the benchmark tests' ``tiny_repo``), images at ``size``."""
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    if quick:
        cfg = SynthConfig(
            sequences=3, duration_s=3.0, image_size=size, lidar_beams=16, lidar_columns=128
        )
    else:
        cfg = SynthConfig(sequences=3, duration_s=3.0, image_size=size)
    write_synth(tmp / "synth", cfg, SynthOptions(jobs=1, formats=("bag",)), progress=False)
    repo = tmp / "tomd"
    convert([tmp / "synth" / "bags"], repo, ConvertOptions(configs=("annotated",), progress=False))
    return repo


def prepare_repo(repo: Path, size: tuple[int, int]) -> int:
    """Arrow cache and resized copy made once here, not in a timed child; the train frames."""
    from tomd_datasets.dataset import load

    ds = load(repo, "annotated", split="train", size=size, modalities=("rgb",), cache_resized=True)
    return len(ds)


def compare(baseline: dict[str, Any], other: dict[str, Any], tmp: Path, tol: float) -> None:
    """Add ``loss_diff``, ``logits_diff`` and ``equal`` to ``other`` (against the baseline)."""
    import torch

    if "error" in other or "error" in baseline:
        return
    ref = torch.load(tmp / f"{baseline['_key']}.pt")
    got = torch.load(tmp / f"{other['_key']}.pt")
    other["loss_diff"] = max(
        abs(a - b) for a, b in zip(baseline["check_losses"], other["check_losses"], strict=True)
    )
    other["logits_diff"] = float((ref.float() - got.float()).abs().max())
    scale = max(1.0, float(ref.abs().max()))
    other["equal"] = other["loss_diff"] <= tol and other["logits_diff"] <= tol * scale


def _fmt_row(r: dict[str, Any], base_ms: float | None, label: str) -> str:
    if "error" in r:
        return f"  {label:<20} failed: {r['error']}"
    ratio = base_ms / r["ms_per_step"] if base_ms else float("nan")
    diff = (
        f"{r['loss_diff']:>11.2e} {r['logits_diff']:>12.2e}"
        if "loss_diff" in r
        else f"{'-':>11} {'-':>12}"
    )
    notes = []
    if "equal" in r and not r["equal"]:
        notes.append("FASTER BUT CHANGES RESULTS" if ratio > 1 else "changes results")
    if "compile_s" in r:
        notes.append(f"compile {r['compile_s']:.1f} s")
        if r.get("graph_breaks"):
            notes.append(f"{r['graph_breaks']} graph breaks")
    elif "first_step_s" in r:
        notes.append(f"first step {r['first_step_s'] * 1e3:.0f} ms")
    if "startup_s" in r:
        notes.append(f"start-up {r['startup_s']:.1f} s")
    return (
        f"  {label:<20} {r['ms_per_step']:>10.1f} {r['steps_per_s']:>8.2f} {ratio:>7.2f} "
        f"{diff}  {', '.join(notes)}"
    )


def report(name: str, rows: list[dict[str, Any]], loader: list[dict[str, Any]], info: str) -> str:
    head = (
        f"  {'variant':<20} {'ms/step':>10} {'steps/s':>8} {'ratio':>7} "
        f"{'max|Δloss|':>11} {'max|Δlogits|':>12}  notes"
    )
    lines = [f"{name} (tiny): {info}", head]
    base = rows[0].get("ms_per_step") if rows else None
    for r in rows:
        label = r["variant"]
        if label == "baseline":
            label = f"baseline ({r.get('threads', '?')} thr)"
        lines.append(_fmt_row(r, base, label))
    if loader:
        lines.append("  whole train() steps, data loading included; ratio vs 0 workers:")
        base0 = loader[0].get("ms_per_step")
        lines.extend(_fmt_row(r, base0, r["variant"]) for r in loader)
    return "\n".join(lines)


def machine_info() -> dict[str, Any]:
    import torch

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads_default": torch.get_num_threads(),
        "python": platform.python_version(),
        "cxx": shutil.which(os.environ.get("CXX", "g++")),
    }


def _size(text: str) -> tuple[int, int]:
    w, _, h = text.lower().partition("x")
    return int(w), int(h)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--models", nargs="+", default=list(MODELS), help="registry names")
    ap.add_argument("--batch-size", type=int, default=8, help="batch size (default 8)")
    ap.add_argument("--size", type=_size, default=(320, 180), help="WxH (default 320x180)")
    ap.add_argument("--steps", type=int, default=10, help="timed steps (default 10)")
    ap.add_argument(
        "--warmup", type=int, default=2, help="untimed steps after the 3 check steps (default 2)"
    )
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2], help="default: 1 2")
    ap.add_argument("--workers", type=int, nargs="*", default=[0, 1, 2], help="default: 0 1 2")
    ap.add_argument("--no-compile", action="store_true", help="leave out torch.compile")
    ap.add_argument("--repo", type=Path, help="a converted repository (default: synthesise one)")
    ap.add_argument(
        "--tol",
        type=float,
        default=1e-5,
        help="equal results tolerance (default 1e-5: below a step's loss change at lr 0.001)",
    )
    ap.add_argument("--quick", action="store_true", help="64x36, 1 warm-up, 2 steps: a smoke run")
    ap.add_argument("--json", type=Path, help="also write the numbers and machine info here")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    ap.add_argument("--logits", help=argparse.SUPPRESS)
    ap.add_argument("--num-workers", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick and not args.worker:
        args.size, args.steps, args.warmup = (64, 36), 2, 1
    if args.workers and 0 not in args.workers:
        args.workers = [0, *args.workers]
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        if args.num_workers is not None:
            print(json.dumps(loader_worker(args)))
        else:
            print(json.dumps(model_worker(args)))
        return 0

    load_start = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="bench_train-"))
    os.environ.update(_child_env(tmp))  # this process's datasets cache too
    try:
        info = machine_info()
        print(
            f"{info['cpu']}, {info['cpu_count']} CPUs, torch {info['torch']} "
            f"({info['torch_threads_default']} threads by default); "
            f"load average at start {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}",
            flush=True,
        )
        w, h = args.size
        repo = None
        frames = 0
        if args.workers:
            t0 = time.perf_counter()
            repo = args.repo or make_repo(tmp, args.size, args.quick)
            frames = prepare_repo(repo, args.size)
            how = "given" if args.repo else "synthesised + converted"
            print(
                f"repository {how}: {frames} train frames at {w}x{h} "
                f"({time.perf_counter() - t0:.1f} s)",
                file=sys.stderr,
                flush=True,
            )
        variants = [v for v in MODEL_VARIANTS if v != "compile" or not args.no_compile]
        variants += [f"threads={n}" for n in args.threads]
        results: dict[str, Any] = {}
        for name in args.models:
            rows = []
            for variant in variants:
                key = f"{name}-{variant}"
                r = run_child(name, variant, args, tmp, ["--logits", str(tmp / f"{key}.pt")])
                r["_key"] = key
                rows.append(r)
                print(f"measured {name} {variant}", file=sys.stderr, flush=True)
            for r in rows[1:]:
                compare(rows[0], r, tmp, args.tol)
            loader = []
            for n in args.workers:
                extra = ["--num-workers", str(n), "--repo", str(repo)]
                extra += ["--logits", str(tmp / f"run-{name}-{n}")]
                loader.append(run_child(name, f"workers={n}", args, tmp, extra))
                print(f"measured {name} workers={n}", file=sys.stderr, flush=True)
            for r in rows:
                r.pop("_key", None)
            desc = (
                f"batch {args.batch_size}, {w}x{h}, median of {args.steps} steps after "
                f"{CHECK_STEPS} check + {args.warmup} warm-up steps"
            )
            print(report(name, rows, loader, desc), flush=True)
            results[name] = {"variants": rows, "loader": loader}
        load_end = os.getloadavg()
        print(
            f"load average at end {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f} "
            f"(on {info['cpu_count']} CPUs; numbers mean little unless the cores were idle)"
        )
        print(
            f"ratio = baseline ms / variant ms (>1 faster); equal results: |Δloss| over "
            f"{CHECK_STEPS} steps <= {args.tol:g} and |Δlogits| <= {args.tol:g} x max(1, |logits|)"
        )
        if args.json:
            out = {
                "machine": info,
                "load_start": [round(x, 2) for x in load_start],
                "load_end": [round(x, 2) for x in load_end],
                "settings": {
                    "batch_size": args.batch_size,
                    "size": [w, h],
                    "steps": args.steps,
                    "warmup": args.warmup,
                    "check_steps": CHECK_STEPS,
                    "tol": args.tol,
                    "repo": str(args.repo) if args.repo else "synthesised",
                    "repo_train_frames": frames,
                    "compile_fallback_random": True,
                },
                "models": results,
            }
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=1) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
