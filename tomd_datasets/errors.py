"""The project's one exception hierarchy.

Every error the package raises on purpose is a :class:`TomdError`. Each stage of
the data's way has its own subclass, and where a builtin fits it is mixed in, so
that ``except FileNotFoundError`` still catches a missing bag. The CLI turns any
``TomdError`` into one line on stderr and exit code 2.
"""

from __future__ import annotations

__all__ = [
    "AnnotationError",
    "BagDamagedError",
    "CalibrationError",
    "ConfigError",
    "DatasetError",
    "DecodeError",
    "DependencyError",
    "FrameError",
    "GeometryError",
    "LabelError",
    "SourceError",
    "SourceNotFoundError",
    "StreamError",
    "TomdError",
]


class TomdError(Exception):
    """Root of every error raised on purpose by tomd_datasets and model_zoo.

    The model zoo's errors (``model_zoo.errors.ModelError`` and below) derive
    from it too; this package, below the zoo, never names them.
    """


class ConfigError(TomdError, ValueError):
    """A user-supplied setting (topic map, option, config file) is invalid."""


class SourceError(TomdError):
    """A recording (bag, MCAP, released folder) cannot be read as asked."""


class SourceNotFoundError(SourceError, FileNotFoundError):
    """The path given as a source does not exist or holds no recording."""


class BagDamagedError(SourceError):
    """A bag is truncated, unindexed or otherwise damaged; ``tomd salvage`` may help."""


class StreamError(SourceError, LookupError):
    """A required stream is missing, ambiguous, or has the wrong message type."""


class DecodeError(SourceError, ValueError):
    """One message or file could not be decoded (bad image, bad CSV, bad array)."""


class DependencyError(TomdError, RuntimeError):
    """An installed dependency is not a release this package supports (say which to install)."""


class CalibrationError(TomdError, ValueError):
    """A calibration file is unreadable or physically inconsistent."""


class FrameError(TomdError):
    """Frames could not be assembled on the LiDAR clock."""


class GeometryError(TomdError, ValueError):
    """Projection or depth completion got inputs it cannot work with."""


class LabelError(TomdError, ValueError):
    """A traversability mask or illumination value is invalid."""


class AnnotationError(LabelError):
    """An annotation file cannot be matched or decoded."""


class DatasetError(TomdError):
    """Writing, reading or validating a converted dataset failed."""
