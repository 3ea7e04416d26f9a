"""PyTorch Hub: the entry points that the repository's ``hubconf.py`` serves.

``torch.hub`` imports ``hubconf.py`` from the repository root (a GitHub
checkout it downloads, or a local folder with ``source="local"``), lists the
public callables it finds in ``dir()`` and calls the one asked for::

    model = torch.hub.load(".", "dmf_mixed_rgb_rgdd", source="local", weights=None)

There is one entry point per registered model, under the registry's name
(:func:`entry_names`); ``hubconf.py`` builds them on first use from the
registry (:func:`entry_point`), so a model added to the zoo is on the Hub
without an edit there. Each takes ``weights``:

* ``None``: random weights, ``model_zoo.create_model(name, **kwargs)`` (train mode);
* a local folder: a ``tomd train`` run folder ``OUT`` (its best model,
  ``OUT/model``), or any ``save_pretrained`` folder;
* a Hub id ``ORG/NAME``: weights that ``push_to_hub`` published (cached by
  ``huggingface_hub``; ``local_files_only=True`` never touches the network).

With weights the module is ``model_zoo.create_model(name, pretrained=...)``'s,
which is ``model_zoo.from_pretrained``'s (eval mode) after a check that the
folder or repository holds the configuration ``name``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import model_zoo  # its public face registers the model families on first use

from .hub import CONFIG_NAME, HubModel

__all__ = ["MODEL_DIR", "entry_names", "entry_point", "load", "weights_source"]

#: Where a ``tomd train`` run folder keeps its selected model (``OUT/model``).
MODEL_DIR = "model"


def entry_names() -> list[str]:
    """The entry points ``hubconf.py`` lists: every registered model's name, sorted."""
    return model_zoo.list_models()


def weights_source(weights: str | Path) -> str:
    """What ``from_pretrained`` reads for ``weights``.

    A ``tomd train`` run folder (``OUT/model/config.json`` and no
    ``OUT/config.json``) is its ``OUT/model``; anything else (a
    ``save_pretrained`` folder, a Hub id) is passed on as it is, and
    ``from_pretrained`` names what is wrong with it.
    """
    p = Path(weights)
    if p.is_dir() and not (p / CONFIG_NAME).is_file() and (p / MODEL_DIR / CONFIG_NAME).is_file():
        return str(p / MODEL_DIR)
    return str(weights)


def load(name: str, weights: str | Path | None = None, **kwargs: Any) -> HubModel:
    """The registered model ``name``, with random weights or those of ``weights``.

    Args:
        name: a name from ``model_zoo.list_models()``.
        weights: ``None`` (random), a run or ``save_pretrained`` folder, or a Hub id.
        **kwargs: as ``model_zoo.create_model``'s: model overrides (the spec's
            ``tiny_kwargs``, ``backbone=...``) and, with weights, ``revision``,
            ``cache_dir``, ``local_files_only``, ``token``.

    Raises:
        ModelError: unknown name or bad arguments.
        PretrainedError: the weights cannot be found or read, or hold another model.
    """
    if weights is None:
        return model_zoo.create_model(name, **kwargs)
    return model_zoo.create_model(name, pretrained=weights_source(weights), **kwargs)


def entry_point(name: str) -> Callable[..., HubModel]:
    """The ``torch.hub`` entry point of the registered model ``name``.

    Raises:
        ModelError: no such model.
    """
    spec = model_zoo.get_model_spec(name)

    def entry(weights: str | Path | None = None, **kwargs: Any) -> HubModel:
        return load(name, weights, **kwargs)

    entry.__name__ = entry.__qualname__ = name
    entry.__module__ = "hubconf"
    entry.__doc__ = (
        f"{spec.description}\n\n"
        f"Inputs: {', '.join(spec.inputs)}; output (B, 2, H, W) logits, class 1 traversable.\n"
        "weights: None (random), a `tomd train` run folder or save_pretrained folder, "
        "or a Hub id ORG/NAME.\n"
        f"Other keyword arguments go to model_zoo.create_model({name!r}, ...)"
        + (f"; tiny CPU variant: {dict(spec.tiny_kwargs)}." if spec.tiny_kwargs else ".")
    )
    return entry
