"""The loopback Hub itself, for model and dataset repositories."""

from __future__ import annotations

import os
import urllib.error
import urllib.request
from pathlib import Path

import huggingface_hub
import pytest
from huggingface_hub import HfApi
from huggingface_hub.errors import (
    EntryNotFoundError,
    RepositoryNotFoundError,
    RevisionNotFoundError,
)


def test_resolve_headers(hub, hubserver) -> None:
    hub.create_repo("org/m")
    commit = hub.commit("org/m", {"weights/a.bin": b"0123456789"})
    request = urllib.request.Request(f"{hub.url}/org/m/resolve/main/weights/a.bin", method="HEAD")
    with urllib.request.urlopen(request) as response:
        assert response.headers["ETag"] == f'"{hubserver.git_blob_oid(b"0123456789")}"'
        assert response.headers["X-Repo-Commit"] == commit
        assert response.headers["Content-Length"] == "10"
    ranged = urllib.request.Request(
        f"{hub.url}/org/m/resolve/{commit}/weights/a.bin", headers={"Range": "bytes=4-"}
    )
    with urllib.request.urlopen(ranged) as response:
        assert response.status == 206
        assert response.read() == b"456789"
        assert response.headers["Content-Range"] == "bytes 4-9/10"
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(f"{hub.url}/org/m/resolve/main/nope.bin")
    assert info.value.headers["X-Error-Code"] == "EntryNotFound"


def test_git_blob_oid_matches_git(hubserver) -> None:
    # `printf 'hello\n' | git hash-object --stdin`
    assert hubserver.git_blob_oid(b"hello\n") == "ce013625030ba8dba906f756967f9e9ca394464a"


def test_dataset_repo_round_trip(hub, tmp_path: Path) -> None:
    api = HfApi()
    api.create_repo("org/data", repo_type="dataset")
    folder = tmp_path / "upload"
    (folder / "data" / "train").mkdir(parents=True)
    (folder / "README.md").write_text("---\nlicense: mit\nconfigs:\n- config_name: default\n---\n")
    (folder / "data" / "train" / "0000.parquet").write_bytes(b"PAR1" + bytes(range(256)) + b"PAR1")
    api.upload_folder(repo_id="org/data", repo_type="dataset", folder_path=folder)

    listed = api.list_repo_files("org/data", repo_type="dataset")
    assert sorted(listed) == [".gitattributes", "README.md", "data/train/0000.parquet"]
    top = {e.path for e in api.list_repo_tree("org/data", repo_type="dataset")}
    assert top == {".gitattributes", "README.md", "data"}
    assert api.file_exists("org/data", "data/train/0000.parquet", repo_type="dataset")
    assert not api.repo_exists("org/data")  # no *model* repo of that name

    local = huggingface_hub.snapshot_download("org/data", repo_type="dataset")
    assert (
        Path(local, "data/train/0000.parquet").read_bytes()
        == (folder / "data/train/0000.parquet").read_bytes()
    )
    one = huggingface_hub.hf_hub_download("org/data", "README.md", repo_type="dataset")
    assert Path(one).read_text().startswith("---\nlicense: mit")

    api.delete_file("README.md", repo_id="org/data", repo_type="dataset")
    assert "README.md" not in api.list_repo_files("org/data", repo_type="dataset")
    titles = [c.title for c in api.list_repo_commits("org/data", repo_type="dataset")]
    assert len(titles) == 3  # initial, upload, delete


def test_hub_errors_map_to_huggingface_hub_exceptions(hub) -> None:
    hub.create_repo("org/m")
    with pytest.raises(RepositoryNotFoundError):
        huggingface_hub.hf_hub_download("org/absent", "x.json")
    with pytest.raises(EntryNotFoundError):
        huggingface_hub.hf_hub_download("org/m", "x.json")
    with pytest.raises(RevisionNotFoundError):
        huggingface_hub.hf_hub_download("org/m", ".gitattributes", revision="v9")
    with pytest.raises(ValueError, match="Invalid metadata"):
        HfApi().upload_file(
            path_or_fileobj=b"---\n[unclosed\n---\n", path_in_repo="README.md", repo_id="org/m"
        )


def test_offline_snapshot_from_a_hand_made_cache(offline_hub: Path) -> None:
    sha = "fedcba9876543210fedcba9876543210fedcba98"
    repo = offline_hub / "datasets--org--frozen"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(sha)
    snapshot = repo / "snapshots" / sha
    snapshot.mkdir(parents=True)
    (snapshot / "README.md").write_text("hi")
    assert huggingface_hub.constants.HF_HUB_OFFLINE
    path = huggingface_hub.snapshot_download("org/frozen", repo_type="dataset")
    assert Path(path) == snapshot
    got = huggingface_hub.hf_hub_download("org/frozen", "README.md", repo_type="dataset")
    assert Path(got).read_text() == "hi"


def test_use_hub_restores_everything(hubserver, tmp_path: Path) -> None:
    from huggingface_hub import constants, hf_api

    before = (
        constants.ENDPOINT,
        constants.HF_HUB_CACHE,
        constants.HF_HUB_OFFLINE,
        hf_api.api.endpoint,
    )
    env_before = os.environ.get("HF_ENDPOINT")
    with hubserver.use_hub("http://127.0.0.1:1", cache_dir=tmp_path, offline=True):
        assert constants.ENDPOINT == "http://127.0.0.1:1"
        assert os.environ["HF_HUB_OFFLINE"] == "1"
    assert (
        constants.ENDPOINT,
        constants.HF_HUB_CACHE,
        constants.HF_HUB_OFFLINE,
        hf_api.api.endpoint,
    ) == before
    assert os.environ.get("HF_ENDPOINT") == env_before


@pytest.mark.slow
def test_datasets_load_dataset_through_the_loopback_hub(hub, tmp_path: Path, monkeypatch) -> None:
    """What the dataset side will do: a Parquet repo with a README `configs:` block."""
    datasets = pytest.importorskip("datasets")
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "datasets-cache"))
    buffer = io.BytesIO()
    pq.write_table(
        pa.table({"lux": [12.5, 1500.0, 45000.0], "split": ["low", "medium", "high"]}), buffer
    )
    readme = (
        "---\nconfigs:\n- config_name: default\n  data_files:\n"
        "  - split: test\n    path: data/test-*.parquet\n---\n# tiny\n"
    )
    hub.create_repo("tomd/tiny-data", repo_type="dataset")
    hub.commit(
        "tomd/tiny-data",
        {"README.md": readme, "data/test-00000.parquet": buffer.getvalue()},
        repo_type="dataset",
    )
    table = datasets.load_dataset("tomd/tiny-data", split="test", cache_dir=str(tmp_path / "ds"))
    assert table["lux"] == [12.5, 1500.0, 45000.0]
    assert ("GET", "/datasets/tomd/tiny-data/resolve/main/README.md") in hub.requests
