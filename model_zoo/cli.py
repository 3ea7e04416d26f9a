"""The ``tomd`` command: the model verbs (``train``, ``evaluate``, ``predict``, ``leaderboard``),
the ``demo``, and the data verbs of :mod:`tomd_datasets.cli` put together.

:func:`main` is the ``tomd`` console script. It sits on top of both packages:
the data verbs are defined in ``tomd_datasets`` (which never imports the zoo),
the model verbs here. Each verb's ``func`` returns the exit status and raises
``TomdError`` subclasses for bad input (printed as one line, exit 2). Building
the parser imports no torch: ``tomd --help`` and the data verbs stay light, and
each model verb imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from model_zoo import demo
from model_zoo._train_args import add_recipe_args, add_run_args, add_validation_args, apply_recipe
from model_zoo.errors import require_models_extra
from tomd_datasets import cli as data_cli
from tomd_datasets.cliargs import add_recording_args, size, topic_map
from tomd_datasets.errors import ConfigError
from tomd_datasets.illumination import LOW_MAX_LUX, MEDIUM_MAX_LUX

if TYPE_CHECKING:
    from model_zoo.benchmark.train import TrainResult

__all__ = ["add_parsers", "build_parser", "main"]

_DESCRIPTION = """\
Read, convert and benchmark TOMD, the Trail-based Off-road Multimodal Dataset
(ROS1 bags, ROS2/MCAP and the public release's extracted folders).

New here? `tomd demo` makes a small synthetic TOMD and runs the pipeline on it.
"""


def _size_arg(text: str) -> tuple[int, int]:
    return size(text, "--size")


def _train_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "train",
        help="train a registered model on a converted dataset (SGD, checkpoints, resume, DDP)",
        description="Train MODEL (see model_zoo.list_models()) on a split of a converted TOMD "
        "repository. Defaults are the paper's: SGD with momentum 0.9, lr 0.001, batch 40, "
        "a backbone starting from torchvision's ImageNet ResNet-50 (timm/resnet50.tv_in1k, "
        "fetched through the Hugging Face Hub once, then from its cache), plus a poly "
        "schedule, weight decay 1e-4, horizontal flips and a brightness gain; mixed "
        "precision on CUDA. "
        "Scores the validation split while it trains (the metric of `tomd evaluate`: pooled "
        "IoU per illumination level and overall, and the loss) and keeps the best model. "
        "Writes OUT/checkpoints/last.pt (each epoch and every --checkpoint-every steps), "
        "OUT/model (save_pretrained: config.json + model.safetensors + training.json, which "
        "names the step: the best by validation IoU, else the last model), OUT/model_last, "
        "OUT/train_log.json (the curves, the best step), OUT/curves.png and TensorBoard events "
        "in OUT/tensorboard/ (`tensorboard --logdir OUT`). "
        "Several GPUs: run the same command under `torchrun --nproc_per_node N` "
        "(DistributedDataParallel; --batch-size is the global batch).",
    )
    p.add_argument("model", help="registry name, e.g. dmf_mixed_rgb_rgdd")
    p.add_argument("data", help="converted repository (folder or Hub id ORG/NAME)")
    p.add_argument("--out", type=Path, required=True, help="run folder")
    p.add_argument("--config", default="annotated", help="dataset config (default annotated)")
    p.add_argument("--split", default="train", help="split to train on (default train)")
    p.add_argument(
        "--size", type=_size_arg, metavar="WxH", help="training resolution (default: stored)"
    )
    p.add_argument(
        "--cache-resized",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="read frames from a copy of the split stored at --size, made once with "
        "datasets' Dataset.map and cached by its fingerprint (same tensors, no full-size "
        "decodes each epoch); default: on with --size, off with --limit",
    )
    p.add_argument(
        "--crop",
        type=_size_arg,
        metavar="WxH",
        help="train on random WxH crops of the (resized) frames (default: whole frames)",
    )
    p.add_argument(
        "--tiny",
        action="store_true",
        help="the model's tiny variant (small backbone; CPU); starts from random weights "
        "unless --pretrained-backbone is given",
    )
    p.add_argument(
        "--pretrained-backbone",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="start the backbone from ImageNet weights through the Hub (timm/resnet50.tv_in1k "
        "for the paper's ResNet-50; timm's default weights for other backbones); default: on "
        "for full-size DMF models, off with --tiny and for OFF-Net (no MiT weights exist)",
    )
    p.add_argument(
        "--backbone-weights",
        type=Path,
        metavar="FILE",
        help="the ImageNet weights from a local file instead of the Hub (safetensors, or a "
        "torch .pth/.bin state dict of the plain timm/torchvision model; its classifier is "
        "ignored, every other tensor must fit); implies --pretrained-backbone",
    )
    add_recipe_args(p)
    add_validation_args(p)
    add_run_args(p)
    p.set_defaults(func=_cmd_train)


def _cmd_train(args: argparse.Namespace) -> int:
    require_models_extra("tomd train")
    apply_recipe(args)
    from model_zoo.benchmark.train import TrainConfig, train  # heavy: torch

    _quiet_datasets(args.quiet)

    cfg = TrainConfig(
        model=args.model,
        data=args.data,
        out=args.out,
        config=args.config,
        split=args.split,
        size=args.size,
        cache_resized=args.cache_resized,
        crop=args.crop,
        tiny=args.tiny,
        epochs=args.epochs,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        lr=args.lr,
        optimizer=args.optimizer,
        dice_weight=args.dice_weight,
        momentum=args.momentum,
        weight_decay=args.weight_decay,
        schedule=args.schedule,
        pretrained_backbone=args.pretrained_backbone,
        backbone_weights=args.backbone_weights,
        amp=args.amp,
        hflip=not args.no_flip,
        gain=None if args.no_gain else args.gain,
        seed=args.seed,
        num_workers=args.workers,
        device=args.device,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        limit=args.limit,
        progress=not args.quiet,
        val_split=args.val_split,
        val_every=args.val_every,
        val_limit=args.val_limit,
        patience=args.patience,
        tensorboard=not args.no_tensorboard,
    )
    result = train(cfg)
    if result.model_dir is not None:
        print(_train_summary(args.model, result))
    return 0


def _train_summary(model: str, result: TrainResult) -> str:
    """The lines ``tomd train`` ends with: steps, loss, where the model is, the best step."""
    from model_zoo.benchmark._validation import format_iou  # heavy: torch (as train)

    last = f"{result.losses[-1]:.4f}" if result.losses else "-"
    stopped = " (stopped early: no better validation IoU)" if result.stopped_early else ""
    lines = [
        f"{model}: {result.steps} steps{stopped}, last loss {last}, {result.seconds:.0f} s; "
        f"model in {result.model_dir}"
    ]
    if result.best_step is not None:
        best = next(e for e in result.validation if e["step"] == result.best_step)
        lines.append(
            f"  best: step {result.best_step} of {result.steps}, validation IoU % "
            f"{format_iou(best['iou'])} (last model in {result.last_dir})"
        )
    return "\n".join(lines)


# -- evaluate ---------------------------------------------------------------------------------


def _evaluate_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score a model or a predictions folder on a split; writes a versioned result",
        description="One confusion matrix over all pixels of the split at the stored "
        "resolution (ORFD convention; metric version in the result), overall and per "
        f"illumination level (low < {LOW_MAX_LUX:g} lx, medium, "
        f"high > {MEDIUM_MAX_LUX / 1000:g} klx): accuracy, precision, "
        "recall, IoU and F1 of the traversable class, and frames/s for a model. Give "
        "--model and/or --weights (a save_pretrained folder or Hub id), or --predictions "
        "DIR/<sequence>/<timestamp_ns>.png: the split's frames are scored, predictions of "
        "other frames counted and named (one line), a split frame without one refused. "
        "With --annotations ANN, DATA is the recordings instead (bags, released folders): "
        "the predictions are scored against the annotation masks, matched to their frames "
        "as tomd convert matches them, each frame's level from the recording's lux.",
    )
    p.add_argument(
        "data",
        nargs="+",
        help="converted repository (folder or Hub id ORG/NAME); with --annotations, the "
        "recordings the annotations are of",
    )
    what = p.add_argument_group("what to score")
    what.add_argument("--model", help="registry name (with --weights: checked against them)")
    what.add_argument("--weights", help="save_pretrained folder or Hub id ORG/NAME")
    what.add_argument("--predictions", type=Path, help="folder of predicted masks")
    what.add_argument(
        "--annotations",
        type=Path,
        metavar="ANN",
        help="with --predictions: score against this annotation folder (ANN/<sequence>/"
        "<stamp>.png, as tomd synth writes it) instead of a converted split",
    )
    what.add_argument("--tiny", action="store_true", help="with --model alone: the tiny variant")
    p.add_argument("--config", default="annotated", help="dataset config (default annotated)")
    p.add_argument("--split", default="test", help="split (default test)")
    p.add_argument(
        "--size", type=_size_arg, metavar="WxH", help="model input size (default: stored)"
    )
    p.add_argument("--batch-size", type=int, default=8, help="frames per forward (default 8)")
    p.add_argument("--device", help="cpu, cuda, ... (default: GPU if any)")
    p.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    p.add_argument("--name", help="submission name in tables (default: model / folder name)")
    p.add_argument("--out", type=Path, help="result JSON to write")
    p.add_argument("--save-predictions", type=Path, help="also write the predicted masks here")
    p.add_argument(
        "--update-card",
        action="store_true",
        help="with --weights FOLDER: write the result's per-illumination metrics into its "
        "model card (README.md, text and the Hub's model-index)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    require_models_extra("tomd evaluate")
    # heavy: torch
    import model_zoo
    from model_zoo.benchmark.evaluate import (
        evaluate_model,
        evaluate_predictions,
        format_result,
        load_model,
        write_result,
    )

    _quiet_datasets(args.quiet)

    if args.predictions is not None and (args.model or args.weights):
        raise ConfigError("give --predictions, or --model/--weights, not both")
    if args.annotations is not None and args.predictions is None:
        raise ConfigError("--annotations scores a --predictions folder; give both")
    if args.update_card and not (args.weights and Path(args.weights).is_dir()):
        raise ConfigError("--update-card needs --weights FOLDER (a local save_pretrained folder)")
    if args.annotations is not None:
        from model_zoo.benchmark import evaluate_annotations

        result = evaluate_annotations(
            args.predictions, args.annotations, args.data, name=args.name, progress=not args.quiet
        )
    elif len(args.data) != 1:
        raise ConfigError(
            f"give one converted repository, not {len(args.data)} (several recordings go with "
            "--predictions DIR --annotations ANN)"
        )
    elif args.predictions is not None:
        result = evaluate_predictions(
            args.predictions,
            args.data[0],
            split=args.split,
            config=args.config,
            name=args.name,
            progress=not args.quiet,
        )
    else:
        if not (args.model or args.weights):
            raise ConfigError("nothing to score: give --model, --weights or --predictions")
        kwargs: dict[str, Any] = {}
        if args.tiny and args.model and not args.weights:
            kwargs = dict(model_zoo.get_model_spec(args.model).tiny_kwargs)
        model = load_model(args.model, args.weights, **kwargs)
        result = evaluate_model(
            model,
            args.data[0],
            split=args.split,
            config=args.config,
            input_size=args.size,
            batch_size=args.batch_size,
            device=args.device,
            num_workers=args.workers,
            weights=args.weights,
            save_predictions=args.save_predictions,
            progress=not args.quiet,
        )
        if args.name:
            result["submission"]["name"] = args.name
    print(format_result(result))
    if args.out is not None:
        print(f"wrote {write_result(result, args.out)}")
    if args.update_card:
        from model_zoo.benchmark.cards import write_model_card  # heavy: torch (benchmark)

        print(f"wrote {write_model_card(model, result, args.weights)}")
    return 0


# -- predict ----------------------------------------------------------------------------------


def _seconds_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text!r}")
    return value


def _predict_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "predict",
        help="run a model on any recording: masks, an overlay video, a latency report",
        description="Run a model on every frame of SRC (ROS1 bags, ROS2 folders, MCAP, released "
        "folders; no annotations needed). Frames come from the same assembly as conversion (the "
        "LiDAR clock; a recording without LiDAR gives them on the left camera's clock, for a "
        "model that reads no depth); D_s, D_d, rgD and RGB are computed on the fly at the "
        "model's input size by the training path's own code. Writes "
        "OUT/masks/<sequence>/<timestamp_ns>.png in the "
        "annotation palette (score them with `tomd evaluate DATA --predictions OUT/masks`), "
        "OUT/overlay/<sequence>.mp4 (the left image with the predicted trail in red) and "
        "OUT/predict.json (per-stage latency, median and p95; frames/s; real-time factor "
        "against the LiDAR's 10 Hz); with --recording, a copy of the bag with the masks and "
        "overlays added, for Foxglove or rviz. Ctrl-C leaves what was written complete.",
    )
    p.add_argument("src", nargs="+", help="bags, MCAP files, ROS2 bag folders or released folders")
    p.add_argument(
        "--weights",
        required=True,
        help="a `tomd train` run folder (or its model/), a save_pretrained folder, a Hub id "
        "ORG/NAME, or an .onnx file from model_zoo.export",
    )
    p.add_argument("--model", help="registry name (checked against the weights)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--backend",
        choices=["torch", "onnx"],
        help="torch (default) or ONNX Runtime (default for an .onnx file; a torch model is "
        "exported to OUT/model.onnx first)",
    )
    p.add_argument("--device", help="cpu, cuda, cuda:1 (default: GPU if any)")
    p.add_argument(
        "--size",
        type=_size_arg,
        metavar="WxH",
        help="model input size (default: the run's training size from train_log.json, an ONNX "
        "graph's own size, else the images' size)",
    )
    p.add_argument("--every", type=int, default=1, help="predict every Nth frame (default 1)")
    p.add_argument(
        "--start", type=_seconds_arg, metavar="S", help="from S seconds after the recording starts"
    )
    p.add_argument(
        "--end", type=_seconds_arg, metavar="S", help="up to S seconds after the recording starts"
    )
    add_recording_args(p, annotations=False)
    p.add_argument("--no-overlay", action="store_true", help="no overlay video")
    p.add_argument(
        "--recording",
        type=Path,
        metavar="FILE",
        help="also write FILE.mcap (ROS2) or FILE.bag (ROS1): the source bag's messages plus "
        "/tomd/traversable/mask (Image, mono8, 255 = trail) and "
        "/tomd/traversable/overlay/compressed, stamped as the left image (one bag SRC)",
    )
    p.add_argument(
        "--recording-overlay",
        choices=["jpeg", "png"],
        default="jpeg",
        help="the recorded overlay's compression (default jpeg)",
    )
    p.add_argument(
        "--no-pipeline",
        action="store_true",
        help="run the stages one after another (default: reading and depth for the next "
        "frames and writing the last ones run beside the model; the same masks)",
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="the model's intra-op threads (torch or ONNX Runtime; default: theirs)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_predict)


def _cmd_predict(args: argparse.Namespace) -> int:
    require_models_extra("tomd predict")
    from model_zoo.predict import PredictConfig, RuntimeOptions, predict  # heavy: torch

    cfg = PredictConfig(
        sources=tuple(args.src),
        weights=args.weights,
        out=args.out,
        model=args.model,
        backend=args.backend,
        device=args.device,
        size=args.size,
        every=args.every,
        start_s=args.start,
        end_s=args.end,
        topic_map=topic_map(args),
        calibration=args.calib,
        scale_calibration=args.scale_calib,
        completion=args.completion,
        overlay=not args.no_overlay,
        recording=args.recording,
        recording_overlay=args.recording_overlay,
        pipeline=not args.no_pipeline,
        runtime=RuntimeOptions(threads=args.threads),
        progress=not args.quiet,
    )
    report = predict(cfg)
    d = report.to_dict()
    frame = d["latency"]["frame"]
    median = "-" if frame["median_ms"] is None else f"{frame['median_ms']:.0f}"
    print(
        f"{report.frames} frames from {len(report.sources)} recording(s), "
        f"{report.fps:.2f} frames/s (real-time factor {d['realtime_factor']:.2f} at 10 Hz; "
        f"median {median} ms a frame); wrote {args.out}"
    )
    return 0


# -- leaderboard ------------------------------------------------------------------------------


def _leaderboard_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "leaderboard",
        help="render the paper's Tables III and IV and a ranking from result files",
        description="Validate every RESULT (format and metric version, split, dataset "
        "version, frame count, internal consistency; a rejected file is named with the "
        "reason) and print Table III (model vs model, with FPS), Table IV (per illumination "
        "level and fusion setting; best bold, second underlined) and a ranking as Markdown. "
        "--out DIR also writes leaderboard.md and CSV files, --html DIR a static web page.",
    )
    p.add_argument("results", nargs="+", type=Path, help="result JSON files (tomd evaluate --out)")
    p.add_argument("--split", default="test", help="the leaderboard's split (default test)")
    p.add_argument(
        "--data", help="the repository the leaderboard is for: results must match its version"
    )
    p.add_argument("--config", default="annotated", help="with --data: its config")
    p.add_argument("--out", type=Path, help="folder for leaderboard.md and CSV files")
    p.add_argument(
        "--html",
        type=Path,
        metavar="DIR",
        help="also write a static site: DIR/index.html (sortable tables per level, charts, "
        "the metric and how to submit; nothing fetched), the result files, and a README.md "
        "for a Hugging Face static Space",
    )
    p.add_argument("--title", default="TOMD leaderboard", help="with --html: the page's title")
    p.set_defaults(func=_cmd_leaderboard)


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    require_models_extra("tomd leaderboard")
    # heavy: torch (the result identity comes from the evaluation module)
    from model_zoo.benchmark.evaluate import dataset_identity
    from model_zoo.benchmark.leaderboard import Leaderboard, load_results

    reference = None if args.data is None else dataset_identity(args.data, args.config, args.split)
    board = Leaderboard(load_results(args.results, split=args.split, dataset=reference))
    print(board.markdown())
    if args.out is not None:
        for path in board.write(args.out):
            print(f"wrote {path}")
    if args.html is not None:
        from model_zoo.benchmark.site import write_leaderboard_site  # heavy: torch (benchmark)

        site = write_leaderboard_site(
            args.results, args.html, split=args.split, dataset=reference, title=args.title
        )
        print(f"wrote {site}")
    return 0


def _quiet_datasets(quiet: bool) -> None:
    """``--quiet``: no ``datasets`` progress bars ("Generating train split") either."""
    if quiet:
        import datasets  # heavy: datasets (seconds); only when the verb runs

        datasets.disable_progress_bars()


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``train``, ``evaluate``, ``predict`` and ``leaderboard``."""
    _train_parser(sub)
    _evaluate_parser(sub)
    _predict_parser(sub)
    _leaderboard_parser(sub)


def _all_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    demo.add_parser(sub)
    data_cli.add_parsers(sub, extra=[add_parsers])


def build_parser() -> argparse.ArgumentParser:
    """The ``tomd`` parser: every verb of both packages."""
    return data_cli.build_parser([_all_parsers], _DESCRIPTION)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``tomd``; returns the exit status (0 ok, 2 bad input, 130 interrupted)."""
    return data_cli.run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
