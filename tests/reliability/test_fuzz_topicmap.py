"""Fuzzing the topic-map loader (``load_topic_map``).

A topic map is user-edited TOML. Whatever the file holds, loading gives a
:class:`TopicMap` that defines every stream with at least one message type, or
a :class:`ConfigError` naming the file: never a TOML library exception, a
RecursionError on deep nesting, or a hang.
"""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tomd_datasets.errors import ConfigError
from tomd_datasets.sources import Stream, TopicMap, load_topic_map

FUZZ = settings(
    max_examples=250,
    deadline=timedelta(seconds=5),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
_KEYS = ["topics", "types", "hints", "exclude", "paths", "required", "bogus"]
_STREAMS = [s.value for s in Stream] + ["radar", ""]


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


_VALUES = st.one_of(
    st.booleans(),
    st.integers(-5, 5),
    st.text(max_size=12).filter(
        lambda s: (
            "\n" not in s
            and "\r" not in s
            and "\x7f" not in s
            and all(ord(c) >= 32 or c == "\t" for c in s)
        )
    ),
    st.lists(st.text(alphabet="abc/_xyz", max_size=10), max_size=4),
    st.lists(st.integers(0, 3), max_size=3),
)


@st.composite
def topic_maps(draw: st.DrawFn) -> str:
    out = []
    for stream in draw(st.lists(st.sampled_from(_STREAMS), max_size=4, unique=True)):
        out.append(f'["{stream}"]')
        for key in draw(st.lists(st.sampled_from(_KEYS), max_size=4, unique=True)):
            out.append(f"{key} = {_toml_value(draw(_VALUES))}")
    return "\n".join(out) + "\n"


def _load(tmp_path: Path, raw: bytes) -> None:
    p = tmp_path / "topics.toml"
    p.write_bytes(raw)
    try:
        tm = load_topic_map(p)
    except ConfigError as err:
        assert str(p) in str(err)  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        return
    assert isinstance(tm, TopicMap)
    for stream in Stream:
        spec = tm[stream]
        assert spec.stream is stream
        assert spec.types
        assert all(isinstance(t, str) for t in (*spec.topics, *spec.paths, *spec.hints))


@FUZZ
@given(topic_maps())
def test_structured(tmp_path: Path, text: str) -> None:
    """Well-formed TOML with wrong streams, keys and value types."""
    _load(tmp_path, text.encode("utf-8"))


@FUZZ
@given(st.binary(max_size=300))
def test_bytes(tmp_path: Path, raw: bytes) -> None:
    """Arbitrary bytes: ConfigError naming the file, or a map."""
    _load(tmp_path, raw)


@FUZZ
@given(st.text(alphabet='[]{}="., \n#abtlu', max_size=200))
def test_toml_syntax_soup(tmp_path: Path, text: str) -> None:
    """Text made of TOML's own punctuation: every parser branch, every error."""
    _load(tmp_path, text.encode("utf-8"))


@pytest.mark.parametrize(
    "text",
    ["x = " + "[" * 50_000 + "]" * 50_000, "x = " + "{a = " * 20_000 + "1" + "}" * 20_000],
    ids=["deep-array", "deep-table"],
)
def test_deep_nesting(tmp_path: Path, text: str) -> None:
    """Nesting deep enough to exhaust tomllib's recursion is a ConfigError."""
    p = tmp_path / "deep.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=str(p)):
        load_topic_map(p)


def test_oversized(tmp_path: Path) -> None:
    """A map over 1 MiB is refused unread (no parse of megabytes of user text)."""
    p = tmp_path / "big.toml"
    p.write_bytes(b"#" * (2 << 20))
    with pytest.raises(ConfigError, match="too large"):
        load_topic_map(p)
