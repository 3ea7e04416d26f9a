"""Errors of the dataset stage: all :class:`~tomd_datasets.errors.DatasetError`.

Builtins are mixed in where they fit, so ``except FileExistsError`` still
catches an output folder that holds something else.
"""

from __future__ import annotations

from tomd_datasets.errors import DatasetError

__all__ = [
    "EmptySplitError",
    "FormatVersionError",
    "IntegrityError",
    "NoAnnotationsError",
    "OutputExistsError",
    "RecordError",
    "RepoIdError",
    "RepositoryNotFoundError",
    "ShardLostError",
    "ValidationFailedError",
]


class NoAnnotationsError(DatasetError, LookupError):
    """A config that needs labels was asked for, but no frame has an annotation."""


class EmptySplitError(DatasetError, ValueError):
    """A split would hold no rows (too few frames or sequences for the ratios)."""


class OutputExistsError(DatasetError, FileExistsError):
    """The output folder holds something other than this conversion."""


class RepoIdError(DatasetError, ValueError):
    """A Hub repository id is not ``ORG/NAME``."""


class RepositoryNotFoundError(DatasetError, FileNotFoundError):
    """A path or repository holds no converted TOMD dataset."""


class FormatVersionError(DatasetError):
    """A repository was written in a format this package cannot read."""


class ValidationFailedError(DatasetError):
    """``tomd validate`` found problems (they were printed, file by file)."""


class ShardLostError(DatasetError, RuntimeError):
    """A shard's worker process or node died on every try Ray allows it."""


class IntegrityError(DatasetError, ValueError):
    """A data file differs from the size or sha256 recorded for it (corrupt, truncated, changed)."""


class RecordError(DatasetError, ValueError):
    """A record (``tomd_info.json``, ``plan.json``, shard report) lacks a field or has a bad one."""
