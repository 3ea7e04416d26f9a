"""The model registry: named configurations, each declaring its inputs.

Model files register entry points with :func:`register_model`; the public face
is :func:`list_models`, :func:`get_model_spec` and ``create_model`` (in
``_builder``, above both this module and ``hub``; all re-exported by
``model_zoo``). Architectures (model classes) register with
:func:`register_architecture` so that a saved ``config.json`` can name its
class and ``model_zoo.from_pretrained`` can dispatch on it.
"""

from __future__ import annotations

import fnmatch
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, TypeVar

from ._inputs import INPUTS
from .errors import ModelError

if TYPE_CHECKING:
    from torch import nn

__all__ = [
    "ModelSpec",
    "entry_point",
    "get_architecture",
    "get_model_spec",
    "list_models",
    "register_architecture",
    "register_model",
]

#: Illumination split → metric → value (per cent), as printed in a paper table.
PaperMetrics = Mapping[str, Mapping[str, float]]

_EMPTY: Mapping[str, Any] = MappingProxyType({})


@dataclass(frozen=True)
class ModelSpec:
    """What the data side and the training loop need to know about a named model.

    Attributes:
        name: the registry name, passed to :func:`create_model`.
        family: the architecture family (``"dmf"``: dynamic multiscale fusion
            network; ``"offnet"``: the OFF-Net baseline).
        fusion: the paper's fusion setting: ``"none"``, ``"early"``, ``"cross"``,
            ``"mixed"``, or ``"baseline"`` for OFF-Net.
        inputs: the keys ``forward`` reads from its input dict, each from the
            vocabulary :data:`model_zoo.INPUTS`, without repeats.
        input1: for ``dmf``, the input whose backbone features F1 are reduced,
            filtered and concatenated; ``None`` for other families.
        input2: for ``dmf``, the input whose features F2 generate the filters
            (equal to ``input1`` in the single-input rows).
        description: one line for listings and model cards.
        kwargs: keyword arguments the entry point passes to the model class
            (the paper's configuration).
        tiny_kwargs: overrides that shrink the model for CPU tests and demos
            (same architecture, small backbone and widths).
        paper: metrics the paper reports for this configuration (accuracy,
            IoU, F1 in per cent, FPS), keyed by illumination split
            (``"low"``, ``"medium"``, ``"high"``, ``"overall"``).
        hub_id: a Hub repository with trained weights, when one is published
            (the leaderboard page links a paper row's card to it).
    """

    name: str
    family: str
    fusion: str
    inputs: tuple[str, ...]
    input1: str | None = None
    input2: str | None = None
    description: str = ""
    kwargs: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)
    tiny_kwargs: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)
    paper: PaperMetrics = field(default_factory=lambda: _EMPTY)
    hub_id: str | None = None

    def __post_init__(self) -> None:
        unknown = [k for k in self.inputs if k not in INPUTS]
        if unknown:
            raise ModelError(f"model {self.name!r} declares unknown inputs {unknown}")
        if len(set(self.inputs)) != len(self.inputs):
            raise ModelError(f"model {self.name!r} declares repeated inputs {self.inputs}")


ModelT = TypeVar("ModelT", bound="nn.Module")
EntryPoint = Callable[..., "nn.Module"]

_model_entrypoints: dict[str, EntryPoint] = {}
_model_specs: dict[str, ModelSpec] = {}
_architectures: dict[str, type[nn.Module]] = {}


def register_model(spec: ModelSpec) -> Callable[[Callable[..., ModelT]], Callable[..., ModelT]]:
    """Decorator registering a model entry point under ``spec.name``.

    The decorated function takes keyword overrides and returns a new model.

    Raises:
        ModelError: the name is already registered.
    """

    def decorator(fn: Callable[..., ModelT]) -> Callable[..., ModelT]:
        if spec.name in _model_entrypoints:
            raise ModelError(f"model {spec.name!r} is registered twice")
        _model_entrypoints[spec.name] = fn
        _model_specs[spec.name] = spec
        return fn

    return decorator


def entry_point(
    specs: Mapping[str, ModelSpec],
) -> Callable[[Callable[..., ModelT]], Callable[..., ModelT]]:
    """Register ``fn`` under its own name (as timm's ``register_model``), with ``specs[name]``.

    ``fn(name, **kwargs)`` builds the model; the registered entry point is
    ``fn`` with ``name`` given, so each name is written once, in its ``def``.

    Raises:
        ModelError: ``specs`` has no entry of that name, or it is registered twice.
    """

    def decorator(fn: Callable[..., ModelT]) -> Callable[..., ModelT]:
        name = fn.__name__
        if name not in specs:
            raise ModelError(f"model {name!r} has no configuration")

        @functools.wraps(fn)
        def entry(**kwargs: Any) -> ModelT:
            return fn(name, **kwargs)

        return register_model(specs[name])(entry)

    return decorator


def register_architecture(cls: type[ModelT]) -> type[ModelT]:
    """Class decorator: make ``cls`` loadable by name from a ``config.json``."""
    _architectures[cls.__name__] = cls
    return cls


def get_architecture(name: str) -> type[nn.Module]:
    """The model class registered as ``name``.

    Raises:
        ModelError: no such architecture.
    """
    try:
        return _architectures[name]
    except KeyError:
        raise ModelError(
            f"unknown architecture {name!r}; known: {sorted(_architectures)}"
        ) from None


def list_models(pattern: str = "*", *, family: str | None = None) -> list[str]:
    """Registered model names matching a shell ``pattern``, sorted.

    Args:
        pattern: e.g. ``"dmf_mixed_*"``.
        family: keep only this family (``"dmf"``, ``"offnet"``).
    """
    return sorted(
        name
        for name, spec in _model_specs.items()
        if fnmatch.fnmatchcase(name, pattern) and (family is None or spec.family == family)
    )


def get_model_spec(name: str) -> ModelSpec:
    """The :class:`ModelSpec` registered as ``name``.

    Raises:
        ModelError: no such model.
    """
    try:
        return _model_specs[name]
    except KeyError:
        raise ModelError(f"unknown model {name!r}; known models: {list_models()}") from None


def get_entrypoint(name: str) -> EntryPoint:
    """The entry point registered as ``name``.

    Raises:
        ModelError: no such model.
    """
    get_model_spec(name)
    return _model_entrypoints[name]
