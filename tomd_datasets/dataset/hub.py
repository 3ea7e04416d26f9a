"""``tomd push`` and downloads: a converted repository to and from the Hugging Face Hub.

The Hub side is plain ``huggingface_hub``: ``create_repo`` (dataset type) and
``upload_folder`` of the card, ``tomd_info.json`` and ``data/``; stale shards of
an earlier upload are deleted in the same commit, so the repository always
matches one conversion. ``HF_ENDPOINT`` / ``HF_TOKEN`` are honoured as usual.
"""

from __future__ import annotations

from pathlib import Path

from huggingface_hub import HfApi, snapshot_download
from huggingface_hub.errors import HfHubHTTPError
from huggingface_hub.errors import RepositoryNotFoundError as HubMissing

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import RepositoryNotFoundError
from tomd_datasets.dataset._repoid import check_repo_id, check_revision
from tomd_datasets.dataset.loading import check_format_version, read_info
from tomd_datasets.errors import DatasetError

__all__ = ["check_repo_id", "check_revision", "download", "push"]


def _check_local(folder: Path) -> None:

    if not folder.is_dir():
        raise RepositoryNotFoundError(f"{folder}: no such folder")
    info = read_info(folder)
    check_format_version(info, str(folder))
    card = folder / schema.CARD_FILE
    if not card.is_file() or schema.is_incomplete_card(card.read_text("utf-8", "replace")):
        raise RepositoryNotFoundError(
            f"{folder}: no {schema.CARD_FILE}: the conversion did not finish; rerun tomd convert"
        )
    missing = [rel for rel in info.get("files", {}) if not (folder / rel).is_file()]
    if missing:
        raise DatasetError(f"{folder}: {len(missing)} data files are missing, e.g. {missing[0]}")


def push(
    folder: str | Path,
    repo_id: str,
    *,
    revision: str | None = None,
    private: bool = False,
    token: str | None = None,
    commit_message: str | None = None,
) -> str:
    """Upload a converted repository folder to the Hub as dataset ``repo_id``.

    Returns:
        The commit id on the Hub.

    Raises:
        RepoIdError: ``repo_id`` is not ``ORG/NAME``, or ``revision`` is not a revision.
        RepositoryNotFoundError: ``folder`` is not a complete conversion.
        FormatVersionError: ``folder`` is in a format this release cannot read.
        DatasetError: the Hub refused the upload (the Hub's message included).
    """

    check_repo_id(repo_id)
    check_revision(revision)
    root = Path(folder)
    _check_local(root)
    api = HfApi(token=token)
    try:
        api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        info = api.upload_folder(
            folder_path=str(root),
            repo_id=repo_id,
            repo_type="dataset",
            revision=revision,
            allow_patterns=[schema.CARD_FILE, schema.INFO_FILE, f"{schema.DATA_DIR}/**"],
            ignore_patterns=[f"{schema.WORK_DIR}/**"],
            # shards of an earlier conversion would otherwise linger beside the new ones
            delete_patterns=[f"{schema.DATA_DIR}/**"],
            commit_message=commit_message or f"TOMD format {schema.FORMAT_VERSION} (tomd push)",
        )
    except HfHubHTTPError as err:
        raise DatasetError(f"upload of {root} to {repo_id} failed: {err}") from err
    return str(info.oid)


def download(
    repo_id: str,
    local_dir: str | Path | None = None,
    *,
    revision: str | None = None,
    token: str | None = None,
) -> Path:
    """Download a dataset repository (``snapshot_download``) and return its folder.

    Raises:
        RepoIdError: ``repo_id`` is not ``ORG/NAME``, or ``revision`` is not a revision.
        RepositoryNotFoundError: the Hub has no such dataset.
    """

    check_repo_id(repo_id)
    check_revision(revision)
    try:
        path = snapshot_download(
            repo_id,
            repo_type="dataset",
            revision=revision,
            local_dir=None if local_dir is None else str(local_dir),
            token=token,
        )
    except HubMissing as err:
        raise RepositoryNotFoundError(f"{repo_id}: no such dataset repository on the Hub") from err
    return Path(path)
