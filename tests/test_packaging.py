"""The distribution ships every subpackage, the data files and the Hub card template."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _pyproject():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_setuptools_finds_is_listed():
    """The list in pyproject equals setuptools' discovery (+ the mapped loading_script)."""
    from setuptools import find_namespace_packages

    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    found = {
        p
        for p in find_namespace_packages(str(ROOT), include=["tomd_datasets*", "model_zoo*"])
        if "__pycache__" not in p
    }
    assert "tomd_datasets.data" in found  # a data folder is a package too (topics.toml)
    assert sorted(found - listed) == [], "add to [tool.setuptools].packages"
    assert sorted(listed - found) == ["tomd_datasets.loading_script"]


def test_data_files_ship():
    cfg = _pyproject()["tool"]["setuptools"]["package-data"]
    assert (ROOT / "tomd_datasets" / "data" / "topics.toml").is_file()
    assert cfg["tomd_datasets.data"] == ["*"]
    assert {"*.md", "*.yaml"} <= set(cfg["tomd_datasets.loading_script"])


def test_loading_script_is_mapped_and_declarative():
    cfg = _pyproject()["tool"]["setuptools"]
    assert cfg["package-dir"]["tomd_datasets.loading_script"] == "loading_script"
    files = {p.name for p in (ROOT / "loading_script").iterdir()}
    assert "card_template.md" in files
    assert not [f for f in files if f.endswith(".py")]  # datasets 5 refuses loading scripts


def test_console_script_and_citation():
    proj = _pyproject()["project"]
    assert proj["scripts"]["tomd"] == "model_zoo.cli:main"
    cff = (ROOT / "CITATION.cff").read_text()
    assert "TOMD: A Trail-based Off-road Multimodal Dataset" in cff
    assert "Breckon" in cff
    assert "year: 2025" in cff


def test_readme_quick_start_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    assert "bash scripts/demo.sh" in readme
    assert "bash scripts/test.sh" in readme
    assert "scripts/test.sh" in (ROOT / ".ci" / "run").read_text()
