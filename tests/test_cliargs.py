"""``convert``, ``predict`` and ``view`` take a recording's options with the same flags and help.

Read from the real ``tomd`` parser (:func:`model_zoo.cli.build_parser`): every
option :func:`tomd_datasets.cliargs.add_recording_args` adds is the same action
(flags, destination, default, choices, help) in each verb that has it, and
parses to the same values.
"""

from __future__ import annotations

import argparse

import pytest

from model_zoo.cli import build_parser
from tomd_datasets.cliargs import add_recording_args

RECORDING_VERBS = ("convert", "predict", "view")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("the tomd parser has no verbs")


def _options(parser: argparse.ArgumentParser) -> dict[str, tuple[object, ...]]:
    return {
        a.dest: (tuple(a.option_strings), a.default, a.choices, a.help, a.metavar, a.nargs)
        for a in parser._actions
        if a.option_strings and a.dest != "help"
    }


def _reference(*, annotations: bool) -> dict[str, tuple[object, ...]]:
    p = argparse.ArgumentParser()
    add_recording_args(p, annotations=annotations)
    return _options(p)


@pytest.mark.parametrize("verb", RECORDING_VERBS)
def test_each_verb_has_the_shared_recording_options(verb):
    verbs = _subparsers(build_parser())
    mine = _options(verbs[verb])
    want = _reference(annotations=verb != "predict")
    assert {k: mine.get(k) for k in want} == want
    assert {"calib", "scale_calib", "completion", "topics", "topic"} <= set(want)
    assert ("annotations" in mine) is (verb != "predict")


def test_the_options_parse_alike_in_every_verb(tmp_path):
    verbs = _subparsers(build_parser())
    flags = ["--calib", str(tmp_path / "c.txt"), "--scale-calib", "--completion", "multiscale"]
    flags += ["--topic", "lidar=/os1/points"]
    fixed = {
        "convert": ["src.bag"],
        "predict": ["src.bag", "--weights", "w", "--out", str(tmp_path)],
        "view": ["src.bag"],
    }
    got = {}
    for verb in RECORDING_VERBS:
        ns = verbs[verb].parse_args([*fixed[verb], *flags])
        got[verb] = (ns.calib, ns.scale_calib, ns.completion, ns.topic, ns.topics)
    assert got["convert"] == got["predict"] == got["view"]
    assert got["view"] == (tmp_path / "c.txt", True, "multiscale", ["lidar=/os1/points"], None)
