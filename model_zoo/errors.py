"""The model zoo's errors: :class:`ModelError` and its subclasses.

A :class:`ModelError` is a :class:`~tomd_datasets.errors.TomdError`, so the
``tomd`` command prints it as one line and exits with status 2.
"""

from __future__ import annotations

import importlib.util

from tomd_datasets.errors import ConfigError, TomdError

__all__ = ["ModelError", "require_models_extra"]


class ModelError(TomdError):
    """A model cannot be built, saved or loaded as asked."""


def require_models_extra(what: str) -> None:
    """Refuse ``what`` (a verb) where torch is not installed, naming the install command.

    Raises:
        ConfigError: torch cannot be imported.
    """
    if importlib.util.find_spec("torch") is None:
        raise ConfigError(f"{what} needs torch: pip install 'tomd-datasets[models]'")
