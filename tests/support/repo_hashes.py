"""sha256 of every file of a converted repository (data, info, card), for identity checks."""

from __future__ import annotations

import hashlib
from pathlib import Path


def repo_hashes(repo: Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every file outside the work folder."""
    return {
        p.relative_to(repo).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(repo.rglob("*"))
        if p.is_file() and ".tomd-work" not in p.relative_to(repo).parts
    }
