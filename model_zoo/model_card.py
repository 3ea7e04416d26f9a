"""Model cards: ``huggingface_hub``'s ``ModelCard.from_template`` over ``templates/model_card.md``.

The card (``README.md`` beside the weights) states the architecture, the
inputs with their units and normalisation, the training data and metrics per
illumination when given (also as the Hub's ``model-index``: :func:`eval_results`),
and, separately, what the paper reports for the configuration.

:class:`~model_zoo.hub.HubModel` writes it from ``save_pretrained`` /
``push_to_hub`` (``generate_model_card``); ``model_zoo.benchmark.cards`` puts a
result's figures into it. This module knows the model only through
:class:`CardModel`, so it imports nothing of the hub module.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Final, Protocol

from huggingface_hub import EvalResult, ModelCard, ModelCardData

from tomd_datasets._markdown import markdown_table
from tomd_datasets.dataset._card import card_from_template
from tomd_datasets.illumination import ILLUMINATION_LEVELS, level_range

from ._inputs import INPUTS
from ._registry import ModelSpec, get_model_spec
from .errors import ModelError

__all__ = ["EVAL_DATASET", "CardModel", "build_model_card", "eval_results"]

_TEMPLATE: Final = "model_card.md"
_TAGS: Final = ("tomd", "traversability", "off-road", "semantic-segmentation", "pytorch")
_METRIC_NAMES = (("accuracy", "Accuracy (%)"), ("iou", "IoU (%)"), ("f1", "F1 (%)"), ("fps", "FPS"))
_SPLIT_LABELS = {
    **{lv: f"{lv} ({level_range(lv)})" for lv in ILLUMINATION_LEVELS},
    "unknown": "lux unknown",
    "overall": "overall",
}
#: Metrics that go into the ``model-index`` (FPS does not: it is a property of the device).
_EVAL_METRICS = (
    ("accuracy", "Accuracy (%)"),
    ("precision", "Precision (%)"),
    ("recall", "Recall (%)"),
    ("iou", "IoU (%)"),
    ("f1", "F1 (%)"),
)
#: Default ``dataset`` of :func:`eval_results`.
EVAL_DATASET: Mapping[str, str] = {
    "name": "TOMD",
    "type": "tomd",
    "config": "annotated",
    "split": "test",
}


class CardModel(Protocol):
    """What a card reads of a model (every :class:`~model_zoo.hub.HubModel` has it)."""

    model_name: str | None
    required_inputs: tuple[str, ...]
    max_depth_m: float

    def saved_config(self) -> dict[str, Any]: ...

    def parameters(self) -> Iterable[Any]: ...


def _template() -> Path:
    return Path(str(resources.files("model_zoo") / "templates" / _TEMPLATE))


def _metrics_table(metrics: Mapping[str, Mapping[str, float]]) -> str:
    columns = [
        (key, label) for key, label in _METRIC_NAMES if any(key in m for m in metrics.values())
    ]
    rows = [
        [_SPLIT_LABELS.get(split, split)]
        + [f"{values[key]:.2f}" if key in values else "-" for key, _ in columns]
        for split, values in metrics.items()
    ]
    return markdown_table(["illumination", *(label for _, label in columns)], rows)


def _with_defaults(dataset: Mapping[str, str | None] | None) -> dict[str, str | None]:
    return {**EVAL_DATASET, **{k: v for k, v in (dataset or {}).items() if v is not None}}


def _first_line(cls: type) -> str:
    doc = (cls.__doc__ or "").strip()
    return doc.splitlines()[0] if doc else ""


def _normalisation_notes(model: CardModel) -> list[str]:
    keys = set(model.required_inputs)
    notes = []
    if "rgb" in keys:
        notes.append("rgb: uint8 / 255 (float taken as [0, 1]), then ImageNet mean/std")
    if keys & {"sparse_depth", "dense_depth", "rgd_s", "rgd_d"}:
        notes.append(
            f"depth (metres, 0 = none): clipped to {model.max_depth_m:g} m and divided by it"
        )
    if keys & {"rgd_s", "rgd_d"}:
        notes.append("chromaticity r, g: used as is")
    if "intrinsics" in keys:
        notes.append("intrinsics: pixels of the fed resolution, used by the normal estimator")
    return notes


def _inputs_table(model: CardModel) -> str:
    rows = [
        [
            f"`{key}`",
            INPUTS[key].shape,
            INPUTS[key].dtype,
            INPUTS[key].units,
            INPUTS[key].description,
        ]
        for key in model.required_inputs
    ]
    return markdown_table(["key", "shape", "dtype", "units", "content"], rows)


def _level_split(level: str, split: str) -> tuple[str, str | None]:
    """The split that holds exactly ``level``'s frames, and the metric config naming it if none."""
    if level == "overall":
        return split, None
    if split == "test" and level in ILLUMINATION_LEVELS:
        return f"test_{level}", None
    return split, level


def eval_results(
    model_name: str,
    metrics: Mapping[str, Mapping[str, float]],
    dataset: Mapping[str, str | None] | None = None,
) -> list[EvalResult]:
    """Per-level metrics as the Hub's ``model-index`` entries (task: semantic segmentation).

    Each level is scored on the split of the converted repository that holds
    exactly its frames: ``overall`` on ``dataset["split"]``; ``low`` / ``medium`` /
    ``high`` of the ``test`` split on ``test_low`` / ``test_medium`` /
    ``test_high`` (the pooled matrix of a level equals that split's own). A level
    of another split (or ``unknown``) keeps the split and names the level in
    ``metric_config``.

    Args:
        model_name: the card's model name (the Hub requires one with results).
        metrics: ``{level: {metric: per cent}}``; keys other than accuracy,
            precision, recall, iou and f1 (e.g. fps) are left out.
        dataset: ``name`` (shown), ``type`` (the Hub dataset id when it is on the
            Hub), ``config``, ``split``; missing keys from :data:`EVAL_DATASET`.
    """
    ds = _with_defaults(dataset)
    out = []
    for level, values in metrics.items():
        level_split, level_config = _level_split(level, str(ds["split"]))
        label = _SPLIT_LABELS.get(level, level)
        for key, title in _EVAL_METRICS:
            if key not in values or values[key] is None or values[key] != values[key]:
                continue  # absent or NaN: undefined for this level
            out.append(
                EvalResult(
                    task_type="image-segmentation",
                    task_name="Semantic segmentation (traversable path)",
                    dataset_type=str(ds["type"]),
                    dataset_name=str(ds["name"]),
                    dataset_config=str(ds["config"]),
                    dataset_split=level_split,
                    metric_type=key,
                    metric_name=f"{title}, {label}",
                    metric_config=level_config,
                    metric_value=round(float(values[key]), 4),
                )
            )
    return out


def _spec(model: CardModel) -> ModelSpec | None:
    if model.model_name is None:
        return None
    try:
        return get_model_spec(model.model_name)
    except ModelError:
        return None


def build_model_card(
    model: CardModel,
    *,
    training_data: str | None = None,
    metrics: Mapping[str, Mapping[str, float]] | None = None,
    dataset: Mapping[str, str | None] | None = None,
    notes: str | None = None,
) -> ModelCard:
    """A model card for ``model`` (see :meth:`~model_zoo.hub.HubModel.generate_model_card`).

    Raises:
        ModelError: the card template is missing a value (a packaging error).
    """
    spec = _spec(model)
    config = model.saved_config()
    title = model.model_name or type(model).__name__
    results = eval_results(title, metrics, dataset) if metrics else []
    data = ModelCardData(
        library_name="tomd-datasets",
        license="mit",
        pipeline_tag="image-segmentation",
        tags=sorted(_TAGS),
        model_name=title if results else None,
        eval_results=results or None,
    )
    class_line = _first_line(type(model))
    card: ModelCard = card_from_template(
        ModelCard,
        data,
        _template(),
        error=ModelError,
        title=title,
        description=spec.description if spec is not None and spec.description else class_line,
        class_name=type(model).__name__,
        class_line=class_line,
        n_params=f"{sum(p.numel() for p in model.parameters()):,}",
        config=[
            (key, json.dumps(value))
            for key, value in sorted(config.items())
            if key not in {"tomd_format_version", "inputs"}
        ],
        num_classes=config.get("num_classes", 2),
        normalisation=_normalisation_notes(model),
        inputs_table=_inputs_table(model),
        example="{" + ", ".join(f'"{key}": {key}' for key in model.required_inputs) + "}",
        training_data=training_data,
        metrics_table=_metrics_table(metrics) if metrics else None,
        dataset=_with_defaults(dataset),
        paper_table=_metrics_table(spec.paper) if spec is not None and spec.paper else None,
        notes=notes,
    )
    return card
