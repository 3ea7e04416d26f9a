"""The distribution ships every subpackage, the data files and the Hub card template."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _pyproject():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_setuptools_finds_is_listed():
    """The list in pyproject equals setuptools' discovery, data folders included."""
    from setuptools import find_namespace_packages

    listed = set(_pyproject()["tool"]["setuptools"]["packages"])
    found = {
        p
        for p in find_namespace_packages(str(ROOT), include=["tomd_datasets*", "model_zoo*"])
        if "__pycache__" not in p
    }
    assert "tomd_datasets.data" in found  # a data folder is a package too (topics.toml)
    assert "tomd_datasets.loading_script" in found
    assert sorted(found - listed) == [], "add to [tool.setuptools].packages"
    assert sorted(listed - found) == []


def test_data_files_ship():
    cfg = _pyproject()["tool"]["setuptools"]["package-data"]
    assert (ROOT / "tomd_datasets" / "data" / "topics.toml").is_file()
    assert cfg["tomd_datasets.data"] == ["*"]
    assert {"*.md", "*.yaml", "*.bib"} <= set(cfg["tomd_datasets.loading_script"])
    shipped = cfg["tomd_datasets.loading_script"]
    files = sorted(p.name for p in (ROOT / "loading_script").iterdir())
    assert [f for f in files if not any(Path(f).match(pat) for pat in shipped)] == []
    # the page's and the model card's templates: every file is matched by a pattern
    patterns = cfg["model_zoo.templates"]
    templates = sorted(p.name for p in (ROOT / "model_zoo" / "templates").iterdir())
    assert {"leaderboard.html", "leaderboard.css", "leaderboard.js", "model_card.md"} <= set(
        templates
    )
    assert [f for f in templates if not any(Path(f).match(pat) for pat in patterns)] == []


def test_loading_script_is_declarative():
    """The folder lives at the top level; the package reaches it through a link."""
    top = ROOT / "loading_script"
    assert top.is_dir()
    assert not top.is_symlink()
    assert (ROOT / "tomd_datasets" / "loading_script").resolve() == top.resolve()
    files = {p.name for p in top.iterdir()}
    assert "card_template.md" in files
    assert not [f for f in files if f.endswith(".py")]  # datasets 5 refuses loading scripts


def test_wheel_ships_the_loading_script(tmp_path):
    """A built wheel carries the templates as files (the link is followed), the zoo's too."""
    import shutil
    import subprocess
    import sys
    import zipfile

    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__")
    for pkg in ("tomd_datasets", "model_zoo", "loading_script"):
        shutil.copytree(ROOT / pkg, src / pkg, symlinks=True, ignore=ignore)
    assert (src / "tomd_datasets" / "loading_script").is_symlink()
    script = "import sys\nfrom setuptools import build_meta\nprint(build_meta.build_wheel(sys.argv[1]))\n"
    done = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "wheel")],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    wheel = tmp_path / "wheel" / done.stdout.strip().splitlines()[-1]
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for f in (
            "README.md",
            "card_metadata.yaml",
            "card_template.md",
            "citation.bib",
            "croissant_metadata.yaml",
        ):
            assert f"tomd_datasets/loading_script/{f}" in names
        body = z.read("tomd_datasets/loading_script/card_template.md")
        for f in sorted((ROOT / "model_zoo" / "templates").iterdir()):
            assert z.read(f"model_zoo/templates/{f.name}") == f.read_bytes()
    assert body == (ROOT / "loading_script" / "card_template.md").read_bytes()


def test_editable_install_is_a_plain_pth_without_warnings(tmp_path):
    """`pip install -e .` builds this wheel: a .pth with the root, no import finder.

    A package-dir remap makes setuptools install a finder instead and print its
    "folders ... with the same name as your package" warning on every install.
    """
    import shutil
    import subprocess
    import sys
    import zipfile

    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("tomd_datasets", "model_zoo"):
        shutil.copytree(
            ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__")
        )  # links followed
    script = (
        "import sys, warnings\n"
        "warnings.simplefilter('error')\n"  # any setuptools warning fails the build
        "from setuptools import build_meta\n"
        "print(build_meta.build_editable(sys.argv[1]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "wheel")],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "same name as your package" not in done.stdout + done.stderr
    wheel = tmp_path / "wheel" / done.stdout.strip().splitlines()[-1]
    with zipfile.ZipFile(wheel) as z:
        added = [n for n in z.namelist() if not n.endswith((".dist-info/RECORD", "METADATA"))]
        pth = [n for n in added if n.endswith(".pth")]
        assert len(pth) == 1
        assert z.read(pth[0]).decode().split() == [str(src.resolve())]
    assert not [n for n in added if "finder" in n]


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
    # the test command installs the browser its tests drive, not only CI
    assert "bash scripts/browser.sh" in (ROOT / "scripts" / "test.sh").read_text()
