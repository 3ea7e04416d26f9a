"""The verbs that need no model leave torch (and timm) unimported, and --quiet is quiet.

Checked in a fresh interpreter per case: ``sys.modules`` after running the verb
through the real ``tomd`` entry point.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from bagkit import make_events, write_bag

HEAVY = ("torch", "timm")

_RUN = """
import json, sys
from model_zoo.cli import main
try:
    code = main(json.loads(sys.argv[1]))
except SystemExit as exit_:
    code = exit_.code
print(json.dumps({"code": code, "loaded": [m for m in HEAVY if m in sys.modules]}))
""".replace("HEAVY", repr(HEAVY))


def _run(argv: list[str]) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", _RUN, json.dumps(argv)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("light")
    bag = write_bag(d / "seq.bag", make_events(5))
    return d, bag


def _cases(d, bag):
    repo = d / "repo"
    return {
        "--help": (["--help"], 0),
        "inspect": (["inspect", str(bag), "--quiet"], 0),
        "synth": (
            [
                "synth",
                str(d / "synth"),
                "--sequences",
                "1",
                "--duration",
                "0.3",
                "--image-size",
                "32x18",
                "--lidar",
                "8x64",
                "--format",
                "bag",
                "--jobs",
                "1",
                "--quiet",
            ],
            0,
        ),
        "convert": (
            [
                "convert",
                str(bag),
                "--out",
                str(repo),
                "--configs",
                "sequences",
                "--scale-calib",
                "--quiet",
            ],
            0,
        ),
        "validate": (["validate", str(repo), "--quiet"], 0),
        "push": (["push", str(repo), "--repo", "not-an-org-slash-name"], 2),
        "salvage": (["salvage", str(bag), str(d / "fixed.bag"), "--quiet"], 0),
    }


@pytest.mark.slow
@pytest.mark.parametrize(
    "verb", ["--help", "inspect", "synth", "convert", "validate", "push", "salvage"]
)
def test_data_verbs_do_not_import_torch(inputs, verb):
    d, bag = inputs
    argv, code = _cases(d, bag)[verb]
    if verb == "validate" and not (d / "repo").exists():
        assert _run(_cases(d, bag)["convert"][0])["code"] == 0
    got = _run(argv)
    assert got["code"] == code, got
    assert got["loaded"] == [], f"tomd {verb} imported {got['loaded']}"


def test_the_check_sees_torch_when_a_verb_loads_it(inputs):
    """The same probe on a model verb: torch shows up, so the test above can fail."""
    pytest.importorskip("torch")
    d, _ = inputs
    got = _run(["evaluate", str(d / "nowhere"), "--predictions", str(d / "nothing")])
    assert got["code"] == 2
    assert "torch" in got["loaded"]
