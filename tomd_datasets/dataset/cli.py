"""The dataset verbs of ``tomd``: ``convert``, ``validate``, ``push``.

:func:`add_parsers` registers them on the main parser's subcommands; each
verb's ``func`` returns the exit status and raises ``TomdError`` subclasses for
bad input (the main CLI prints them as one line and exits with 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tomd_datasets.cliargs import add_recording_args, topic_map
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import ValidationFailedError
from tomd_datasets.errors import ConfigError

__all__ = ["add_parsers"]


def _ratios(text: str) -> tuple[float, float, float]:
    try:
        parts = tuple(float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--split must look like 8:1:1, got {text!r}") from None
    if len(parts) != 3 or min(parts) <= 0:
        raise argparse.ArgumentTypeError(f"--split needs three positive numbers, got {text!r}")
    return parts  # type: ignore[return-value]


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard must look like 0/4, got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    return i, n


def _configs(text: str) -> tuple[str, ...]:
    out = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in out if c not in schema.CONFIGS]
    if bad or not out:
        raise argparse.ArgumentTypeError(
            f"unknown configs {bad}; choose from {', '.join(schema.CONFIGS)}"
        )
    return out


def _convert_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "convert",
        help="convert bags / released folders into a Hub-ready dataset (Parquet + card)",
        description="Assemble frames on the LiDAR clock, project D_s, complete D_d (IP_Basic), "
        "attach masks and illumination, and write a Hugging Face dataset repository into "
        "--out: Parquet shards per config and split plus a README.md dataset card. Afterwards "
        '`datasets.load_dataset("tomd")` loads it from the same directory. Configs: '
        "annotated (labelled frames, seeded 8:1:1 train/validation/test plus test_low/"
        "test_medium/test_high by lux; the default), annotated_by_sequence (whole sequences "
        "per split), sequences (every frame, one split per sequence); every frame is stored "
        "once and the configs share the files. The work runs as shards (one sequence's time "
        "window each) on local processes (--num-proc), on a Ray cluster (--engine ray), or "
        "under any scheduler (--shard I/N, then --publish DIR). An interrupted conversion "
        "leaves nothing load_dataset would read; rerun the same command to finish: finished "
        "shards are not redone.",
    )
    p.add_argument(
        "src",
        nargs="*",
        help="ROS1 bags, MCAP files, ROS2 bag folders, released sequence folders, or folders "
        "holding them (none with --publish)",
    )
    _convert_work_args(p)
    p.add_argument(
        "--out", type=Path, default=Path("tomd"), help="repository folder (default ./tomd)"
    )
    add_recording_args(p)
    _convert_split_args(p)
    p.add_argument(
        "--bad-rows",
        choices=["error", "skip"],
        default="error",
        help="a CSV row that does not read: refuse its sequence (default), or skip it, and a "
        "bag's message that fails to decode with it; every drop is counted by reason and file "
        "in tomd_info.json and printed at the end, one line per reason",
    )
    p.add_argument("--license", default="unknown", help="the card's licence field (Hub id)")
    p.add_argument(
        "--overwrite", action="store_true", help="replace a different conversion in --out"
    )
    p.add_argument(
        "--keep-work",
        action="store_true",
        help=f"keep the work folder OUT/{schema.WORK_DIR} (plan, shard reports)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_convert)


def _convert_work_args(p: argparse.ArgumentParser) -> None:
    """How ``tomd convert``'s shards run: engine, cluster, scheduler arrays, workers, windows."""
    p.add_argument(
        "--publish",
        type=Path,
        metavar="DIR",
        help="publish the shards that ran into DIR (with --shard I/N) and exit",
    )
    p.add_argument(
        "--shard",
        type=_shard,
        metavar="I/N",
        help="run only shards I, I+N, I+2N, ... (0 <= I < N) and do not publish: one job "
        "of a scheduler's array; finish with --publish DIR",
    )
    p.add_argument(
        "--engine",
        choices=["local", "ray"],
        default="local",
        help="run shards as local processes (default) or as Ray tasks (pip install "
        "'tomd-datasets[ray]')",
    )
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="Ray cluster to join, e.g. HEAD:6379 (default: start a private local one); --out "
        "must be on storage every node sees",
    )
    p.add_argument(
        "--num-proc",
        type=int,
        default=1,
        help="local worker processes (default 1); with --engine ray and no --address, the "
        "CPUs of the private Ray cluster",
    )
    p.add_argument(
        "--window",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="time window of one shard of work (default 30 s); files are cut per window",
    )


def _convert_split_args(p: argparse.ArgumentParser) -> None:
    """What ``tomd convert`` writes: configs and how frames are assigned to splits."""
    p.add_argument(
        "--configs",
        type=_configs,
        metavar="LIST",
        help=f"comma-separated configs to write (default all: {','.join(schema.CONFIGS)})",
    )
    p.add_argument("--seed", type=int, default=0, help="split seed (default 0)")
    p.add_argument(
        "--split",
        type=_ratios,
        default=(8.0, 1.0, 1.0),
        metavar="T:V:T",
        help="train:validation:test ratios (default 8:1:1)",
    )
    p.add_argument(
        "--splits",
        type=Path,
        metavar="FILE",
        help="assign the annotated config's labelled frames by time range instead of the "
        "ratios: CSV with header sequence,start_ns,end_ns,split (split: train, validation, "
        "test or skip), e.g. places along the route for a split without leaks",
    )
    p.add_argument(
        "--empty-splits",
        choices=["error", "omit"],
        default="error",
        help="an annotated lux split (test_low/medium/high) with no frames: fail (default) or "
        "leave it out with a note in the card",
    )


def _cmd_convert(args: argparse.Namespace) -> int:
    # heavy: pyarrow, datasets
    from tomd_datasets.dataset.export import ConvertOptions, convert, publish_only

    if args.publish is not None:
        if args.src:
            raise ConfigError("--publish DIR takes no sources (it publishes what DIR holds)")
        result = publish_only(args.publish, keep_work=args.keep_work, progress=not args.quiet)
        print(result.summary())
        return 0
    if not args.src:
        raise ConfigError("tomd convert needs at least one source (or --publish DIR)")
    if args.num_proc < 1:
        raise ConfigError("--num-proc must be at least 1")
    tm = topic_map(args) if (args.topics or args.topic) else None
    opts = ConvertOptions(
        configs=args.configs or schema.CONFIGS,
        explicit_configs=args.configs is not None,
        seed=args.seed,
        ratios=args.split,
        splits=args.splits,
        completion=args.completion,
        window_s=args.window,
        num_proc=args.num_proc,
        engine=args.engine,
        address=args.address,
        shard=args.shard,
        annotations=args.annotations,
        calibration=args.calib,
        scale_calibration=args.scale_calib,
        topic_map=tm,
        empty_splits=args.empty_splits,
        bad_rows=args.bad_rows,
        overwrite=args.overwrite,
        keep_work=args.keep_work,
        license=args.license,
        progress=not args.quiet,
    )
    result = convert(args.src, args.out, opts)
    print(result.summary())
    return 0


def _validate_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "validate",
        help="check a converted or downloaded dataset repository",
        description="Check DIR against its tomd_info.json: format version and schema, the "
        "card's YAML, per-file sha256 recorded at conversion, that every image decodes, depth "
        "within the sensor's range, masks binary, splits disjoint and of the recorded sizes, "
        "and the accounting report. Prints what is wrong, file by file; exits 2 if anything is.",
    )
    p.add_argument("dir", type=Path, nargs="?", default=Path("tomd"), help="default ./tomd")
    p.add_argument("--no-decode", action="store_true", help="skip decoding images (much faster)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    from tomd_datasets.dataset.validate import validate_repository  # heavy: pyarrow, datasets

    rep = validate_repository(args.dir, decode=not args.no_decode, progress=not args.quiet)
    if rep.ok:
        print(rep.render())
        return 0
    for problem in rep.problems:
        print(problem)
    raise ValidationFailedError(
        f"{args.dir}: {len(rep.problems)} problem(s) in {rep.files} files (listed above)"
    )


def _push_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "push",
        help="upload a converted dataset repository to the Hugging Face Hub",
        description="Create (if needed) the dataset repository ORG/NAME on the Hub and upload "
        "DIR's card, tomd_info.json and data/ in one commit, deleting shards of an earlier "
        "upload. First checks every file against tomd_info.json (size and sha256; nothing "
        'is uploaded if one differs). Afterwards `datasets.load_dataset("ORG/NAME")` loads '
        "it. Uses your huggingface_hub login (HF_TOKEN) and HF_ENDPOINT.",
    )
    p.add_argument("dir", type=Path, nargs="?", default=Path("tomd"), help="default ./tomd")
    p.add_argument("--repo", required=True, metavar="ORG/NAME", help="Hub dataset repository id")
    p.add_argument("--private", action="store_true", help="create the repository private")
    p.add_argument("--revision", help="branch to commit to (default main)")
    p.add_argument("--message", help="commit message")
    p.add_argument(
        "--no-verify",
        action="store_true",
        help="check only the files' sizes against tomd_info.json, not their sha256 (faster)",
    )
    p.set_defaults(func=_cmd_push)


def _cmd_push(args: argparse.Namespace) -> int:
    from tomd_datasets.dataset.hub import check_repo_id, push  # heavy: huggingface_hub

    check_repo_id(args.repo)
    oid = push(
        args.dir,
        args.repo,
        revision=args.revision,
        private=args.private,
        commit_message=args.message,
        verify=not args.no_verify,
        progress=True,
    )
    print(f"pushed {args.dir} to {args.repo} (commit {oid[:12]})")
    return 0


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``convert``, ``validate`` and ``push`` on the ``tomd`` subparsers."""
    _convert_parser(sub)
    _validate_parser(sub)
    _push_parser(sub)
