from __future__ import annotations

import argparse

import pytest

from tomd_datasets.dataset.cli import add_parsers
from tomd_datasets.errors import TomdError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tomd")
    add_parsers(p.add_subparsers(dest="verb"))
    return p


@pytest.mark.parametrize("verb", ["convert", "validate", "push"])
def test_help_explains(verb, capsys):
    with pytest.raises(SystemExit) as e:
        _parser().parse_args([verb, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert len(out) > 400
    assert "--" in out


def test_convert_validate_push_verbs(synth_dir, converted, tmp_path, capsys):
    args = _parser().parse_args(
        [
            "convert",
            str(synth_dir / "bags"),
            "--out",
            str(tmp_path / "t"),
            "--configs",
            "annotated",
            "--quiet",
        ]
    )
    assert args.func(args) == 0
    assert "annotated: train 72, validation 9, test 9" in capsys.readouterr().out
    args = _parser().parse_args(["validate", str(tmp_path / "t"), "--quiet"])
    assert args.func(args) == 0
    assert "OK" in capsys.readouterr().out
    (tmp_path / "t" / "tomd_info.json").write_text("{}")
    args = _parser().parse_args(["validate", str(tmp_path / "t"), "--quiet"])
    with pytest.raises(TomdError, match="problem"):
        args.func(args)
    args = _parser().parse_args(["push", str(converted), "--repo", "not-a-repo-id"])
    with pytest.raises(TomdError, match="ORG/NAME"):
        args.func(args)


def test_bad_options():
    with pytest.raises(SystemExit):
        _parser().parse_args(["convert", "x", "--configs", "annotated,nope"])
    with pytest.raises(SystemExit):
        _parser().parse_args(["convert", "x", "--split", "8:1"])
