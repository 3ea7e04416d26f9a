"""The distribution ships every subpackage, the data files and the Hub card template."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _pyproject():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_subpackage_is_listed():
    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    found = set()
    for top in ("tomd_datasets", "model_zoo"):
        for init in (ROOT / top).rglob("__init__.py"):
            found.add(".".join(init.parent.relative_to(ROOT).parts))
    missing = found - listed
    assert not missing, f"add to [tool.setuptools].packages: {sorted(missing)}"
    assert "tomd_datasets.loading_script" in listed


def test_loading_script_is_mapped_and_declarative():
    cfg = _pyproject()["tool"]["setuptools"]
    assert cfg["package-dir"]["tomd_datasets.loading_script"] == "loading_script"
    files = {p.name for p in (ROOT / "loading_script").iterdir()}
    assert "card_template.md" in files
    assert not [f for f in files if f.endswith(".py")]  # datasets 5 refuses loading scripts


def test_console_script_and_citation():
    proj = _pyproject()["project"]
    assert proj["scripts"]["tomd"] == "model_zoo.benchmark.cli:main"
    cff = (ROOT / "CITATION.cff").read_text()
    assert "TOMD: A Trail-based Off-road Multimodal Dataset" in cff
    assert "Breckon" in cff
    assert "year: 2025" in cff


def test_readme_quick_start_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    assert "bash scripts/demo.sh" in readme
    assert "bash scripts/test.sh" in readme
    assert "scripts/test.sh" in (ROOT / ".ci" / "run").read_text()
