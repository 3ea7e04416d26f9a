"""Training, evaluation and the leaderboard for TOMD traversable-path segmentation.

Public API::

    train, TrainConfig              tomd train: SGD (paper recipe), validation and the best
                                    model, curves, checkpoints, resume, DDP
    evaluate_model                  tomd evaluate --model/--weights: pooled metric + frames/s
    evaluate_predictions            tomd evaluate --predictions DIR: a submission folder
    evaluate_annotations            tomd evaluate SRC --predictions DIR --annotations ANN
    Confusion, METRIC_VERSION       the frozen metric (see model_zoo.benchmark.metrics)
    render_leaderboard              tomd leaderboard RESULT...: Tables III/IV, ranking
    write_leaderboard_site          tomd leaderboard --html DIR: the static web page
    write_model_card                tomd evaluate --update-card: metrics into a model card
    figures                         PNG figures (matplotlib)

Importing this package imports torch but not timm, datasets or matplotlib.
"""

from __future__ import annotations

from ._annotation_scoring import evaluate_annotations
from ._errors import (
    BenchmarkError,
    CheckpointError,
    ResultFormatError,
    SubmissionError,
    TrainingError,
)
from .cards import write_model_card
from .evaluate import (
    RESULT_VERSION,
    dataset_identity,
    evaluate_model,
    evaluate_predictions,
    format_result,
    load_model,
    read_result,
    write_result,
)
from .metrics import METRIC_DEFINITION, METRIC_VERSION, Confusion, confusion, logits_to_classes
from .site import write_leaderboard_site
from .train import (
    AmpPolicy,
    DistEnv,
    TrainConfig,
    TrainResult,
    amp_policy,
    augment_sample,
    build_model,
    train,
)

__all__ = [
    "METRIC_DEFINITION",
    "METRIC_VERSION",
    "RESULT_VERSION",
    "AmpPolicy",
    "BenchmarkError",
    "CheckpointError",
    "Confusion",
    "DistEnv",
    "ResultFormatError",
    "SubmissionError",
    "TrainConfig",
    "TrainResult",
    "TrainingError",
    "amp_policy",
    "augment_sample",
    "build_model",
    "confusion",
    "dataset_identity",
    "evaluate_annotations",
    "evaluate_model",
    "evaluate_predictions",
    "format_result",
    "load_model",
    "logits_to_classes",
    "read_result",
    "train",
    "write_leaderboard_site",
    "write_model_card",
    "write_result",
]
