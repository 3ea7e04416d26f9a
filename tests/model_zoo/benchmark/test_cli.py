"""The benchmark verbs end to end: train → evaluate → leaderboard, and one-line errors."""

from __future__ import annotations

import json

import pytest

from model_zoo.cli import main

VERBS = [
    "demo",
    "synth",
    "inspect",
    "convert",
    "validate",
    "push",
    "train",
    "evaluate",
    "leaderboard",
    "salvage",
]


def test_tomd_help_lists_every_verb_of_both_packages(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "New here? `tomd demo`" in out
    verbs = [ln.split()[0] for ln in out.splitlines() if ln[:4] == "    " and ln[4:5] != " "]
    assert verbs == VERBS


@pytest.mark.parametrize("verb", VERBS)
def test_verb_help(verb, capsys):
    with pytest.raises(SystemExit) as info:
        main([verb, "--help"])
    assert info.value.code == 0
    assert "usage: tomd " + verb in capsys.readouterr().out


def test_train_evaluate_leaderboard(tiny_repo, tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "dmf_mixed_rgb_rgdd",
                str(tiny_repo),
                "--out",
                str(run),
                "--tiny",
                "--size",
                "32x18",
                "--batch-size",
                "4",
                "--max-steps",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    assert "2 steps" in capsys.readouterr().out
    result = tmp_path / "r.json"
    assert (
        main(
            [
                "evaluate",
                str(tiny_repo),
                "--weights",
                str(run / "model"),
                "--size",
                "32x18",
                "--out",
                str(result),
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "dmf_mixed_rgb_rgdd on annotated/test (9 frames, metric 1.0)" in out
    saved = json.loads(result.read_text())
    assert saved["submission"]["weights"] == str(run / "model")
    assert (
        main(["leaderboard", str(result), "--data", str(tiny_repo), "--out", str(tmp_path / "lb")])
        == 0
    )
    assert "| Mixed | RGB | rgD_d | dmf_mixed_rgb_rgdd |" in capsys.readouterr().out
    assert {p.name for p in (tmp_path / "lb").iterdir()} == {
        "leaderboard.md",
        "table3.csv",
        "table4.csv",
        "ranking.csv",
    }
    # a result on another split is refused in one line, exit 2
    assert main(["leaderboard", str(result), "--split", "validation"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tomd leaderboard: error:")
    assert "wrong split" in err
    assert "\n" not in err


def test_evaluate_needs_something_to_score(tiny_repo, capsys):
    assert main(["evaluate", str(tiny_repo)]) == 2
    assert "nothing to score" in capsys.readouterr().err
    assert main(["evaluate", str(tiny_repo), "--predictions", "/nonexistent/dir"]) == 2
    assert "no such predictions folder" in capsys.readouterr().err


@pytest.fixture
def fresh_datasets_cache(tmp_path, monkeypatch):
    """A new datasets cache per run (a cached split prints no bar), bars back on afterwards."""
    import datasets

    runs = iter(range(100))

    def new_cache():
        monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", tmp_path / f"c{next(runs)}")

    yield new_cache
    datasets.enable_progress_bars()


@pytest.mark.parametrize("verb", ["train", "evaluate"])
def test_quiet_means_no_datasets_progress_bars(
    verb, tiny_repo, tmp_path, fresh_datasets_cache, capsys
):
    run = tmp_path / "run"
    argv = {
        "train": ["train", "dmf_none_rgb_rgb", str(tiny_repo), "--out", str(run), "--tiny"],
        "evaluate": ["evaluate", str(tiny_repo), "--model", "dmf_none_rgb_rgb", "--tiny"],
    }[verb] + ["--size", "32x18", "--batch-size", "4"]
    if verb == "train":
        argv += ["--max-steps", "1"]
    fresh_datasets_cache()
    assert main(argv) == 0
    loud = capsys.readouterr()
    assert "Generating" in loud.err + loud.out  # without --quiet the bars are there
    fresh_datasets_cache()
    assert main([*argv, "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert "Generating" not in quiet.err + quiet.out
    assert "%|" not in quiet.err  # nor any other tqdm bar
