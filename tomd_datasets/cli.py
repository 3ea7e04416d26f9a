"""The data verbs of ``tomd``: ``synth``, ``inspect``, ``view``, ``salvage`` (and, from
:mod:`tomd_datasets.dataset.cli`, ``convert``, ``validate``, ``push``).

Every verb explains itself with ``tomd VERB --help``. Errors the program expects
(bad input, a damaged bag, a missing stream) print one line and exit with 2;
anything else is a bug and keeps its traceback.

The ``tomd`` command itself is :func:`model_zoo.cli.main`, which adds
the model verbs and the demo to these; :func:`main` here runs the data verbs
alone. Building the parser imports nothing heavy (no numpy, torch or datasets):
each verb imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path

from tomd_datasets import __version__
from tomd_datasets.cliargs import (
    EXIT_BAD_INPUT,
    add_recording_args,
    add_topic_args,
    size,
    topic_map,
)
from tomd_datasets.dataset import cli as dataset_cli
from tomd_datasets.errors import TomdError

__all__ = ["EXIT_BAD_INPUT", "add_parsers", "build_parser", "main", "run"]

#: Registers one or more verbs on the ``tomd`` subparsers.
AddParsers = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]

_DESCRIPTION = """\
Read and convert TOMD, the Trail-based Off-road Multimodal Dataset (ROS1 bags,
ROS2/MCAP and the public release's extracted folders): the data verbs of `tomd`.
"""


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
        type=lambda s: size(s, "--image-size"),
        metavar="WxH",
        help="camera resolution (default 320x180; full 1920x1080)",
    )
    p.add_argument(
        "--lidar",
        type=lambda s: size(s, "--lidar"),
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
    from tomd_datasets.synth.world import SynthConfig  # heavy: numpy, the synthetic world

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
    # heavy: numpy, rosbags, cv2
    from tomd_datasets.synth.writers import SynthOptions, synth_summary_text, write_synth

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
    print(synth_summary_text(summaries))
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
        "low / medium / high illumination levels; topics the map does not use; a stream "
        "with several candidate topics, listed with how to choose one (--topic).",
    )
    p.add_argument("src", nargs="+", help="bags, MCAP files, ROS2 bag folders or released folders")
    add_topic_args(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_inspect)


def _cmd_inspect(args: argparse.Namespace) -> int:
    # heavy: numpy, rosbags, cv2
    from tomd_datasets.inspection import inspect_source
    from tomd_datasets.sources import discover_sources

    tm = topic_map(args)
    specs = discover_sources(args.src, tm)
    for spec in specs:
        report = inspect_source(spec, tm, progress=not args.quiet)
        print(report.to_json() if args.json else report.render())
    return 0


# -- view -------------------------------------------------------------------------------


def _view_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "view",
        help="look at a sequence in Rerun: camera, LiDAR, depth, masks, lux, GNSS, IMU",
        description="Log one sequence of SRC (anything tomd inspect reads, its frames assembled "
        "as tomd convert does) or of a converted repository (folder or Hub id ORG/NAME) to a "
        "Rerun recording on its own timeline (the LiDAR stamps, ns): the left image; the LiDAR "
        "as 3D points in the rig frame with the camera as a pinhole from the calibration (the "
        "viewer projects one onto the other); D_s and D_d as depth images; the annotation and "
        "tomd predict's masks as segmentation images; lux and its illumination level; the GNSS "
        "track; the IMU. --save writes an .rrd (the default, SEQUENCE.rrd, where no viewer can "
        "be spawned); --serve serves Rerun's web viewer on 127.0.0.1 until Ctrl-C. Nothing is "
        "sent anywhere: the web viewer's usage statistics are switched off in its address. "
        "Needs the view extra: pip install 'tomd-datasets[view]'.",
    )
    p.add_argument("src", help="a recording (bag, MCAP, ROS2 or released folder) or a repository")
    p.add_argument("--sequence", help="which sequence, when SRC holds several")
    p.add_argument(
        "--predictions",
        type=Path,
        metavar="DIR",
        help="tomd predict's output folder: DIR/masks/<sequence>/<timestamp_ns>.png",
    )
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="write the recording here")
    p.add_argument("--serve", action="store_true", help="serve the web viewer on loopback")
    p.add_argument("--port", type=int, help="web viewer port with --serve (default 9090, Rerun's)")
    p.add_argument("--every", type=int, default=1, help="log every Nth frame (default 1)")
    p.add_argument("--revision", help="Hub revision of a repository")
    add_recording_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_view)


def _cmd_view(args: argparse.Namespace) -> int:
    import time

    from tomd_datasets.view import ViewConfig, view  # heavy: numpy, rosbags, cv2; rerun

    cfg = ViewConfig(
        source=args.src,
        sequence=args.sequence,
        predictions=args.predictions,
        save=args.save,
        serve=args.serve,
        every=args.every,
        annotations=args.annotations,
        calibration=args.calib,
        scale_calibration=args.scale_calib,
        completion=args.completion,
        topic_map=topic_map(args),
        revision=args.revision,
    )
    if args.port is not None:
        cfg = replace(cfg, web_port=args.port)
    report = view(cfg, progress=not args.quiet)
    print(report.summary())
    if args.serve:
        print("serving until Ctrl-C")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            print("stopped")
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
    # heavy: tqdm, numpy, rosbags, cv2
    from tqdm import tqdm

    from tomd_datasets.sources.salvage import salvage_bag

    total = args.bag.stat().st_size if args.bag.is_file() else 0
    bar = tqdm(total=total, unit="B", unit_scale=True, desc="salvage", disable=args.quiet or None)

    def tick(pos: int) -> None:
        bar.update(pos - bar.n)

    try:
        report = salvage_bag(args.bag, args.out, overwrite=args.overwrite, progress=tick)
    finally:
        bar.close()
    print(report.summary())
    return 0


# -- entry point ------------------------------------------------------------------------


def add_parsers(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], extra: Iterable[AddParsers] = ()
) -> None:
    """Register the data verbs on ``tomd``'s subparsers (``extra`` ones before ``salvage``)."""
    _synth_parser(sub)
    _inspect_parser(sub)
    dataset_cli.add_parsers(sub)
    for add in extra:
        add(sub)
    _view_parser(sub)
    _salvage_parser(sub)


def build_parser(
    adders: Iterable[AddParsers] = (add_parsers,), description: str = _DESCRIPTION
) -> argparse.ArgumentParser:
    """The ``tomd`` parser with the verbs ``adders`` register (default: the data verbs)."""
    parser = argparse.ArgumentParser(
        prog="tomd",
        description=description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"tomd-datasets {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for add in adders:
        add(sub)
    return parser


def run(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the verb; the exit status (0 ok, 2 bad input, 130 interrupted)."""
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


def main(argv: Sequence[str] | None = None) -> int:
    """Run the data verbs of ``tomd``; returns the exit status (see :func:`run`)."""
    return run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
