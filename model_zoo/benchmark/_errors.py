"""Errors of the benchmark stage (training, evaluation, leaderboard).

All are :class:`~model_zoo.errors.ModelError` subclasses, so the CLI prints
them as one line and exits with status 2.
"""

from __future__ import annotations

from model_zoo.errors import ModelError

__all__ = [
    "BenchmarkError",
    "CheckpointError",
    "ResultFormatError",
    "SubmissionError",
    "TrainingError",
]


class BenchmarkError(ModelError):
    """Root of the benchmark stage's errors."""


class TrainingError(BenchmarkError):
    """A training run cannot start or continue as configured."""


class CheckpointError(TrainingError, FileNotFoundError):
    """A checkpoint to resume from is missing, unreadable, or from another run."""


class SubmissionError(BenchmarkError, ValueError):
    """A submission (predictions folder or result file) is rejected; the message says why."""


class ResultFormatError(SubmissionError):
    """A result JSON is not a TOMD result, or of an unknown result / metric version."""
