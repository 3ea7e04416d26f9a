"""Saving and loading models: huggingface_hub's mixin, safetensors only, model cards.

Every zoo model subclasses :class:`HubModel`, which is ``nn.Module`` plus
huggingface_hub's ``PyTorchModelHubMixin``, so it has ``save_pretrained``,
``push_to_hub`` and ``from_pretrained``. What this module changes:

* ``config.json`` is written by the model itself (:meth:`HubModel.get_config`)
  and records ``architecture`` (the class), ``model_name`` (the registry name),
  ``inputs`` and ``tomd_format_version`` beside the constructor arguments, so
  one :func:`from_pretrained` can dispatch to the right class;
  ``backbone_pretrained`` is always saved as ``false`` (the weights are in the
  file, nothing should download ImageNet weights again).
* Weights load **only** from ``model.safetensors`` — the mixin's pickle
  fallback (``pytorch_model.bin`` through ``torch.load``) is never taken — and
  strictly: a missing, unexpected or mis-shaped tensor is a
  :class:`PretrainedError` naming the tensors, not a silent partial load.
* Every failure (missing repo/file, offline cache miss, corrupt file, config
  for another class) is a :class:`PretrainedError` chained to its cause.
* The model card (``README.md``) is :mod:`model_zoo.model_card`'s
  (``build_model_card``, ``eval_results`` and ``EVAL_DATASET`` are re-exported
  here).
"""

from __future__ import annotations

import json
import os
from abc import ABC, abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import torch
from huggingface_hub import ModelCard, PyTorchModelHubMixin, hf_hub_download
from huggingface_hub.errors import (
    EntryNotFoundError,
    HFValidationError,
    RepositoryNotFoundError,
    RevisionNotFoundError,
)
from safetensors import SafetensorError
from safetensors.torch import load_file, save_model
from torch import Tensor, nn

from tomd_datasets.dataset._errors import RepoIdError
from tomd_datasets.dataset._repoid import check_revision, is_repo_id

from ._inputs import normalize_input, validate_inputs
from ._registry import get_architecture
from .errors import ModelError
from .model_card import EVAL_DATASET, build_model_card, eval_results

__all__ = [
    "CONFIG_NAME",
    "EVAL_DATASET",
    "FORMAT_VERSION",
    "WEIGHTS_NAME",
    "HubModel",
    "PretrainedError",
    "PretrainedNotFoundError",
    "build_model_card",
    "eval_results",
    "from_pretrained",
    "load_pretrained",
    "load_weights",
]

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
#: Bumped when the meaning of a saved config or state dict changes.
FORMAT_VERSION = 1

_REPO_URL = "https://github.com/yyyxs1125/TMOD"


class PretrainedError(ModelError):
    """Saved weights or their config cannot be found, read, or matched to a model."""


class PretrainedNotFoundError(PretrainedError, FileNotFoundError):
    """The directory, Hub repository, revision or file does not exist (or is not cached)."""


HubModelT = TypeVar("HubModelT", bound="HubModel")


class HubModel(
    nn.Module,
    PyTorchModelHubMixin,
    ABC,
    library_name="tomd-datasets",
    license="mit",
    pipeline_tag="image-segmentation",
    tags=["tomd", "traversability", "off-road", "semantic-segmentation"],
    repo_url=_REPO_URL,
):
    """Base of every zoo model: uniform forward, input handling, Hub I/O.

    Subclasses set :attr:`required_inputs`, implement :meth:`get_config` (their
    constructor arguments, JSON-able) and :meth:`forward_normalized`.

    Forward interface, the same for every model::

        logits = model(inputs)   # inputs: dict[str, Tensor] with model.required_inputs
                                 # logits: (B, num_classes, H, W) float32, at the input size

    Class 1 is *traversable*, class 0 *non-traversable* (argmax gives the mask).
    """

    #: the registry name the model was built under (``None`` if built directly).
    model_name: str | None
    #: the raw inputs ``forward`` reads (the spec's ``inputs``, in that order).
    required_inputs: tuple[str, ...]
    #: depth clip and scale used by :meth:`preprocess`, metres.
    max_depth_m: float

    @abstractmethod
    def get_config(self) -> dict[str, Any]:
        """The constructor arguments that rebuild this model (JSON-able)."""

    @abstractmethod
    def forward_normalized(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """Logits from already-normalised inputs (the output of :meth:`preprocess`)."""

    def preprocess(self, inputs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Validate raw inputs and normalise them (see ``model_zoo._inputs``).

        Raises:
            ModelError: a required key is missing or has the wrong shape or dtype.
        """
        validate_inputs(inputs, self.required_inputs)
        return {
            key: normalize_input(key, inputs[key], max_depth_m=self.max_depth_m)
            for key in self.required_inputs
        }

    def forward(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """Raw inputs ``{key: tensor}`` → logits ``(B, num_classes, H, W)``."""
        return self.forward_normalized(self.preprocess(inputs))

    # -- saving ---------------------------------------------------------------

    def saved_config(self) -> dict[str, Any]:
        """What ``config.json`` holds: constructor arguments plus dispatch keys."""
        config = dict(self.get_config())
        if "backbone_pretrained" in config:
            config["backbone_pretrained"] = False
        config.update(
            tomd_format_version=FORMAT_VERSION,
            architecture=type(self).__name__,
            model_name=self.model_name,
            inputs=list(self.required_inputs),
        )
        return config

    def _save_pretrained(self, save_directory: Path) -> None:
        """Write ``model.safetensors`` and ``config.json`` (the mixin keeps ours)."""
        save_model(self, str(save_directory / WEIGHTS_NAME), metadata={"format": "pt"})
        text = json.dumps(self.saved_config(), indent=2, sort_keys=True)
        (save_directory / CONFIG_NAME).write_text(text + "\n", encoding="utf-8")

    def generate_model_card(self, *args: Any, **kwargs: Any) -> ModelCard:
        """The README.md written by ``save_pretrained``/``push_to_hub``.

        Keyword arguments (pass them as ``model_card_kwargs``):
            training_data: free text, e.g. ``"TOMD train split (2,806 frames)"``.
            metrics: ``{level: {metric: value}}``, e.g.
                ``{"low": {"iou": 89.6, "f1": 94.4, "accuracy": 95.6}}`` (per cent),
                measured on *these* weights; levels ``low`` / ``medium`` / ``high``
                / ``unknown`` / ``overall``. Also written into the YAML as the
                Hub's ``model-index`` (one eval result per level and metric).
            dataset: where ``metrics`` were measured, for the ``model-index``:
                ``{"name", "type", "config", "split"}`` (default ``TOMD`` /
                ``tomd`` / ``annotated`` / ``test``); see :func:`eval_results`.
            notes: free text appended at the end.
        """
        return build_model_card(self, **kwargs)

    # -- loading --------------------------------------------------------------

    @classmethod
    def from_pretrained(
        cls: type[HubModelT],
        pretrained_model_name_or_path: str | Path,
        *,
        force_download: bool = False,
        token: str | bool | None = None,
        cache_dir: str | Path | None = None,
        local_files_only: bool = False,
        revision: str | None = None,
        **model_kwargs: Any,
    ) -> HubModelT:
        """Load a model saved by ``save_pretrained``/``push_to_hub``.

        Args:
            pretrained_model_name_or_path: a local directory or a Hub repo id.
            **model_kwargs: constructor overrides (the saved config is the base),
                plus ``map_location`` (default ``"cpu"``).

        Returns:
            The model in eval mode.

        Raises:
            PretrainedNotFoundError: no such directory, repo, revision or file.
            PretrainedError: unreadable or tampered files, a config written for
                another class, or weights that do not match the model.
        """
        source = str(pretrained_model_name_or_path)
        if not os.path.isdir(source):
            # The mixin swallows Hub errors on config.json and carries on with
            # no config; fetch it first so a missing repo/revision says so.
            _resolve_file(
                source,
                CONFIG_NAME,
                revision=revision,
                cache_dir=cache_dir,
                force_download=force_download,
                local_files_only=local_files_only,
                token=token,
            )
        try:
            model = super().from_pretrained(
                source,
                force_download=force_download,
                token=token,
                cache_dir=cache_dir,
                local_files_only=local_files_only,
                revision=revision,
                **model_kwargs,
            )
        except ModelError:
            raise
        except (RepositoryNotFoundError, RevisionNotFoundError, EntryNotFoundError) as err:
            raise PretrainedNotFoundError(f"cannot fetch {source!r}: {err}") from err
        except (OSError, ValueError) as err:
            raise PretrainedError(f"cannot load {source!r}: {err}") from err
        return model

    @classmethod
    def _from_pretrained(
        cls: type[HubModelT],
        *,
        model_id: str,
        revision: str | None,
        cache_dir: str | Path | None,
        force_download: bool,
        local_files_only: bool,
        token: str | bool | None,
        config: dict[str, Any] | None = None,
        map_location: str = "cpu",
        strict: bool = True,
        **model_kwargs: Any,
    ) -> HubModelT:
        # The mixin passes `config` (read from config.json, None if absent) and
        # the constructor arguments it found in it, user overrides applied.
        if config is None:
            raise PretrainedNotFoundError(f"{model_id!r} has no readable {CONFIG_NAME}")
        _check_config(config, model_id, expected_class=cls.__name__)
        if not strict:
            raise PretrainedError("weights always load strictly; strict=False is not supported")
        if "backbone_pretrained" in model_kwargs:
            model_kwargs["backbone_pretrained"] = False
        try:
            model = cls(**model_kwargs)
        except TypeError as err:
            raise PretrainedError(
                f"{model_id!r}: config does not fit {cls.__name__}: {err}"
            ) from err
        weights = _resolve_file(
            model_id,
            WEIGHTS_NAME,
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            local_files_only=local_files_only,
            token=token,
        )
        _load_safetensors_strict(model, weights)
        model.to(torch.device(map_location))
        model.eval()
        return model


# -- module-level loading -----------------------------------------------------


def _check_source(source: str) -> None:
    """A path that is not a directory is an error here, not a bad repo id later."""
    if os.path.isdir(source):
        return
    if not is_repo_id(source, bare=True):
        raise PretrainedNotFoundError(
            f"{source!r} is not a directory with saved weights, nor a Hub repo id (ORG/NAME)"
        )


def _resolve_file(
    source: str,
    filename: str,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> str:
    """Local path of ``filename`` in a directory or Hub repo (downloaded/cached).

    Raises:
        PretrainedNotFoundError: the directory, repo, revision or file is missing,
            or not in the cache when offline.
        PretrainedError: any other Hub or I/O failure.
    """
    if os.path.isdir(source):
        path = os.path.join(source, filename)
        if not os.path.isfile(path):
            raise PretrainedNotFoundError(f"{source!r} has no {filename}")
        return path
    _check_source(source)
    try:
        check_revision(revision)
    except RepoIdError as err:
        raise PretrainedError(f"{source!r}: {err}") from err
    try:
        return hf_hub_download(
            repo_id=source,
            filename=filename,
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            local_files_only=local_files_only,
            token=token,
        )
    except (RepositoryNotFoundError, RevisionNotFoundError, EntryNotFoundError) as err:
        raise PretrainedNotFoundError(f"cannot fetch {filename} from {source!r}: {err}") from err
    except HFValidationError as err:
        raise PretrainedNotFoundError(f"{source!r} is neither a directory nor a repo id") from err
    except (OSError, ValueError) as err:
        raise PretrainedError(f"cannot fetch {filename} from {source!r}: {err}") from err


def _read_config(source: str, **hub_kwargs: Any) -> dict[str, Any]:
    path = _resolve_file(source, CONFIG_NAME, **hub_kwargs)
    try:
        config = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PretrainedError(f"{source!r}: {CONFIG_NAME} is not valid JSON: {err}") from err
    if not isinstance(config, dict):
        raise PretrainedError(f"{source!r}: {CONFIG_NAME} is not a JSON object")
    return config


def _check_config(config: Mapping[str, Any], source: str, expected_class: str | None) -> None:
    version = config.get("tomd_format_version")
    if version != FORMAT_VERSION:
        raise PretrainedError(
            f"{source!r}: {CONFIG_NAME} has tomd_format_version {version!r}, "
            f"this model_zoo reads version {FORMAT_VERSION}"
        )
    architecture = config.get("architecture")
    if not isinstance(architecture, str):
        raise PretrainedError(f"{source!r}: {CONFIG_NAME} names no architecture")
    if expected_class is not None and architecture != expected_class:
        raise PretrainedError(
            f"{source!r} holds a {architecture}, not a {expected_class}; "
            "use model_zoo.from_pretrained() to load whatever it holds"
        )


def _read_safetensors(path: str) -> dict[str, Tensor]:
    try:
        return load_file(path, device="cpu")
    except (SafetensorError, OSError, ValueError, RuntimeError) as err:
        raise PretrainedError(f"{path} is not a readable safetensors file: {err}") from err


def _load_safetensors_strict(model: nn.Module, path: str) -> None:
    """Copy every tensor of ``path`` into ``model``, refusing any mismatch.

    Raises:
        PretrainedError: unreadable file, or missing/unexpected/mis-shaped tensors.
    """
    state = _read_safetensors(path)
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    mismatched = sorted(
        f"{key}: file {tuple(state[key].shape)} vs model {tuple(own[key].shape)}"
        for key in set(own) & set(state)
        if state[key].shape != own[key].shape
    )
    if missing or unexpected or mismatched:
        problems = []
        for label, items in (
            ("missing", missing),
            ("unexpected", unexpected),
            ("wrong shape", mismatched),
        ):
            if items:
                shown = ", ".join(items[:5]) + (
                    f" (+{len(items) - 5} more)" if len(items) > 5 else ""
                )
                problems.append(f"{len(items)} {label}: {shown}")
        raise PretrainedError(
            f"{path} does not match {type(model).__name__}: " + "; ".join(problems)
        )
    model.load_state_dict(state, strict=True)


def load_weights(
    model: nn.Module,
    source: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> nn.Module:
    """Load ``model.safetensors`` from a directory or Hub repo into an existing model.

    No config check: use it to start one configuration from another's weights
    (e.g. RGB + rgD_s from RGB + rgD_d). Shapes and names must still match
    exactly.

    Returns:
        ``model`` (modified in place).

    Raises:
        PretrainedNotFoundError, PretrainedError: as for :func:`from_pretrained`.
    """
    path = _resolve_file(
        str(source),
        WEIGHTS_NAME,
        revision=revision,
        cache_dir=cache_dir,
        local_files_only=local_files_only,
        token=token,
    )
    _load_safetensors_strict(model, path)
    return model


def from_pretrained(
    source: str | Path,
    *,
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    force_download: bool = False,
    local_files_only: bool = False,
    token: str | bool | None = None,
    **model_kwargs: Any,
) -> HubModel:
    """Load whatever zoo model ``source`` holds, dispatching on ``config.json``.

    Args:
        source: a local directory or a Hub repo id (``"ORG/NAME"``).
        revision, cache_dir, force_download, local_files_only, token: as in
            ``huggingface_hub.hf_hub_download`` (Hub ids only).
        **model_kwargs: constructor overrides and ``map_location``.

    Returns:
        The model in eval mode.

    Raises:
        PretrainedNotFoundError: no such directory, repo, revision or file.
        PretrainedError: unreadable/tampered files, unknown architecture,
            weights that do not match.
    """
    source = str(source)
    hub_kwargs: dict[str, Any] = {
        "revision": revision,
        "cache_dir": cache_dir,
        "force_download": force_download,
        "local_files_only": local_files_only,
        "token": token,
    }
    config = _read_config(source, **hub_kwargs)
    _check_config(config, source, expected_class=None)
    try:
        cls = get_architecture(str(config["architecture"]))
    except ModelError as err:
        raise PretrainedError(f"{source!r}: {err}") from err
    if not issubclass(cls, HubModel):
        raise PretrainedError(f"{source!r}: {cls.__name__} is not a HubModel")
    return cls.from_pretrained(source, **hub_kwargs, **model_kwargs)


def load_pretrained(
    source: str,
    *,
    expected_model: str,
    overrides: Mapping[str, Any],
    revision: str | None = None,
    cache_dir: str | Path | None = None,
    local_files_only: bool = False,
    token: str | bool | None = None,
) -> HubModel:
    """``create_model(name, pretrained=source)``: :func:`from_pretrained` plus a name check.

    Raises:
        PretrainedError: ``source`` holds another registered configuration
            (use :func:`load_weights` to cross-load on purpose).
    """
    model = from_pretrained(
        source,
        revision=revision,
        cache_dir=cache_dir,
        local_files_only=local_files_only,
        token=token,
        **overrides,
    )
    if model.model_name != expected_model:
        raise PretrainedError(
            f"{source!r} holds {model.model_name!r}, not {expected_model!r}; "
            "use model_zoo.from_pretrained() or model_zoo.load_weights() on purpose"
        )
    return model
