"""The model zoo's errors: :class:`ModelError` and its subclasses.

A :class:`ModelError` is a :class:`~tomd_datasets.errors.TomdError`, so the
``tomd`` command prints it as one line and exits with status 2.
"""

from __future__ import annotations

from tomd_datasets.errors import TomdError

__all__ = ["ModelError"]


class ModelError(TomdError):
    """A model cannot be built, saved or loaded as asked."""
