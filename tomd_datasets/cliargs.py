"""Argument types and options shared by the verbs of ``tomd``, in both packages.

The data verbs (:mod:`tomd_datasets.cli`, :mod:`tomd_datasets.dataset.cli`) and
the model verbs (:mod:`model_zoo.cli`) parse sizes, topic maps and how a
recording becomes frames (:func:`add_recording_args`: ``convert``, ``predict``
and ``view`` take the same flags with the same help) the same way; this module
sits below all of them.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from tomd_datasets.errors import ConfigError

if TYPE_CHECKING:
    from tomd_datasets.sources.topicmap import TopicMap

__all__ = [
    "COMPLETIONS",
    "EXIT_BAD_INPUT",
    "add_recording_args",
    "add_topic_args",
    "size",
    "topic_map",
]

#: Exit status of a verb that failed on bad input (a ``TomdError``).
EXIT_BAD_INPUT = 2
#: The IP_Basic variants ``--completion`` takes (``tomd_datasets.dataset.builder.Completion``).
COMPLETIONS = ("fast", "multiscale")


def size(text: str, what: str) -> tuple[int, int]:
    """``"320x180"`` → (320, 180); an ``argparse`` error naming the option ``what``."""
    try:
        a, b = text.lower().split("x")
        out = (int(a), int(b))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must look like 320x180, got {text!r}") from None
    if min(out) <= 0:
        raise argparse.ArgumentTypeError(f"{what} must be positive, got {text!r}")
    return out


def topic_map(args: argparse.Namespace) -> TopicMap:
    """The topic map ``--topics FILE`` and ``--topic STREAM=TOPIC`` ask for.

    Raises:
        ConfigError: a malformed ``--topic`` or an unknown stream (and see
            :func:`~tomd_datasets.sources.load_topic_map`).
    """
    # heavy: numpy (the sources package), which building the parser must not pay for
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


def add_topic_args(p: argparse.ArgumentParser) -> None:
    """Add ``--topics`` and ``--topic`` to a verb's parser."""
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


def add_recording_args(p: argparse.ArgumentParser, *, annotations: bool = True) -> None:
    """Add how a recording becomes frames, as ``tomd convert`` makes them.

    ``--calib``, ``--scale-calib``, ``--completion``, ``--topics`` and
    ``--topic``; with ``annotations`` also ``--annotations`` (the verbs that
    read masks: ``convert``, ``view``; ``predict`` makes its own). The
    namespace gets ``annotations``, ``calib``, ``scale_calib``, ``completion``,
    ``topics`` and ``topic``.
    """
    if annotations:
        p.add_argument(
            "--annotations",
            type=Path,
            metavar="DIR",
            help="masks named by the left image's timestamp (ns): DIR/<sequence>/<ts>.png or a "
            "flat DIR (default: annotations/<sequence>/ beside or above each source, as tomd "
            "synth writes)",
        )
    p.add_argument(
        "--calib",
        type=Path,
        metavar="FILE",
        help="calibration for every source (default: a released folder's calibration.txt, a "
        "calibration.txt beside or above a bag, else the published rig)",
    )
    p.add_argument(
        "--scale-calib",
        action="store_true",
        help="rescale K to the images' size when the calibration is for another size "
        "(default: a size mismatch is an error)",
    )
    p.add_argument(
        "--completion",
        choices=COMPLETIONS,
        default="fast",
        help="IP_Basic variant for D_d (default fast, as in the paper)",
    )
    add_topic_args(p)
