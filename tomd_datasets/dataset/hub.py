"""``tomd push`` and downloads: a converted repository to and from the Hugging Face Hub.

The Hub side is plain ``huggingface_hub``: ``create_repo`` (dataset type) and
``upload_folder`` of the card, ``tomd_info.json``, ``croissant.json`` and ``data/``; stale shards of
an earlier upload are deleted in the same commit, so the repository always
matches one conversion. ``HF_ENDPOINT`` / ``HF_TOKEN`` are honoured as usual.
"""

from __future__ import annotations

from pathlib import Path

from huggingface_hub import HfApi, snapshot_download
from huggingface_hub.errors import HfHubHTTPError
from huggingface_hub.errors import RepositoryNotFoundError as HubMissing

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._errors import IntegrityError, RepositoryNotFoundError
from tomd_datasets.dataset._info import DatasetInfo
from tomd_datasets.dataset._integrity import Recorded, contained, find_mismatches
from tomd_datasets.dataset._repoid import check_repo_id, check_revision
from tomd_datasets.errors import DatasetError

__all__ = ["check_repo_id", "check_revision", "download", "push"]


def _check_local(folder: Path, *, verify: bool = True, progress: bool = False) -> None:
    """Refuse a folder that is not a complete conversion whose files match ``tomd_info.json``.

    Every file listed must be there with its recorded size and (``verify``)
    sha256, and nothing unlisted may lie under ``data/`` (it would be
    uploaded, and the card's ``data_files`` patterns would match it).
    """
    from tqdm import tqdm

    if not folder.is_dir():
        raise RepositoryNotFoundError(f"{folder}: no such folder")
    info = DatasetInfo.read(folder)
    card = folder / schema.CARD_FILE
    if not card.is_file() or schema.is_incomplete_card(card.read_text("utf-8", "replace")):
        raise RepositoryNotFoundError(
            f"{folder}: no {schema.CARD_FILE}: the conversion did not finish; rerun tomd convert"
        )
    nothing = "nothing was uploaded"
    listed = info.files
    files: list[Recorded] = []
    for rel, entry in sorted(listed.items()):
        path = contained(folder, rel)
        if path is None:
            raise IntegrityError(
                f"{folder}: {schema.INFO_FILE} lists {rel!r}, not a file under "
                f"{schema.DATA_DIR}/; {nothing}"
            )
        files.append(Recorded(rel, path, entry.bytes, entry.sha256))
    data = folder / schema.DATA_DIR
    extra = sorted(
        rel
        for p in (data.rglob("*") if data.is_dir() else ())
        if not p.is_dir() and (rel := p.relative_to(folder).as_posix()) not in listed
    )
    if extra:
        raise IntegrityError(
            f"{folder}: {extra[0]} is not listed in {schema.INFO_FILE} ({len(extra)} unlisted "
            f"under {schema.DATA_DIR}/, a leftover of another conversion?); {nothing}: remove "
            "them or reconvert"
        )
    total = sum(f.size for f in files)
    with tqdm(
        total=total, unit="B", unit_scale=True, desc="verify", disable=not progress or None
    ) as bar:
        bad = find_mismatches(files, digest=verify, tick=bar.update)
    if bad:
        more = f" ({len(bad) - 1} more files differ)" if len(bad) > 1 else ""
        raise IntegrityError(
            f"{folder}: {bad[0].file.rel} {bad[0].cause(schema.INFO_FILE)}{more}; {nothing}: "
            f"reconvert it (tomd validate {folder} lists every problem)"
        )


def push(
    folder: str | Path,
    repo_id: str,
    *,
    revision: str | None = None,
    private: bool = False,
    token: str | None = None,
    commit_message: str | None = None,
    verify: bool = True,
    progress: bool = False,
) -> str:
    """Upload a converted repository folder to the Hub as dataset ``repo_id``.

    Before anything is uploaded, every file ``tomd_info.json`` lists is checked
    for its recorded size and, unless ``verify`` is False, its sha256;
    ``progress`` shows a bar over the bytes verified.

    Returns:
        The commit id on the Hub.

    Raises:
        RepoIdError: ``repo_id`` is not ``ORG/NAME``, or ``revision`` is not a revision.
        RepositoryNotFoundError: ``folder`` is not a complete conversion.
        IntegrityError: a file is missing, of another size or sha256 than
            ``tomd_info.json`` records, or not listed there (nothing is uploaded).
        FormatVersionError: ``folder`` is in a format this release cannot read.
        RecordError: its ``tomd_info.json`` lacks a field or has a malformed one.
        DatasetError: the Hub refused the upload (the Hub's message included).
    """

    check_repo_id(repo_id)
    check_revision(revision)
    root = Path(folder)
    _check_local(root, verify=verify, progress=progress)
    api = HfApi(token=token)
    try:
        api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        info = api.upload_folder(
            folder_path=str(root),
            repo_id=repo_id,
            repo_type="dataset",
            revision=revision,
            allow_patterns=[
                schema.CARD_FILE,
                schema.INFO_FILE,
                schema.CROISSANT_FILE,
                f"{schema.DATA_DIR}/**",
            ],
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
