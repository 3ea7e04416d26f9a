"""Fuzzing the calibration parser (``tomd_datasets.rig``).

Whatever the text or file, ``parse_calibration`` / ``load_calibration`` return a
valid :class:`Calibration` or raise :class:`CalibrationError` naming the source;
never another exception, never a hang (hypothesis deadline), never a large
allocation. Regressions found while writing these tests are pinned below.
"""

from __future__ import annotations

import json
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tomd_datasets.errors import CalibrationError
from tomd_datasets.rig import Calibration, default_calibration, load_calibration, parse_calibration

FUZZ = settings(
    max_examples=250,
    deadline=timedelta(seconds=5),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

_LABELS = ["R", "t", "K", "D", "distortion", "image_size", "baseline", "cam_K", "lidar_R", "x"]
_NUMS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(["1e400", "-0", ".5", "nan", "inf", "1" * 400, "0x10", "+", "-", "1e"]),
)


@st.composite
def labelled_text(draw: st.DrawFn) -> str:
    """Mostly-plausible calibration.txt: labels, separators and numbers shuffled."""
    parts = []
    for _ in range(draw(st.integers(0, 8))):
        label = draw(st.sampled_from(_LABELS))
        sep = draw(st.sampled_from([":", "=", ": [", " = [[", ""]))
        nums = draw(st.lists(_NUMS, max_size=12))
        joint = draw(st.sampled_from([" ", ", ", "\n", "], [", ";"]))
        parts.append(f"{label}{sep}{joint.join(nums)}")
    return draw(st.sampled_from(["\n", "\n# c\n", " "])).join(parts)


def _check(outcome: Calibration | CalibrationError, source: str) -> None:
    if isinstance(outcome, Calibration):
        outcome.validate()  # the result is physical: R a rotation, K sane
        assert outcome.image_size[0] > 0
        assert outcome.image_size[1] > 0
    else:
        assert source in str(outcome)


def _parse(text: str, source: str = "fuzz.txt") -> Calibration | CalibrationError:
    try:
        return parse_calibration(text, source=source)
    except CalibrationError as err:
        return err


@FUZZ
@given(st.text(max_size=400))
def test_any_text(bounded, text: str) -> None:
    """Arbitrary unicode: a Calibration or CalibrationError naming the source."""
    with bounded():
        _check(_parse(text), "fuzz.txt")


@FUZZ
@given(labelled_text())
def test_labelled_text(bounded, text: str) -> None:
    """Labelled matrices with odd numbers (NaN, 1e400, 400 digits): same contract."""
    with bounded():
        _check(_parse(text), "fuzz.txt")


_JSON = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=5),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.sampled_from(_LABELS), kids),
    max_leaves=30,
)


@FUZZ
@given(st.dictionaries(st.sampled_from(_LABELS), _JSON, max_size=6))
def test_json_like(data: dict[str, object]) -> None:
    """JSON mappings with values of any shape and type."""
    _check(_parse(json.dumps(data)), "fuzz.txt")


@FUZZ
@given(st.binary(max_size=300), st.sampled_from([".txt", ".yaml", ".json"]))
def test_load_bytes(tmp_path: Path, raw: bytes, suffix: str) -> None:
    """Files of arbitrary bytes under every suffix: CalibrationError naming the path."""
    p = tmp_path / f"calib{suffix}"
    p.write_bytes(raw)
    try:
        cal = load_calibration(p)
    except CalibrationError as err:
        assert str(p) in str(err)  # noqa: PT017 - the outcome, not a raises block: success is allowed too
    else:
        cal.validate()


@st.composite
def calibrations(draw: st.DrawFn) -> Calibration:
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 0.1:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    x, y, z, w = q / np.linalg.norm(q)
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    w_px = draw(st.integers(16, 4096))
    h_px = draw(st.integers(16, 4096))
    fx, fy = draw(st.floats(10, 5000)), draw(st.floats(10, 5000))
    cx, cy = draw(st.floats(1, w_px - 1)), draw(st.floats(1, h_px - 1))
    t = draw(st.lists(st.floats(-10, 10), min_size=3, max_size=3))
    K = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    return Calibration(R=R, t=np.array(t), K=np.array(K), image_size=(w_px, h_px))


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(calibrations())
def test_round_trip(cal: Calibration) -> None:
    """Every valid calibration survives to_text (9 significant digits) and to_dict (exact)."""
    back = parse_calibration(cal.to_text())
    for name in ("R", "t", "K"):
        assert np.allclose(getattr(back, name), getattr(cal, name), rtol=1e-8, atol=1e-9)
    assert back.image_size == cal.image_size
    assert parse_calibration(json.dumps(cal.to_dict())) == cal


@pytest.mark.parametrize(
    "text",
    [
        "R: 1 0 0 0 1 0 0 0 1\nt: 0 0 0\nK: 500 0 320 0 500 240 0 0 1\nimage_size: 1e400 480",
        "R: 1 0 0 0 1 0 0 0 1\nt: 0 0 0\nK: 500 0 320 0 500 240 0 0 1\nimage_size: 640.5 480",
        '{"R": ' + "[" * 5000 + "]" * 5000 + "}",
        '{"R": [' + "1" * 5000 + "]}",
        '{"R": [1e999, 0, 0, 0, 1, 0, 0, 0, 1], "t": [0,0,0], "K": 5}',
    ],
    ids=["image-size-inf", "image-size-fraction", "deep-json", "huge-int", "overflow"],
)
def test_regressions(text: str) -> None:
    """Inputs that used to escape as OverflowError, ValueError or RecursionError."""
    with pytest.raises(CalibrationError, match="reg.txt"):
        parse_calibration(text, source="reg.txt")


def test_yaml_alias_bomb_and_dates(tmp_path: Path) -> None:
    """YAML aliases ("billion laughs") and dates are refused, not expanded or crashed on."""
    bomb = tmp_path / "bomb.yaml"
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 12)]
    bomb.write_text("\n".join([*lines, "R: *a11"]), encoding="utf-8")
    with pytest.raises(CalibrationError, match="aliases"):
        load_calibration(bomb)
    dated = tmp_path / "dated.yaml"
    dated.write_text("R: 2001-12-14\nt: [0, 0, 0]\nK: [1]\n", encoding="utf-8")
    with pytest.raises(CalibrationError, match=str(dated)):
        load_calibration(dated)


def test_default_rig_still_parses(tmp_path: Path) -> None:
    """The fixes refuse nothing real: the published rig reads back from text and YAML."""
    import yaml

    cal = default_calibration()
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cal.to_dict()), encoding="utf-8")
    assert load_calibration(tmp_path / "c.yaml") == cal
    assert parse_calibration(cal.to_text()) == cal
