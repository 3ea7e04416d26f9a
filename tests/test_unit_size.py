"""No unit over about 80 lines, no file over about 600 (issue 18, section 5).

Functions and methods are measured from ``def`` to their last line, docstring
included; classes are not units (their methods are). A unit may stay longer
only with a one-line reason in :data:`EXCEPTIONS`, which this test also keeps
honest: an exception that is no longer needed fails too.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tomd_datasets", "model_zoo", "loading_script")
MAX_FUNCTION = 80
MAX_FILE = 600

#: ``"path"`` (a file) or ``"path:function"`` → why it stays longer.
EXCEPTIONS: dict[str, str] = {}


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py") if p.is_file())


def long_units(rel: str, text: str) -> dict[str, int]:
    """The file (by ``rel``) and its functions over the limits, with their lengths."""
    found: dict[str, int] = {}
    lines = len(text.splitlines())
    if lines > MAX_FILE:
        found[rel] = lines
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            length = (node.end_lineno or node.lineno) - node.lineno + 1
            if length > MAX_FUNCTION:
                found[f"{rel}:{node.name}"] = length
    return found


def _long_units() -> dict[str, int]:
    found: dict[str, int] = {}
    for path in _sources():
        found.update(long_units(path.relative_to(ROOT).as_posix(), path.read_text("utf-8")))
    return found


def test_the_measure_counts_def_to_last_line() -> None:
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION - 1))
    fits = f"def f():\n{body}"  # exactly MAX_FUNCTION lines
    assert long_units("m.py", fits) == {}
    too_long = f"class C:\n    def g(self):\n{body}        pass\n    pass\n"
    assert long_units("m.py", too_long.replace("\n    x", "\n        x")) == {
        "m.py:g": MAX_FUNCTION + 1
    }
    assert long_units("m.py", "x = 1\n" * (MAX_FILE + 1)) == {"m.py": MAX_FILE + 1}


def test_sources_are_found() -> None:
    assert len(_sources()) > 50


def test_no_long_unit_without_a_reason() -> None:
    unexplained = {k: n for k, n in _long_units().items() if k not in EXCEPTIONS}
    assert not unexplained, "\n".join(
        f"{k}: {n} lines (limit {MAX_FILE if ':' not in k else MAX_FUNCTION})"
        for k, n in sorted(unexplained.items())
    )


def test_each_exception_is_still_needed() -> None:
    long = _long_units()
    stale = [key for key in EXCEPTIONS if key not in long]
    assert not stale, f"within the limits now, drop from EXCEPTIONS: {stale}"
