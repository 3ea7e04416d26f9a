"""``tomd demo``: the whole pipeline on a small synthetic TOMD.

It sits on top of both packages (synthesis and conversion from
``tomd_datasets``, training, evaluation and the leaderboard from the zoo), so it
lives here and not in the data package. Building its parser imports nothing
heavy; running it imports torch, datasets and the rest.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import model_zoo
from model_zoo.errors import require_models_extra
from model_zoo.recipes import CPU_RECIPE
from tomd_datasets.cliargs import size
from tomd_datasets.illumination import ILLUMINATION_LEVELS, UNKNOWN_LEVEL

__all__ = ["add_parser"]


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo",
        help="the whole pipeline on a small synthetic TOMD (start here)",
        description="Synthesise a small mini-TOMD (bags and released layout) into OUT: "
        "three runs of a 20 m route through woodland and clearings (sun, overcast, dusk), "
        "one frame a second (TOMD's key-frame rate). Split it without leaks (a test "
        "stretch of the route, never seen in training under any light, with validation "
        "margins: OUT/splits.csv), convert the bags into a Hub-ready dataset repository "
        "(OUT/tomd), train the RGB-only, cross RGB/D_d, mixed RGB + rgD_d and early rgD_d "
        "models with the CPU recipe (tiny variants on whole 320x180 frames, AdamW; the "
        "validation split scored after every epoch, the best epoch's model kept), score "
        "each on its own training frames and per illumination level on the test split, "
        "print the leaderboard (Table IV) and write the pictures, learning curves included. "
        "Under 10 minutes on 2 idle CPU cores. "
        "Outputs: OUT/models/<name> (save_pretrained), OUT/runs/<name> (curves, "
        "train_log.json), OUT/results/<name>.json, OUT/leaderboard/ (Markdown + CSV), "
        "OUT/figures/*.png.",
    )
    p.add_argument(
        "out", nargs="?", type=Path, default=Path("tomd-demo"), help="default ./tomd-demo"
    )
    p.add_argument("--seed", type=int, default=0, help="world and training seed (default 0)")
    p.add_argument(
        "--size",
        type=lambda s: size(s, "--size"),
        metavar="WxH",
        help="resize frames to WxH for the models (default: the stored 320x180)",
    )
    p.add_argument(
        "--crop",
        type=lambda s: size(s, "--crop"),
        default=None,
        metavar="WxH",
        help="train on random WxH crops, redrawn while one class covers > 75%% of one "
        "(default: whole frames, as models are scored; a crop hides where in the frame "
        "it was cut)",
    )
    _world_args(p)
    _training_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_demo)


def _world_args(p: argparse.ArgumentParser) -> None:
    """The synthetic world and its split: sequence length, camera size, the test stretch."""
    p.add_argument(
        "--duration",
        type=float,
        default=_DEMO_DURATION_S,
        help=f"seconds per sequence (default {_DEMO_DURATION_S:g}: a 20 m route at 0.2 m/s)",
    )
    p.add_argument(
        "--test-m",
        type=float,
        default=3.0,
        help="length of the test stretch of the route (m, default 3)",
    )
    p.add_argument(
        "--buffer-m",
        type=float,
        default=3.0,
        help="validation margin either side of the test stretch (m, default 3)",
    )
    p.add_argument(
        "--image-size",
        type=lambda s: size(s, "--image-size"),
        metavar="WxH",
        help="synthetic camera resolution (default 320x180)",
    )


def _training_args(p: argparse.ArgumentParser) -> None:
    """Which models the demo trains, and how long."""
    p.add_argument(
        "--models",
        type=lambda s: tuple(m.strip() for m in s.split(",") if m.strip()),
        default=_DEMO_MODELS,
        metavar="A,B,...",
        help=f"registry names to train and compare (default {','.join(_DEMO_MODELS)})",
    )
    p.add_argument("--epochs", type=int, default=_DEMO_EPOCHS, help=f"default {_DEMO_EPOCHS}")
    p.add_argument("--batch-size", type=int, default=8, help="default 8")
    p.add_argument(
        "--optimizer",
        choices=["sgd", "adamw"],
        default=CPU_RECIPE.optimizer,
        help=f"default {CPU_RECIPE.optimizer} (the CPU recipe: tiny models from scratch)",
    )
    p.add_argument(
        "--lr",
        type=float,
        default=CPU_RECIPE.lr,
        help=f"default {CPU_RECIPE.lr:g} (the CPU recipe)",
    )
    p.add_argument(
        "--val-limit",
        type=int,
        default=_DEMO_VAL_FRAMES,
        metavar="N",
        help=f"validation frames scored at every epoch end (default {_DEMO_VAL_FRAMES}, "
        "evenly spread; the best epoch's model is kept)",
    )


#: Demo training length in passes over its 165 training frames (~120 steps of the CPU recipe's
#: whole 320x180 frames): what four models fit in the demo's 10 minutes on 2 cores; the
#: validation after each epoch keeps the best one's model.
_DEMO_EPOCHS = 6
#: Validation frames scored after each epoch (of ~90, evenly spread: each light, each place).
_DEMO_VAL_FRAMES = 30
#: Seconds per sequence: TOMD's 0.2 m/s over a 20 m route, one frame a second.
_DEMO_DURATION_S = 100.0
#: The demo world's LiDAR and camera rate: TOMD's key frames (one in ten of 10 Hz).
_DEMO_HZ = 1.0
# RGB only, the paper's best setting (mixed RGB + rgD_d) and early rgD_d fusion: on the
# synthetic world early fusion is the row that beats RGB at low lux (see the README)
_DEMO_MODELS = (
    "dmf_none_rgb_rgb",
    "dmf_cross_rgb_dd",
    "dmf_mixed_rgb_rgdd",
    "dmf_early_rgdd_rgdd",
)


def _cmd_demo(args: argparse.Namespace) -> int:
    require_models_extra("the training part of the demo")
    with _datasets_bars_off():
        return _run_demo(args)


@contextlib.contextmanager
def _datasets_bars_off() -> Iterator[None]:
    """Silence ``datasets``' own bars ("Generating test split: ...", one per load) inside.

    The demo loads splits dozens of times; its own steps and bars are what a
    newcomer should read. The previous setting comes back on exit.
    """
    import datasets  # heavy: pyarrow, the demo imports it anyway

    was_off = datasets.are_progress_bars_disabled()
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        if not was_off:
            datasets.enable_progress_bars()


def _run_demo(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out: Path = args.out
    for name in args.models:
        model_zoo.get_model_spec(name)  # unknown names fail before any work
    steps = 3 + len(args.models)
    cfg = _synthesise(args, steps)
    repo = _convert(
        out,
        _leakfree_splits(cfg, out / "splits.csv", args.test_m, args.buffer_m),
        steps,
        args.quiet,
    )
    results: list[Path] = []
    for i, name in enumerate(args.models):
        results.append(_train_and_score(name, f"[{3 + i}/{steps}]", args, cfg.image_size, repo))
    print(f"[{steps}/{steps}] leaderboard and figures")
    _leaderboard(out, results)
    figures = _demo_figures(out, repo, results, cfg.image_size)
    print(f"  figures: {', '.join(str(f) for f in figures)}")
    took = time.perf_counter() - t0
    print(f"done in {took:.0f} s: data in {out}, leaderboard in {out / 'leaderboard'}")
    return 0


def _synthesise(args: argparse.Namespace, steps: int) -> Any:
    """Step 1: the synthetic world's bags, masks and released folders under ``args.out``."""
    # heavy: numpy, rosbags, cv2 (synthesis)
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = SynthConfig(
        seed=args.seed, duration_s=args.duration, lidar_hz=_DEMO_HZ, camera_hz=_DEMO_HZ
    )
    if args.image_size is not None:
        cfg = replace(cfg, image_size=args.image_size)
    cfg = cfg.validated()
    out = args.out
    print(f"[1/{steps}] synthesising {cfg.sequences} sequences x {cfg.duration_s:g} s into {out}")
    for s in write_synth(out, cfg, SynthOptions(overwrite=True), progress=not args.quiet):
        lux = f"lux {s.lux_min:.2f}..{s.lux_max:.1f}"
        print(f"  {s.name}: {s.lidar_frames} frames, {s.masks} masks, {lux}")
    return cfg


def _convert(out: Path, splits: Path, steps: int, quiet: bool) -> Path:
    """Step 2: the bags as a dataset repository ``out/tomd``, split by ``splits``."""
    from tomd_datasets.dataset import ConvertOptions, convert  # heavy: datasets, pyarrow

    repo = out / "tomd"
    print(f"[2/{steps}] converting the bags into a dataset repository at {repo}")
    result = convert(
        [out / "bags"],
        repo,
        ConvertOptions(splits=splits, overwrite=True, progress=not quiet),
    )
    print("  " + result.summary().replace("\n", "\n  "))
    return repo


def _train_and_score(
    name: str, step: str, args: argparse.Namespace, stored: tuple[int, int], repo: Path
) -> Path:
    """Train model ``name`` (tiny), save it, score it on the test split; its result file."""
    # heavy: torch (training and evaluation)
    from model_zoo.benchmark import (
        TrainConfig,
        evaluate_model,
        format_result,
        train,
        write_model_card,
        write_result,
    )

    out: Path = args.out
    size = args.size or stored
    seen = f"{size[0]}x{size[1]}" + (f" ({args.crop[0]}x{args.crop[1]} crops)" if args.crop else "")
    print(
        f"{step} training {name} (tiny) at {seen}, {args.epochs} epochs ({args.optimizer}, "
        f"lr {args.lr:g}), validating after each; then scoring it on the train and test splits"
    )
    run = train(
        TrainConfig(
            model=name,
            data=str(repo),
            out=out / "runs" / name,
            size=args.size,
            **{
                **CPU_RECIPE.settings(),
                "crop": args.crop,
                "batch_size": args.batch_size,
                "optimizer": args.optimizer,
                "lr": args.lr,
            },
            epochs=args.epochs,
            seed=args.seed,
            val_limit=args.val_limit,
            tensorboard=False,
            progress=not args.quiet,
        )
    )
    # the kept model with its training.json (the step it comes from and its validation)
    shutil.copytree(run.out / "model", out / "models" / name, dirs_exist_ok=True)
    best = (
        f"best validation IoU {100 * run.best_iou:.1f} at step {run.best_step}"
        if (run.best_iou is not None)
        else "no validation"
    )
    print(
        f"  {run.steps} steps in {run.seconds:.0f} s, loss {run.losses[0]:.3f} -> "
        f"{run.losses[-1]:.3f}; {best}; saved to {out / 'models' / name}"
    )
    fit = evaluate_model(run.model, str(repo), split="train", input_size=args.size, progress=False)
    res = evaluate_model(
        run.model,
        str(repo),
        input_size=args.size,
        weights=str(out / "models" / name),
        save_predictions=out / "predictions" / name,
        progress=not args.quiet,
    )
    print(
        f"  IoU on its own training frames {_pct(fit['overall']['iou'])}, "
        f"on the test split {_pct(res['overall']['iou'])} ("
        + ", ".join(f"{lv} {_pct(e['iou'])}" for lv, e in res["by_illumination"].items())
        + ")"
    )
    print("  " + format_result(res).replace("\n", "\n  "))
    path = write_result(res, out / "results" / f"{name}.json")
    write_model_card(
        run.model, res, out / "models" / name, training_data="tomd demo: synthetic TOMD, train"
    )
    return path


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def _leaderboard(out: Path, results: list[Path]) -> None:
    """The last step's tables: ``out/leaderboard`` (Markdown, CSV, the page), printed too."""
    # heavy: torch (the benchmark package)
    from model_zoo.benchmark import write_leaderboard_site
    from model_zoo.benchmark.leaderboard import Leaderboard, load_results

    board = Leaderboard(load_results(results))
    board.write(out / "leaderboard")
    print(f"  leaderboard page: {write_leaderboard_site(results, out / 'leaderboard')}")
    print(board.table4())
    print()
    print(board.table3())


def _leakfree_splits(cfg: Any, path: Path, test_m: float, buffer_m: float) -> Path:
    """Write the demo's split file: one test stretch of the route, validation margins, train."""
    from tomd_datasets.synth.splits import (
        distances_to_train,
        frame_places,
        leakfree_splits,
        place_test_stretches,
        write_split_file,
    )

    places = frame_places(cfg)
    stretches = place_test_stretches(cfg, places, test_m, buffer_m)
    splits = leakfree_splits(places, stretches, buffer_m)
    where = ", ".join(f"{a:.1f}-{b:.1f} m" for a, b in stretches)
    d = distances_to_train(places, splits)
    counts = {k: list(splits.values()).count(k) for k in ("train", "validation", "test")}
    print(
        f"  split by place: test stretch {where} of the route, {buffer_m:g} m validation margins; "
        f"{counts['train']} train / {counts['validation']} validation / {counts['test']} test "
        f"frames; every test camera is {min(d):.1f} m or more from every training camera"
    )
    return write_split_file(path, splits)


def _demo_figures(
    out: Path, repo: Path, results: list[Path], image_size: tuple[int, int]
) -> list[Path]:
    """Overlays (one test frame per level), LiDAR on the image, lux over time, IoU vs lux,
    the models' learning curves and the camera model's pictures."""
    # heavy: matplotlib (figures), datasets, numpy
    import datasets
    import numpy as np

    from model_zoo.benchmark import figures, read_result
    from tomd_datasets.dataset import load
    from tomd_datasets.labels import load_mask

    figdir = out / "figures"
    loaded = [read_result(p) for p in results]
    test = load(str(repo), "annotated", split="test", modalities=("rgb", "sparse_depth"))
    picks: dict[int, int] = {}
    for i in range(len(test)):
        picks.setdefault(int(test[i]["illumination"]), i)
    rows: list[dict[str, Any]] = []
    preds: dict[str, list[Any]] = {r["submission"]["name"]: [] for r in loaded}
    for level in sorted(picks):
        row = test[picks[level]]
        rgb = row["rgb"].numpy().transpose(1, 2, 0)
        name = (
            ILLUMINATION_LEVELS[level] if 0 <= level < len(ILLUMINATION_LEVELS) else UNKNOWN_LEVEL
        )
        rows.append(
            {
                "rgb": rgb,
                "mask": row["mask"].numpy(),
                "title": f"{name}, {float(row['lux']):.0f} lx",
            }
        )
        for r in loaded:
            model = r["submission"]["name"]
            path = out / "predictions" / model / row["sequence"] / f"{row['timestamp_ns']}.png"
            preds[model].append(load_mask(path))
    made = [figures.prediction_overlays(figdir / "predictions.png", rows, preds)]
    first = test[0]
    made.append(
        figures.lidar_overlay(
            figdir / "lidar_on_image.png",
            first["rgb"].numpy().transpose(1, 2, 0),
            first["sparse_depth"].numpy()[0],
        )
    )
    seqs = datasets.load_dataset(str(repo), "sequences")
    series = {}
    for name, split in seqs.items():
        cols = split.select_columns(["timestamp_ns", "lux"])
        t = np.asarray(cols["timestamp_ns"], dtype=np.int64)
        lux = np.asarray([np.nan if v is None else v for v in cols["lux"]], dtype=np.float64)
        series[name] = ((t - t.min()) / 1e9, lux)
    made.append(figures.lux_over_time(figdir / "lux_over_time.png", series))
    made.append(figures.iou_vs_lux(figdir / "iou_vs_lux.svg", loaded))
    logs = {
        r["submission"]["name"]: json.loads(
            (out / "runs" / r["submission"]["name"] / "train_log.json").read_text("utf-8")
        )
        for r in loaded
    }
    made.append(figures.learning_curves(figdir / "learning_curves.png", logs))
    # The camera model behind the synthetic images: one view under falling light, SNR vs lux.
    made.append(figures.camera_lux_views(figdir / "camera_lux_views.png", size=image_size))
    made.append(figures.camera_snr(figdir / "camera_snr.png", size=image_size))
    return made
