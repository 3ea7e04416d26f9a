"""Does fusion help under bad light? Table IV on the synthetic world, two protocols, over seeds.

Synthesise a mini-TOMD once (the world of :mod:`tomd_datasets.synth`: a
60 m route through woodland and clearings, driven at TOMD's 0.2 m/s for
TOMD's five minutes per sequence, under sun, overcast sky and twilight; its
camera is the ZED X model), convert it twice, once per protocol, train the
rows for several seeds and report the test IoU per illumination level as
mean ± sd with a 95 % interval, beside the paper's numbers.

Protocols (each a split file given to ``tomd convert --splits``):

- ``leakfree`` (the headline): the route is cut into stretches by arc length.
  Test stretches go where the runs' lux readings give every illumination
  level the most test frames (woodland and clearing), so every level is
  tested on the same places; each is flanked by ``--buffer`` metres of
  validation, and the rest is training. No test place is ever seen in training, under any light.
  The results record how far each test frame's camera is from the nearest
  training frame's.
- ``paper``: the paper's Dataset section, scaled to this world: one fully
  annotated sequence and three sequences annotated one frame in ten, split
  8:1:1 at random frame by frame. The paper does not say which sequence is
  the fully annotated one; ``--paper-full`` defaults to 2, the first dusk run,
  so that the dense sequence's frames fill the low level, where the paper's
  question lives, and its leak shows there. The key-frame ones are the first
  runs of each regime other than that one (sun, overcast, dusk). At this
  world's scale the protocol's test split is ~40 frames; each level is scored
  on all of its test frames and the counts are recorded.

The world is sampled at 1 Hz (``--hz``): every tenth frame of the 10 Hz
LiDAR clock, TOMD's key-frame rate (20 cm apart at 0.2 m/s). Images are stored
at 640×360: one pixel = 3×3 photosites of the 1920×1080 sensor, with the noise
that implies. The tiny models train with the CPU recipe
(:data:`model_zoo.recipes.CPU_RECIPE`: whole frames, AdamW, cross-entropy +
Dice) on the frames resized to 320×180 (``--size``; a model pixel covers 6×6
photosites, and the dark frames at that size still carry the camera's noise:
after the ISP an 18 % grey card at 0.5 lx has an SNR of 15.3 at 320×180
against 14.8 at 640×360, because the denoiser and the row and column noise do
not average away), for ``--steps`` steps, validating every ``--val-every``
steps on ``--val-limit`` validation frames spread over the split and keeping
the best model. Each run records its curve, the step its model comes from and
its IoU on ``--train-limit`` of its own training frames. The results of the
first recipe (SGD on 160×96 crops, 600 steps, the last model) are
``results/study_low_lux_crops_sgd600.json`` and ``.md``.

Under ``leakfree`` every level is scored on the same number of frames: the
first ``n`` of ``test_low``, ``test_medium`` and ``test_high``, ``n`` the
smallest of the three; "overall" pools those ``3n`` frames.

Diagnostics: each two-input model is scored again with Input 2 taken from
another frame of the batch (``in2 shuffled``); ``*_catf2`` rows are the DCM
variant that also concatenates F2 into the bottleneck.

The study is resumable: each protocol × row × seed is written to ``--results``
as soon as it finishes, and a rerun skips what is there. The results file
records the world, the training settings and the camera; a rerun with other
settings refuses to mix them (``--fresh`` starts over).

    python benchmarks/study_low_lux.py                       # everything, seeds 0,1,2
    python benchmarks/study_low_lux.py --protocols leakfree --rows dmf_none_rgb_rgb
    python benchmarks/study_low_lux.py --table               # print the table only
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from model_zoo.recipes import CPU_RECIPE

TABLE_IV_ROWS = (
    "dmf_none_rgb_rgb",
    "dmf_none_ds_ds",
    "dmf_none_dd_dd",
    "dmf_early_rgds_rgds",
    "dmf_early_rgdd_rgdd",
    "dmf_cross_rgb_ds",
    "dmf_cross_rgb_dd",
    "dmf_mixed_rgb_rgds",
    "dmf_mixed_rgb_rgdd",
)
DIAGNOSTIC_ROWS = ("dmf_cross_rgb_dd_catf2", "dmf_mixed_rgb_rgdd_catf2")
#: The rows run first (RGB-only, the paper's best and the demo's comparisons).
HEADLINE_ROWS = (
    "dmf_none_rgb_rgb",
    "dmf_mixed_rgb_rgdd",
    "dmf_cross_rgb_dd",
    "dmf_early_rgdd_rgdd",
)
#: Rows of the paper protocol (the issue's three).
PAPER_ROWS = ("dmf_none_rgb_rgb", "dmf_cross_rgb_dd", "dmf_mixed_rgb_rgdd")
PROTOCOLS = ("leakfree", "paper")
LEVELS = ("low", "medium", "high", "overall")
HERE = Path(__file__).resolve().parent
DEFAULT_RESULTS = HERE / "results" / "study_low_lux.json"
DEFAULT_WORK = HERE / "out" / "study_low_lux"
#: Optimiser steps per run (the CPU recipe on this world: see the module docstring).
STEPS = 1000
#: Student's t (two-sided 95 %) by degrees of freedom, for the seed intervals.
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571}


def _synth_config(args: argparse.Namespace) -> Any:
    from tomd_datasets.synth.world import SynthConfig

    w, h = (int(v) for v in args.image_size.lower().split("x"))
    return SynthConfig(
        seed=args.world_seed,
        sequences=args.sequences,
        duration_s=args.duration,
        image_size=(w, h),
        lidar_beams=args.beams,
        lidar_hz=args.hz,
        camera_hz=args.hz,
        imu_hz=100.0,  # unused by the study; the bag stays small
    ).validated()


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    from tomd_datasets.dataset.schema import FORMAT_VERSION
    from tomd_datasets.synth import world

    return {
        "dataset_format": FORMAT_VERSION,
        "world": _jsonable(dataclasses.asdict(_synth_config(args))),
        "split": {"test_m": args.test_len, "buffer_m": args.buffer, "paper_full": args.paper_full},
        "training": {
            "recipe": CPU_RECIPE.name,
            **_jsonable(CPU_RECIPE.settings()),
            "size": args.size,
            "crop": args.crop,
            "per_level": args.per_level,
            "steps": args.steps,
            "val_every": args.val_every,
            "val_limit": args.val_limit,
            "train_limit": args.train_limit,
        },
        "camera": _jsonable(dataclasses.asdict(world.ZED_X)),
    }


def _wxh(text: str) -> tuple[int, int]:
    w, h = (int(v) for v in text.lower().split("x"))
    return w, h


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


# -- the world and where each frame is ------------------------------------------------------
def _bags(work: Path, args: argparse.Namespace) -> Path:
    """The synthesised bags under ``work`` (made once, reused while the world matches)."""
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    stamp = work / "world.json"
    want = json.dumps(_settings(args)["world"], sort_keys=True) + json.dumps(
        _settings(args)["camera"], sort_keys=True
    )
    if stamp.is_file() and stamp.read_text() == want and (work / "bags").is_dir():
        return work / "bags"
    t0 = time.perf_counter()
    cfg = _synth_config(args)
    for s in write_synth(work, cfg, SynthOptions(formats=("bag",), overwrite=True), progress=True):
        print(f"  {s.name}: {s.lidar_frames} frames, lux {s.lux_min:.2f}..{s.lux_max:.1f}")
    stamp.write_text(want)
    print(f"world: {cfg.sequences} x {cfg.duration_s:g} s ({time.perf_counter() - t0:.0f} s)")
    return work / "bags"


def _repo(work: Path, bags: Path, protocol: str, split_file: Path) -> Path:
    """The converted repository of ``protocol`` (reused while its split file is unchanged)."""
    from tomd_datasets.dataset import ConvertOptions, convert

    repo = work / f"tomd-{protocol}"
    stamp = work / f"{protocol}.csv.converted"
    want = split_file.read_text()
    if stamp.is_file() and stamp.read_text() == want and (repo / "tomd_info.json").is_file():
        return repo
    t0 = time.perf_counter()
    convert(
        [bags],
        repo,
        ConvertOptions(
            configs=("annotated",),
            splits=split_file,
            overwrite=True,
            num_proc=2,
            empty_splits="omit",
            progress=False,
        ),
    )
    stamp.write_text(want)
    print(f"{protocol}: converted ({time.perf_counter() - t0:.0f} s)")
    return repo


def _split_sizes(repo: Path) -> dict[str, int]:
    import datasets

    out = {}
    for split in ("train", "validation", "test_low", "test_medium", "test_high"):
        try:
            out[split] = len(datasets.load_dataset(str(repo), "annotated", split=split))
        except ValueError:
            out[split] = 0
    return out


def _lux_by_split(repo: Path) -> dict[str, list[float]]:
    """Quantiles (min, median, max) of the lux of each test level."""
    import datasets
    import numpy as np

    out: dict[str, list[float]] = {}
    for level in ("low", "medium", "high"):
        try:
            ds = datasets.load_dataset(str(repo), "annotated", split=f"test_{level}")
        except ValueError:  # an empty level is omitted from the repository
            out[level] = []
            continue
        lux = np.asarray(ds["lux"], np.float64) if len(ds) else np.zeros(0)
        out[level] = [float(v) for v in np.percentile(lux, [0, 50, 100])] if lux.size else []
    return out


# -- training and scoring -------------------------------------------------------------------
def _score(
    model: Any, repo: Path, n: int | None, sizes: dict[str, int], size: tuple[int, int] | None
) -> dict[str, float]:
    """IoU (%) per level on the first ``n`` frames (all: ``None``) of each test_<level>, pooled.

    A level with no test frame (``sizes``; the repository omits its split) scores NaN.
    """
    from model_zoo.benchmark import evaluate_model

    out: dict[str, float] = {}
    tp = fp = fn = 0
    for level in ("low", "medium", "high"):
        if not sizes.get(f"test_{level}"):
            out[level] = float("nan")
            continue
        res = evaluate_model(
            model, str(repo), split=f"test_{level}", input_size=size, limit=n, progress=False
        )
        o = res["overall"]
        out[level] = 100 * float(o["iou"])
        c = o.get("confusion") or {}
        tp, fp, fn = tp + int(c.get("tp", 0)), fp + int(c.get("fp", 0)), fn + int(c.get("fn", 0))
    out["overall"] = 100 * tp / (tp + fp + fn) if tp + fp + fn else float("nan")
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


def _training_record(
    run: Any, repo: Path, size: tuple[int, int] | None, train_limit: int
) -> dict[str, Any]:
    """The run's curve, the step its kept model comes from, and how well it fits its training
    frames (IoU % of ``train_limit`` training frames, evenly spread; the same metric)."""
    from model_zoo.benchmark import evaluate_model

    fit = evaluate_model(
        run.model,
        str(repo),
        split="train",
        input_size=size,
        limit=train_limit or None,
        spread=True,
        progress=False,
    )
    return {
        "best_step": run.best_step,
        "steps": run.steps,
        "stopped_early": run.stopped_early,
        "train_iou": round(100 * float(fit["overall"]["iou"] or 0.0), 2),
        "curve": [
            {
                "step": e["step"],
                "loss": e["loss"],
                "iou": {k: None if v is None else round(100 * v, 2) for k, v in e["iou"].items()},
            }
            for e in run.validation
        ],
        "losses": [round(v, 4) for v in run.losses],
    }


def _load(path: Path) -> dict[str, Any]:
    if path.is_file():
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    return {}


def _save(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _record(path: Path, data: dict[str, Any], key: str | None, rec: Any) -> dict[str, Any]:
    """Add run ``key`` (``None``: none) to the results file and return what the file now holds.

    Several processes (``--slot``) share one file: each write happens under a lock, on the
    file as it is on disk, so that no process loses another's runs. The file's runs made with
    other settings are never mixed in (the caller checked the settings at the start).
    """
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        disk = _load(path)
        if disk.get("settings") == data.get("settings"):
            data.setdefault("runs", {}).update(
                {k: v for k, v in disk.get("runs", {}).items() if k not in data["runs"]}
            )
        if key is not None:
            data.setdefault("runs", {})[key] = rec
        _save(path, data)
    return data


def _slot(text: str) -> tuple[int, int]:
    """``I/N``: this process runs jobs I, I+N, I+2N, ... of the study's order (0 <= I < N)."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--slot {text!r}: expected I/N, e.g. 0/2") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"--slot {text!r}: needs 0 <= I < N")
    return i, n


def _cell(values: list[float], interval: bool = False) -> str:
    v = [x for x in values if not math.isnan(x)]
    if not v:
        return "–"
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    text = f"{statistics.fmean(v):.1f} ± {sd:.1f}"
    if interval and len(v) > 1:
        half = _T95.get(len(v) - 1, 1.96) * sd / math.sqrt(len(v))
        text += f" [{statistics.fmean(v) - half:.1f}, {statistics.fmean(v) + half:.1f}]"
    return text


def table(data: dict[str, Any]) -> str:
    """The study's Markdown tables, one per protocol: ours (mean ± sd [95 % CI]) beside the paper's."""
    from model_zoo import get_model_spec, list_models

    runs: dict[str, Any] = data.get("runs", {})
    known = set(list_models())
    lines: list[str] = []
    for protocol in PROTOCOLS:
        rows: dict[str, list[dict[str, Any]]] = {}
        for key, run in runs.items():
            proto, name, _ = key.split("/")
            if proto == protocol:
                rows.setdefault(name, []).append(run)
        if not rows:
            continue
        info = data.get("protocols", {}).get(protocol, {})
        per = info.get("frames_per_level", "?")
        frames = (
            f"{per} test frames per illumination level"
            if not isinstance(per, list)
            else "test frames low / medium / high: " + " / ".join(str(v) for v in per)
        )
        lines += [
            f"**{protocol}** — test IoU (%), mean ± sd over seeds [95 % interval]; "
            f"{frames}. Paper: Table IV.",
            "",
            "| model | seeds | low | medium | high | overall | low − medium "
            "| paper low | paper medium | paper high |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        order = [r for r in (*TABLE_IV_ROWS, *DIAGNOSTIC_ROWS) if r in rows]
        for name in order:
            rs = rows[name]
            paper = get_model_spec(name).paper if name in known else {}
            drop = [r["iou"]["low"] - r["iou"]["medium"] for r in rs]
            cells = [_cell([r["iou"][k] for r in rs], interval=k == "low") for k in LEVELS]
            pap = [
                f"{paper[k]['iou']:.2f}" if k in paper else "–" for k in ("low", "medium", "high")
            ]
            lines.append(
                f"| {name} | {len(rs)} | "
                + " | ".join([*cells, _cell(drop, interval=True), *pap])
                + " |"
            )
            sh = [r["shuffled"] for r in rs if r.get("shuffled")]
            if sh:
                cells = [_cell([r[k] for r in sh]) for k in LEVELS]
                lines.append(f"| ↳ in2 shuffled | {len(sh)} | " + " | ".join(cells) + " | | | | |")
        lines.append("")
    return "\n".join(lines)


def _late_gain(run: dict[str, Any]) -> float:
    """Points of validation IoU (overall, best so far) gained in the run's last 20 % of steps."""
    curve = [(e["step"], e["iou"].get("overall")) for e in run.get("curve", [])]
    curve = [(s, v) for s, v in curve if v is not None]
    if not curve:
        return float("nan")
    cut = 0.8 * max(s for s, _ in curve)
    early = [v for s, v in curve if s <= cut]
    return max(v for _, v in curve) - (max(early) if early else 0.0)


def _at_best(run: dict[str, Any], level: str) -> float:
    """Validation IoU at ``level`` of the checkpoint the run kept (its best step)."""
    for e in run.get("curve", []):
        if e["step"] == run.get("best_step") and e["iou"].get(level) is not None:
            return float(e["iou"][level])
    return float("nan")


def evidence(data: dict[str, Any]) -> str:
    """The recipe's evidence per protocol and row (issue 25's four figures), as Markdown.

    Train IoU: the kept model on ``--train-limit`` of its own training frames. Late gain:
    validation IoU (overall) the best-so-far curve gained in the last 20 % of the steps,
    the largest over seeds. Val medium: validation IoU at medium light at the kept step.
    Test sd: the largest seed-to-seed sd of the test IoU over the levels.
    """
    lines: list[str] = []
    for protocol in PROTOCOLS:
        rows: dict[str, list[dict[str, Any]]] = {}
        for key, run in data.get("runs", {}).items():
            proto, name, _ = key.split("/")
            if proto == protocol:
                rows.setdefault(name, []).append(run)
        if not rows:
            continue
        lines += [
            f"**{protocol}** — the recipe's evidence (goals: train ≥ 90, late gain < 1, "
            "val medium ≥ 80, test sd ≤ 4)",
            "",
            "| model | seeds | train IoU | late gain | kept steps | val medium | test sd (max) |",
            "|---|---|---|---|---|---|---|",
        ]
        for name in [r for r in (*TABLE_IV_ROWS, *DIAGNOSTIC_ROWS) if r in rows]:
            rs = rows[name]
            sds = [
                statistics.stdev(v) if len(v) > 1 else float("nan")
                for v in ([r["iou"][k] for r in rs if not math.isnan(r["iou"][k])] for k in LEVELS)
            ]
            steps = sorted(int(r["best_step"]) for r in rs if r.get("best_step") is not None)
            gains = [g for g in map(_late_gain, rs) if not math.isnan(g)]
            lines.append(
                f"| {name} | {len(rs)} | {_cell([r.get('train_iou', math.nan) for r in rs])} | "
                + (f"{max(gains):.1f}" if gains else "–")
                + " | "
                + ("–" if not steps else f"{steps[0]}–{steps[-1]}")
                + f" | {_cell([_at_best(r, 'medium') for r in rs])} | "
                + (
                    "–"
                    if all(math.isnan(v) for v in sds)
                    else f"{max(v for v in sds if not math.isnan(v)):.1f}"
                )
                + " |"
            )
        lines.append("")
    return "\n".join(lines)


def _jobs(
    protocols: list[str], rows: list[str] | None, seeds: list[int], known: set[str]
) -> list[tuple[str, str, int]]:
    """(protocol, row, seed) in the order they run: headline rows first, protocols interleaved."""
    all_rows = {
        "leakfree": [r for r in (*TABLE_IV_ROWS, *DIAGNOSTIC_ROWS) if r in known],
        "paper": list(PAPER_ROWS),
    }
    order = list(HEADLINE_ROWS) + [
        r for r in (*TABLE_IV_ROWS, *DIAGNOSTIC_ROWS) if r not in HEADLINE_ROWS
    ]
    jobs: list[tuple[str, str, int]] = []
    for name in order:
        for protocol in protocols:
            if name not in all_rows[protocol] or (rows is not None and name not in rows):
                continue
            jobs.extend((protocol, name, seed) for seed in seeds)
    return jobs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocols", default="leakfree,paper", help="default leakfree,paper")
    ap.add_argument("--rows", help="comma-separated models (default: each protocol's rows)")
    ap.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    ap.add_argument("--world-seed", type=int, default=0, help="world seed (default 0)")
    ap.add_argument(
        "--sequences", type=int, default=9, help="default 9, as TOMD (three per light regime)"
    )
    ap.add_argument(
        "--duration", type=float, default=300.0, help="seconds per sequence (TOMD: ~300)"
    )
    ap.add_argument("--hz", type=float, default=1.0, help="LiDAR/camera rate (default 1 Hz)")
    ap.add_argument("--image-size", default="640x360", help="stored image size (default 640x360)")
    ap.add_argument("--beams", type=int, default=32, help="LiDAR beams (default 32, as the demo)")
    ap.add_argument("--test-len", type=float, default=5.0, help="test stretch (m, default 5)")
    ap.add_argument(
        "--buffer",
        type=float,
        default=5.5,
        help="validation margin (m of trail, default 5.5: >= 5 m in a straight line)",
    )
    ap.add_argument(
        "--paper-full", type=int, default=2, help="fully annotated sequence (default 2, a dusk run)"
    )
    ap.add_argument(
        "--steps", type=int, default=STEPS, help=f"optimiser steps per run (default {STEPS})"
    )
    ap.add_argument(
        "--size",
        default="320x180",
        help="the model's WxH, frames resized from the stored 640x360 (default 320x180; 'none': "
        "stored)",
    )
    ap.add_argument(
        "--crop", default="none", help="train on random WxH crops (default 'none': whole frames)"
    )
    ap.add_argument(
        "--val-every", type=int, default=100, help="validate every N steps (default 100)"
    )
    ap.add_argument(
        "--val-limit",
        type=int,
        default=200,
        help="validation frames scored, evenly spread over the split (default 200)",
    )
    ap.add_argument(
        "--train-limit",
        type=int,
        default=300,
        help="training frames (evenly spread) scored for the fit after training (default 300; "
        "0: all)",
    )
    ap.add_argument(
        "--per-level",
        type=int,
        default=100,
        help="score at most this many test frames per level (default 100)",
    )
    ap.add_argument("--results", type=Path, default=DEFAULT_RESULTS, help="results JSON")
    ap.add_argument("--work", type=Path, default=DEFAULT_WORK, help="world and runs live here")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument(
        "--workers", type=int, default=1, help="decoding processes beside training (default 1)"
    )
    ap.add_argument(
        "--slot",
        type=_slot,
        default=(0, 1),
        help="I/N: run every N-th job from the I-th, so that N processes (one per core, "
        "each with --threads 1) share one study and one results file (default 0/1: all)",
    )
    ap.add_argument("--fresh", action="store_true", help="discard results made with other settings")
    ap.add_argument("--table", action="store_true", help="print the table of --results and stop")
    ap.add_argument("--prepare", action="store_true", help="build the world and splits, then stop")
    args = ap.parse_args()

    import datasets
    import torch

    from model_zoo import list_models
    from model_zoo.benchmark import TrainConfig, train

    datasets.disable_progress_bars()
    if args.threads:
        # On a shared machine, OpenMP threads spin-waiting for a busy core can
        # make each step tens of times slower: one thread per process is faster.
        torch.set_num_threads(args.threads)
    data = _load(args.results)
    if args.table:
        print(table(data))
        print(evidence(data))
        return 0
    settings = _settings(args)
    if data and data.get("settings") != settings:
        if not args.fresh:
            print(
                f"{args.results}: made with other settings (world, split, training or camera); "
                "rerun with --fresh to start over, or --results NEW.json",
                file=sys.stderr,
            )
            return 2
        data = {}
        # runs of other settings would resume from their checkpoints
        shutil.rmtree(args.work / "runs", ignore_errors=True)
    data["settings"] = settings
    known = set(list_models())
    protocols = [p.strip() for p in args.protocols.split(",") if p.strip()]
    bad = [p for p in protocols if p not in PROTOCOLS]
    rows = [r.strip() for r in args.rows.split(",") if r.strip()] if args.rows else None
    unknown = [r for r in rows or [] if r not in known]
    if bad or unknown:
        print(f"unknown protocols or models: {', '.join(bad + unknown)}", file=sys.stderr)
        return 2
    seeds = [int(s) for s in args.seeds.split(",")]
    size = _wxh(args.size) if args.size and args.size != "none" else None
    crop = _wxh(args.crop) if args.crop and args.crop != "none" else None
    args.work.mkdir(parents=True, exist_ok=True)
    bags = _bags(args.work, args)
    from tomd_datasets.synth.splits import (
        distances_to_train,
        frame_places,
        leakfree_splits,
        paper_splits,
        place_test_stretches,
        write_split_file,
    )

    cfg = _synth_config(args)
    places = frame_places(cfg)
    repos: dict[str, Path] = {}
    for protocol in protocols:
        info: dict[str, Any] = {}
        if protocol == "leakfree":
            stretches = place_test_stretches(cfg, places, args.test_len, args.buffer)
            splits = leakfree_splits(places, stretches, args.buffer)
            info["test_stretches_m"] = [[round(a, 2), round(b, 2)] for a, b in stretches]
        else:
            splits, how = paper_splits(places, cfg, args.paper_full, args.world_seed)
            info["annotation"] = how
        dist = distances_to_train(places, splits)
        info["test_to_train_m"] = {
            "min": round(min(dist), 2) if dist else None,
            "median": round(statistics.median(dist), 2) if dist else None,
        }
        repo = _repo(
            args.work, bags, protocol, write_split_file(args.work / f"{protocol}.csv", splits)
        )
        repos[protocol] = repo
        sizes = _split_sizes(repo)
        info["split_sizes"] = sizes
        levels = [sizes[f"test_{lv}"] for lv in ("low", "medium", "high")]
        # the paper protocol's few test frames are all scored (counts recorded)
        info["frames_per_level"] = (
            min(*levels, args.per_level) if protocol == "leakfree" else levels
        )
        info["test_lux_min_median_max"] = _lux_by_split(repo)
        data.setdefault("protocols", {})[protocol] = info
        print(f"{protocol}: {json.dumps(info)}")
    data = _record(args.results, data, None, None)
    if args.prepare:
        return 0
    slot, slots = args.slot
    for protocol, name, seed in _jobs(protocols, rows, seeds, known)[slot::slots]:
        key = f"{protocol}/{name}/{seed}"
        if key in _record(args.results, data, None, None)["runs"]:
            continue
        repo = repos[protocol]
        per_level = data["protocols"][protocol]["frames_per_level"]
        n = int(per_level) if isinstance(per_level, int) else None
        t1 = time.perf_counter()
        out = args.work / "runs" / protocol / f"{name}-{seed}"
        run = train(
            TrainConfig(
                model=name,
                data=str(repo),
                out=out,
                resume=(out / "checkpoints" / "last.pt").is_file(),
                size=size,
                **{**CPU_RECIPE.settings(), "crop": crop},
                max_steps=args.steps,
                seed=seed,
                num_workers=args.workers,
                progress=False,
                val_every=args.val_every,
                val_limit=args.val_limit,
                tensorboard=False,
            )
        )
        sizes = data["protocols"][protocol]["split_sizes"]
        rec: dict[str, Any] = {"iou": _score(run.model, repo, n, sizes, size)}
        if getattr(run.model, "input2", None) not in (None, run.model.input1):
            _shuffle_input2(run.model)
            rec["shuffled"] = _score(run.model, repo, n, sizes, size)
        rec.update(_training_record(run, repo, size, args.train_limit))
        rec["seconds"] = round(time.perf_counter() - t1, 1)
        data = _record(args.results, data, key, rec)
        print(
            f"{key}: "
            + ", ".join(f"{k} {rec['iou'][k]:.1f}" for k in LEVELS)
            + f" ({rec['seconds']:.0f} s)",
            flush=True,
        )
    print()
    print(table(data))
    print(evidence(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
