"""Training, evaluation and the leaderboard for TOMD traversable-path segmentation.

Public API::

    train, TrainConfig              tomd train: SGD (paper recipe), checkpoints, resume, DDP
    evaluate_model                  tomd evaluate --model/--weights: pooled metric + frames/s
    evaluate_predictions            tomd evaluate --predictions DIR: a submission folder
    Confusion, METRIC_VERSION       the frozen metric (see model_zoo.benchmark.metrics)
    render_leaderboard              tomd leaderboard RESULT...: Tables III/IV, ranking
    figures                         PNG figures (matplotlib)

Names are imported on first use: importing this package (or its ``cli``, the
``tomd`` command) imports no torch; ``train``, ``evaluate_*`` and the metric do.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names below, for type checkers (imported lazily at run time)
    from ._errors import BenchmarkError as BenchmarkError
    from ._errors import CheckpointError as CheckpointError
    from ._errors import ResultFormatError as ResultFormatError
    from ._errors import SubmissionError as SubmissionError
    from ._errors import TrainingError as TrainingError
    from .evaluate import RESULT_VERSION as RESULT_VERSION
    from .evaluate import dataset_identity as dataset_identity
    from .evaluate import evaluate_model as evaluate_model
    from .evaluate import evaluate_predictions as evaluate_predictions
    from .evaluate import load_model as load_model
    from .evaluate import read_result as read_result
    from .evaluate import write_result as write_result
    from .metrics import METRIC_DEFINITION as METRIC_DEFINITION
    from .metrics import METRIC_VERSION as METRIC_VERSION
    from .metrics import Confusion as Confusion
    from .metrics import confusion as confusion
    from .metrics import logits_to_classes as logits_to_classes
    from .train import DistEnv as DistEnv
    from .train import TrainConfig as TrainConfig
    from .train import TrainResult as TrainResult
    from .train import augment_sample as augment_sample
    from .train import poly_lr as poly_lr
    from .train import train as train

_EXPORTS: dict[str, str] = {
    "BenchmarkError": "model_zoo.benchmark._errors",
    "CheckpointError": "model_zoo.benchmark._errors",
    "ResultFormatError": "model_zoo.benchmark._errors",
    "SubmissionError": "model_zoo.benchmark._errors",
    "TrainingError": "model_zoo.benchmark._errors",
    "RESULT_VERSION": "model_zoo.benchmark.evaluate",
    "dataset_identity": "model_zoo.benchmark.evaluate",
    "format_result": "model_zoo.benchmark.evaluate",
    "evaluate_model": "model_zoo.benchmark.evaluate",
    "evaluate_predictions": "model_zoo.benchmark.evaluate",
    "load_model": "model_zoo.benchmark.evaluate",
    "read_result": "model_zoo.benchmark.evaluate",
    "write_result": "model_zoo.benchmark.evaluate",
    "METRIC_DEFINITION": "model_zoo.benchmark.metrics",
    "METRIC_VERSION": "model_zoo.benchmark.metrics",
    "Confusion": "model_zoo.benchmark.metrics",
    "confusion": "model_zoo.benchmark.metrics",
    "logits_to_classes": "model_zoo.benchmark.metrics",
    "DistEnv": "model_zoo.benchmark.train",
    "TrainConfig": "model_zoo.benchmark.train",
    "TrainResult": "model_zoo.benchmark.train",
    "augment_sample": "model_zoo.benchmark.train",
    "poly_lr": "model_zoo.benchmark.train",
    "train": "model_zoo.benchmark.train",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'model_zoo.benchmark' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
