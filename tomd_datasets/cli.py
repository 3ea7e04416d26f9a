"""The ``tomd`` command: one verb per job.

Every verb explains itself with ``tomd VERB --help``. Errors the program expects
(bad input, a damaged bag, a missing stream) print one line and exit with 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tomd_datasets.errors import ConfigError, TomdError

__all__ = ["main"]

EXIT_BAD_INPUT = 2

_DESCRIPTION = """\
Read, convert and benchmark TOMD, the Trail-based Off-road Multimodal Dataset
(ROS1 bags, ROS2/MCAP and the public release's extracted folders).

New here? `tomd demo` makes a small synthetic TOMD and runs the pipeline on it.
"""


def _size(text: str, what: str) -> tuple[int, int]:
    try:
        a, b = text.lower().split("x")
        out = (int(a), int(b))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must look like 320x180, got {text!r}") from None
    if min(out) <= 0:
        raise argparse.ArgumentTypeError(f"{what} must be positive, got {text!r}")
    return out


def _topic_map(args: argparse.Namespace) -> object:
    from tomd_datasets.sources import Stream, default_topic_map, load_topic_map

    tm = load_topic_map(args.topics) if args.topics else default_topic_map()
    for item in args.topic or []:
        name, sep, topic = item.partition("=")
        if not sep or not topic:
            raise ConfigError(f"--topic expects STREAM=TOPIC, got {item!r}")
        try:
            stream = Stream(name)
        except ValueError:
            raise ConfigError(
                f"--topic: unknown stream {name!r}; "
                f"streams are {', '.join(s.value for s in Stream)}"
            ) from None
        tm = tm.with_topic(stream, topic)
    return tm


def _add_topic_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--topics",
        metavar="FILE",
        help="topic/sensor map (TOML) replacing the shipped defaults for the streams it names; "
        "see tomd_datasets/data/topics.toml",
    )
    p.add_argument(
        "--topic",
        action="append",
        metavar="STREAM=TOPIC",
        help="use TOPIC for STREAM (lidar, left, right, imu, gnss, lux, cmd_vel); repeatable",
    )


# -- synth ----------------------------------------------------------------------------


def _synth_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "synth",
        help="write a procedural mini-TOMD (bags and/or the released layout)",
        description="Generate a synthetic trail world, deterministic from --seed, and record it "
        "the way the TOMD rig does: Ouster-like LiDAR, ZED X stereo, IMU, RTK GNSS, lux meter "
        "and teleop commands, plus palette traversability masks. The default is a small set "
        "(3 sequences x 10 s, 320x180 images, 32x512 LiDAR) written in well under a minute; "
        "--full-size gives the real sizes (9 x 5 min, 1920x1080, 128x2048).",
    )
    p.add_argument("out", type=Path, help="output folder (bags/, TOMD/, annotations/, synth.json)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--sequences", type=int, help="number of sequences (default 3)")
    p.add_argument("--duration", type=float, help="seconds per sequence (default 10)")
    p.add_argument(
        "--image-size",
        type=lambda s: _size(s, "--image-size"),
        metavar="WxH",
        help="camera resolution (default 320x180; full 1920x1080)",
    )
    p.add_argument(
        "--lidar",
        type=lambda s: _size(s, "--lidar"),
        metavar="BEAMSxCOLUMNS",
        help="LiDAR beams x columns (default 32x512; full 128x2048)",
    )
    p.add_argument("--full-size", action="store_true", help="9 sequences, 5 min, real sizes")
    p.add_argument("--camera-hz", type=float, help="camera rate (default 10 Hz)")
    p.add_argument("--imu-hz", type=float, help="IMU rate (default 400 Hz)")
    p.add_argument(
        "--annotate-every",
        type=int,
        help="write a mask for every Nth LiDAR frame "
        "(default 1; the real set annotates every 10th)",
    )
    p.add_argument(
        "--format",
        choices=["bag", "released", "both"],
        default="both",
        help="what to write: ROS1 bags, the released extracted layout, or both (default)",
    )
    p.add_argument("--compression", choices=["none", "lz4"], default="none", help="bag chunks")
    p.add_argument(
        "--image-encoding",
        choices=["bgra8", "bgr8", "rgb8", "jpeg", "png"],
        default="bgra8",
        help="bag image encoding; jpeg/png write CompressedImage "
        "(default bgra8, as the ZED driver)",
    )
    p.add_argument(
        "--lux-type",
        choices=["float32", "illuminance", "custom"],
        default="float32",
        help="lux message type in bags: std_msgs/Float32, sensor_msgs/Illuminance or a "
        "bag-defined vendor type (default float32)",
    )
    p.add_argument(
        "--csv-style",
        choices=["plain", "rostopic"],
        default="plain",
        help="released CSVs: named headers in seconds, or `rostopic echo -p` style in ns",
    )
    p.add_argument("--jobs", type=int, default=2, help="parallel worker processes (default 2)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)


def _synth_config(args: argparse.Namespace) -> object:
    from dataclasses import replace

    from tomd_datasets.synth.world import SynthConfig

    cfg = SynthConfig(seed=args.seed)
    if args.full_size:
        cfg = replace(
            cfg,
            sequences=9,
            duration_s=300.0,
            image_size=(1920, 1080),
            lidar_beams=128,
            lidar_columns=2048,
        )
    over: dict[str, object] = {}
    if args.sequences is not None:
        over["sequences"] = args.sequences
    if args.duration is not None:
        over["duration_s"] = args.duration
    if args.image_size is not None:
        over["image_size"] = args.image_size
    if args.lidar is not None:
        over["lidar_beams"], over["lidar_columns"] = args.lidar
    if args.camera_hz is not None:
        over["camera_hz"] = args.camera_hz
    if args.imu_hz is not None:
        over["imu_hz"] = args.imu_hz
    if args.annotate_every is not None:
        over["annotate_every"] = args.annotate_every
    return replace(cfg, **over).validated()  # type: ignore[arg-type]


def _cmd_synth(args: argparse.Namespace) -> int:
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = _synth_config(args)
    formats = ("bag", "released") if args.format == "both" else (args.format,)
    opts = SynthOptions(
        formats=formats,
        compression=args.compression,
        image_encoding=args.image_encoding,
        lux_type=args.lux_type,
        csv_style=args.csv_style,
        jobs=args.jobs,
        overwrite=args.overwrite,
    )
    summaries = write_synth(args.out, cfg, opts, progress=not args.quiet)
    for s in summaries:
        lv = ", ".join(f"{k} {v}" for k, v in s.lux_levels.items())
        print(
            f"{s.name}: {s.lidar_frames} LiDAR frames, {s.images} images, {s.masks} masks, "
            f"lux {s.lux_min:.1f}..{s.lux_max:.1f} ({lv})"
        )
    print(f"wrote {args.out}")
    return 0


# -- inspect ----------------------------------------------------------------------------


def _inspect_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "inspect",
        help="summarise recordings: streams, rates, spans, lux bins",
        description="For each sequence in SRC (bags, ROS2 folders, MCAP files, released "
        "sequence folders, or folders holding them): per stream its topic, type, count, "
        "rate and time span; the lux range and how the LiDAR frames would fall into the "
        "low / medium / high illumination levels; topics the map does not use.",
    )
    p.add_argument("src", nargs="+", help="bags, MCAP files, ROS2 bag folders or released folders")
    _add_topic_args(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_inspect)


def _cmd_inspect(args: argparse.Namespace) -> int:
    from tomd_datasets.inspection import inspect_source
    from tomd_datasets.sources import discover_sources

    tm = _topic_map(args)
    specs = discover_sources(args.src, tm)  # type: ignore[arg-type]
    for spec in specs:
        report = inspect_source(spec, tm, progress=not args.quiet)  # type: ignore[arg-type]
        print(report.to_json() if args.json else report.render())
    return 0


# -- salvage ----------------------------------------------------------------------------


def _salvage_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "salvage",
        help="rebuild a readable bag from a truncated or unindexed one",
        description="A recorder that crashed leaves a bag without an index (or cut off "
        "mid-chunk), which no reader opens. This walks the file record by record, keeps "
        "every complete message, writes a new indexed bag, and reports what was recovered "
        "and what was lost.",
    )
    p.add_argument("bag", type=Path, help="the damaged ROS1 bag")
    p.add_argument("out", type=Path, help="the bag to write")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_salvage)


def _cmd_salvage(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tomd_datasets.sources.salvage import salvage_bag

    size = args.bag.stat().st_size if args.bag.is_file() else 0
    bar = tqdm(total=size, unit="B", unit_scale=True, desc="salvage", disable=args.quiet or None)

    def tick(pos: int) -> None:
        bar.update(pos - bar.n)

    try:
        report = salvage_bag(args.bag, args.out, overwrite=args.overwrite, progress=tick)
    finally:
        bar.close()
    print(report.summary())
    return 0


# -- demo -------------------------------------------------------------------------------


def _demo_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo",
        help="the whole pipeline on a small synthetic TOMD (start here)",
        description="Synthesise a small mini-TOMD (bags and released layout) into OUT, "
        "convert the bags into a Hub-ready dataset repository (OUT/tomd), train the "
        "RGB-only model, the mixed RGB + rgD_d fusion model and the early rgD_d fusion "
        "model (tiny variants, small resolution), evaluate each per illumination level on "
        "the test split, print the leaderboard (Table IV) and write the pictures. About "
        "2.5 minutes on 2 idle CPU cores. "
        "Outputs: OUT/models/<name> (save_pretrained), OUT/results/<name>.json, "
        "OUT/leaderboard/ (Markdown + CSV), OUT/figures/*.png.",
    )
    p.add_argument(
        "out", nargs="?", type=Path, default=Path("tomd-demo"), help="default ./tomd-demo"
    )
    p.add_argument("--seed", type=int, default=0, help="world and training seed (default 0)")
    p.add_argument(
        "--size",
        type=lambda s: _size(s, "--size"),
        default=(160, 96),
        metavar="WxH",
        help="training / model input resolution (default 160x96; scoring is at 320x180)",
    )
    p.add_argument("--epochs", type=int, default=_DEMO_EPOCHS, help=f"default {_DEMO_EPOCHS}")
    p.add_argument("--batch-size", type=int, default=8, help="default 8")
    p.add_argument("--lr", type=float, default=0.01, help="default 0.01 (tiny models from scratch)")
    p.add_argument("--duration", type=float, help="seconds per sequence (default 10)")
    p.add_argument(
        "--image-size",
        type=lambda s: _size(s, "--image-size"),
        metavar="WxH",
        help="synthetic camera resolution (default 320x180)",
    )
    p.add_argument(
        "--models",
        type=lambda s: tuple(m.strip() for m in s.split(",") if m.strip()),
        default=_DEMO_MODELS,
        metavar="A,B,...",
        help=f"registry names to train and compare (default {','.join(_DEMO_MODELS)})",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_demo)


#: Demo training length: enough for both tiny models to converge on 240 frames.
_DEMO_EPOCHS = 10
# RGB only, the paper's best setting (mixed RGB + rgD_d) and early rgD_d fusion: on the
# synthetic world early fusion is the row that beats RGB at low lux (see the README)
_DEMO_MODELS = ("dmf_none_rgb_rgb", "dmf_mixed_rgb_rgdd", "dmf_early_rgdd_rgdd")


def _cmd_demo(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    t0 = time.perf_counter()
    out: Path = args.out
    try:
        from model_zoo.benchmark import (
            TrainConfig,
            evaluate_model,
            train,
            write_leaderboard_site,
            write_model_card,
            write_result,
        )
        from model_zoo.benchmark.cli import format_result
        from model_zoo.benchmark.leaderboard import Leaderboard, load_results
    except ImportError as err:
        raise ConfigError(
            f"the training part of the demo needs the models extra ({err}): "
            "pip install 'tomd-datasets[models]'"
        ) from err
    import model_zoo

    for name in args.models:
        model_zoo.get_model_spec(name)  # unknown names fail before any work
    cfg = SynthConfig(seed=args.seed)
    if args.duration is not None:
        cfg = replace(cfg, duration_s=args.duration)
    if args.image_size is not None:
        cfg = replace(cfg, image_size=args.image_size)
    cfg = cfg.validated()
    steps = 3 + len(args.models)
    print(f"[1/{steps}] synthesising {cfg.sequences} sequences x {cfg.duration_s:g} s into {out}")
    for s in write_synth(out, cfg, SynthOptions(overwrite=True), progress=not args.quiet):
        lux = f"lux {s.lux_min:.1f}..{s.lux_max:.1f}"
        print(f"  {s.name}: {s.lidar_frames} frames, {s.masks} masks, {lux}")
    repo = out / "tomd"
    print(f"[2/{steps}] converting the bags into a dataset repository at {repo}")
    result = convert([out / "bags"], repo, ConvertOptions(overwrite=True, progress=not args.quiet))
    print("  " + result.summary().replace("\n", "\n  "))
    import datasets

    if args.quiet:
        datasets.disable_progress_bars()
    results: list[Path] = []
    for i, name in enumerate(args.models):
        print(
            f"[{3 + i}/{steps}] training {name} (tiny) at {args.size[0]}x{args.size[1]}, "
            f"{args.epochs} epochs, then evaluating it on the test split"
        )
        run = train(
            TrainConfig(
                model=name,
                data=str(repo),
                out=out / "runs" / name,
                size=args.size,
                tiny=True,
                epochs=args.epochs,
                batch_size=args.batch_size,
                lr=args.lr,
                seed=args.seed,
                progress=not args.quiet,
            )
        )
        run.model.save_pretrained(out / "models" / name)
        print(
            f"  {run.steps} steps in {run.seconds:.0f} s, loss {run.losses[0]:.3f} -> "
            f"{run.losses[-1]:.3f}; saved to {out / 'models' / name}"
        )
        res = evaluate_model(
            run.model,
            str(repo),
            input_size=args.size,
            weights=str(out / "models" / name),
            save_predictions=out / "predictions" / name,
            progress=not args.quiet,
        )
        print("  " + format_result(res).replace("\n", "\n  "))
        results.append(write_result(res, out / "results" / f"{name}.json"))
        write_model_card(
            run.model, res, out / "models" / name, training_data="tomd demo: synthetic TOMD, train"
        )
    print(f"[{steps}/{steps}] leaderboard and figures")
    board = Leaderboard(load_results(results))
    board.write(out / "leaderboard")
    print(f"  leaderboard page: {write_leaderboard_site(results, out / 'leaderboard')}")
    print(board.table4())
    print()
    print(board.table3())
    figures = _demo_figures(out, repo, results)
    print(f"  figures: {', '.join(str(f) for f in figures)}")
    took = time.perf_counter() - t0
    print(f"done in {took:.0f} s: data in {out}, leaderboard in {out / 'leaderboard'}")
    return 0


def _demo_figures(out: Path, repo: Path, results: list[Path]) -> list[Path]:
    """Overlays (one test frame per level), LiDAR on the image, lux over time, IoU vs lux."""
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
        name = ("low", "medium", "high")[level] if 0 <= level < 3 else "unknown"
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
    made.append(figures.iou_vs_lux(figdir / "iou_vs_lux.png", loaded))
    return made


# -- entry point ------------------------------------------------------------------------


def _dataset_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from tomd_datasets.dataset.cli import add_parsers

    add_parsers(sub)


def _benchmark_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        for verb in ("train", "evaluate", "leaderboard"):
            p = sub.add_parser(
                verb, help="(needs the models extra: pip install tomd-datasets[models])"
            )
            p.set_defaults(func=_needs_models)
        return
    from model_zoo.benchmark.cli import add_parsers

    add_parsers(sub)


def _needs_models(args: argparse.Namespace) -> int:
    raise ConfigError(f"tomd {args.verb} needs torch: pip install 'tomd-datasets[models]'")


_PARSERS: list[Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None]] = [
    _demo_parser,
    _synth_parser,
    _inspect_parser,
    _dataset_parsers,
    _benchmark_parsers,
    _salvage_parser,
]


def build_parser() -> argparse.ArgumentParser:
    from tomd_datasets import __version__

    parser = argparse.ArgumentParser(
        prog="tomd",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"tomd-datasets {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for add in _PARSERS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``tomd``; returns the exit status (0 ok, 2 bad input, 130 interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(args.func(args))
    except TomdError as err:
        print(f"tomd {args.verb}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"tomd {args.verb}: interrupted", file=sys.stderr)
        return 130
    except OSError as err:
        # disk full, permission denied, ...: the user's environment, not a bug
        where = f" ({err.filename})" if getattr(err, "filename", None) else ""
        print(f"tomd {args.verb}: error: {err.strerror or err}{where}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
