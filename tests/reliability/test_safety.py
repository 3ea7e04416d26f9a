"""Safety: nothing from an input or the Hub is executed, trusted or written outside.

- ``.npy`` loads with ``allow_pickle=False`` (see also test_fuzz_csv): a pickle
  payload is refused and never runs.
- Model weights load only from ``model.safetensors``: a repository with only a
  ``pytorch_model.bin`` (a pickle that would run code) is refused, the payload
  never runs; a pickle renamed ``model.safetensors`` is refused too.
- A dataset folder holding a loading script: loading never runs it.
- Sequence names taken from inputs become split and file names that stay in
  ``data/<config>/``: no separators, no ``..``.
- Repository ids and revisions are validated before any request.
"""

from __future__ import annotations

import contextlib
import pickle
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import RepoIdError
from tomd_datasets.dataset.hub import check_repo_id, check_revision, download, push


class _Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path(self.marker).touch, ())


def test_pickled_weights_never_loaded(tmp_path: Path) -> None:
    """A real saved model whose weights are swapped for a pickle: refused, payload never runs.

    With only ``pytorch_model.bin`` (the mixin's pickle fallback) the load is a
    PretrainedNotFoundError naming model.safetensors; with a pickle renamed
    ``model.safetensors`` it is a PretrainedError (not a safetensors file).
    """
    torch = pytest.importorskip("torch")
    import model_zoo
    from model_zoo.hub import PretrainedError, PretrainedNotFoundError

    name = model_zoo.list_models()[0]
    spec = model_zoo.get_model_spec(name)
    torch.manual_seed(0)
    model = model_zoo.create_model(name, **spec.tiny_kwargs)
    repo = tmp_path / "repo"
    model.save_pretrained(repo)
    model_zoo.from_pretrained(str(repo))  # the untouched save loads
    marker = tmp_path / "executed"
    payload = pickle.dumps(_Payload(str(marker)))
    (repo / "model.safetensors").unlink()
    (repo / "pytorch_model.bin").write_bytes(payload)
    with pytest.raises(PretrainedNotFoundError, match="model.safetensors"):
        model_zoo.from_pretrained(str(repo))
    (repo / "model.safetensors").write_bytes(payload)
    with pytest.raises(PretrainedError, match="safetensors"):
        model_zoo.from_pretrained(str(repo))
    with pytest.raises(PretrainedError):
        model_zoo.load_weights(torch.nn.Linear(1, 1), str(repo))
    assert not marker.exists()


def test_loading_script_not_executed(tmp_path: Path) -> None:
    """A ``tomd.py`` loading script beside Parquet data is never imported by load_dataset."""
    import datasets
    import pyarrow as pa
    import pyarrow.parquet as pq

    marker = tmp_path / "executed"
    repo = tmp_path / "tomd"
    (repo / "data").mkdir(parents=True)
    pq.write_table(pa.table({"x": [1, 2]}), repo / "data" / "train-00000-of-00001.parquet")
    (repo / "tomd.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).touch()\nimport datasets\n"
        "class Tomd(datasets.GeneratorBasedBuilder):\n    pass\n"
    )
    # refusing the repository is fine; running the script is not
    with contextlib.suppress(Exception):
        datasets.load_dataset(str(repo), cache_dir=str(tmp_path / "cache"))
    assert not marker.exists()


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.text(max_size=40))
def test_split_names_stay_inside(name: str) -> None:
    """Any sequence name gives a split name that is one safe path component."""
    split = schema.split_name(name)
    assert split
    assert "/" not in split
    assert "\\" not in split
    assert split not in (".", "..")
    rel = schema.piece_path(name, 0, schema.UNLABELLED, 0)
    parts = Path(rel).parts
    assert parts[:2] == (schema.DATA_DIR, split)
    assert len(parts) == 3
    assert ".." not in parts


def test_hostile_sequence_name_end_to_end(tmp_path: Path) -> None:
    """A bag named like a path escape converts into data/<one folder>/ and nowhere else."""
    from bagkit import make_events, write_bag

    from tomd_datasets.dataset import ConvertOptions, convert

    src = tmp_path / "in"
    src.mkdir()
    write_bag(src / "..%2F..%2Fevil $(touch x) ..bag", make_events(3))
    out = tmp_path / "out"
    convert(
        [src],
        out,
        ConvertOptions(
            configs=("sequences",), explicit_configs=True, scale_calibration=True, progress=False
        ),
    )
    written = sorted(
        p.relative_to(tmp_path).as_posix()
        for p in tmp_path.rglob("*")
        if p.is_file() and not p.is_relative_to(src)
    )
    assert written
    assert all(w.startswith("out/") for w in written)
    assert all(
        Path(w).parts[1] == "data" and len(Path(w).parts) == 4
        for w in written
        if w.endswith(".parquet")
    )
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "repo_id",
    ["", "a", "a/b/c", "../a", "a/..", "a/b\n", " a/b", "a//b", "a/b c", "-a/b", "a/" + "b" * 200],
)
def test_bad_repo_ids(repo_id: str) -> None:
    with pytest.raises(RepoIdError):
        check_repo_id(repo_id)


@pytest.mark.parametrize(
    "revision", ["", "../main", "/main", "main/", "a..b", "x.lock", "a b", "main\n", "-x", ".x"]
)
def test_bad_revisions_refused_before_any_request(tmp_path: Path, revision: str) -> None:
    """download/push/from_pretrained refuse the revision with no network involved."""
    with pytest.raises(RepoIdError):
        check_revision(revision)
    with pytest.raises(RepoIdError):
        download("org/name", tmp_path, revision=revision)
    with pytest.raises(RepoIdError):
        push(tmp_path, "org/name", revision=revision)


@pytest.mark.parametrize("revision", [None, "main", "v1.0", "refs/pr/3", "a" * 40])
def test_good_revisions(revision: str | None) -> None:
    assert check_revision(revision) == revision


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.text(max_size=20), st.text(max_size=20))
def test_accepted_ids_are_plain(org: str, name: str) -> None:
    """Whatever check_repo_id accepts is ORG/NAME of safe characters, no ``..``."""
    try:
        check_repo_id(f"{org}/{name}")
    except RepoIdError:
        return
    assert ".." not in org + name
    assert "\n" not in org + name
    assert all(c.isascii() and (c.isalnum() or c in "-_.") for c in org + name)


@pytest.mark.parametrize("revision", ["../main", "main\n", "a b"])
def test_load_and_read_info_check_revision(tmp_path: Path, revision: str) -> None:
    """load() and read_info() refuse a malformed revision before touching the Hub."""
    from tomd_datasets.dataset import load, read_info

    with pytest.raises(RepoIdError):
        read_info("org/name", revision=revision)
    with pytest.raises(RepoIdError):
        load(tmp_path, revision=revision)


@pytest.fixture(scope="module")
def converted_tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three LiDAR sweeps of a bagkit bag, converted (sequences config)."""
    from bagkit import make_events, write_bag

    from tomd_datasets.dataset import ConvertOptions, convert

    src = tmp_path_factory.mktemp("src")
    write_bag(src / "seq.bag", make_events(3))
    out = tmp_path_factory.mktemp("conv") / "tomd"
    convert(
        [src],
        out,
        ConvertOptions(
            configs=("sequences",), explicit_configs=True, scale_calibration=True, progress=False
        ),
    )
    return out


@pytest.mark.parametrize(
    "rel", ["../outside.parquet", "data/../../outside.parquet", "/etc/hostname", "tomd_info.json"]
)
def test_validate_does_not_follow_listed_paths_outside(
    converted_tiny: Path, tmp_path: Path, rel: str
) -> None:
    """A downloaded tomd_info.json listing a path outside data/ is reported, never opened."""
    import json
    import shutil

    from tomd_datasets.dataset import validate_repository

    copy = tmp_path / "repo"
    shutil.copytree(converted_tiny, copy)
    outside = tmp_path / "outside.parquet"
    outside.write_bytes(b"secret")
    info = json.loads((copy / schema.INFO_FILE).read_text())
    info["files"][rel] = dict(next(iter(info["files"].values())))
    (copy / schema.INFO_FILE).write_text(json.dumps(info))
    rep = validate_repository(copy, decode=False)
    assert f"{rel}: listed in {schema.INFO_FILE} but not a path under data/" in rep.render()
    assert not any("secret" in p.message for p in rep.problems)
