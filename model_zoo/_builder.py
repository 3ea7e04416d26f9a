"""Building registered models: :func:`create_model`, from scratch or with trained weights.

It sits above both the registry (names, specs, entry points) and ``hub``
(saving and loading, which needs the registry to dispatch on a saved class).
"""

from __future__ import annotations

from typing import Any

from ._registry import get_entrypoint, get_model_spec
from .errors import ModelError
from .hub import HubModel, load_pretrained

__all__ = ["create_model"]


def create_model(
    name: str,
    *,
    pretrained: str | None = None,
    revision: str | None = None,
    cache_dir: str | None = None,
    local_files_only: bool = False,
    token: str | bool | None = None,
    **kwargs: Any,
) -> HubModel:
    """Build the registered model ``name``, optionally with trained weights.

    Args:
        name: a name from :func:`list_models`.
        pretrained: a local directory or a Hub repo id (``"ORG/NAME"``) holding
            ``config.json`` + ``model.safetensors`` written by
            ``save_pretrained``/``push_to_hub``. Its recorded configuration is
            the base, ``kwargs`` override it; weights load strictly (every
            tensor present, every shape equal) and only from safetensors.
        revision: Hub branch, tag or commit (Hub ids only).
        cache_dir: Hub cache directory (default: huggingface_hub's).
        local_files_only: never touch the network; use the Hub cache only.
        token: Hub token, as in huggingface_hub.
        **kwargs: overrides of the model class's keyword arguments, e.g.
            ``backbone="resnet18"`` or the spec's ``tiny_kwargs``;
            ``backbone_pretrained=True`` fetches ImageNet weights through timm
            (network) and is never needed when ``pretrained`` is given.

    Returns:
        The model, in train mode without ``pretrained`` and in eval mode with it
        (as huggingface_hub's ``from_pretrained`` does).

    Raises:
        ModelError: unknown name, bad arguments, or weights that cannot be
            found, read or matched to the model (see ``model_zoo.hub``).
    """
    spec = get_model_spec(name)
    if pretrained is None:
        try:
            model = get_entrypoint(name)(**kwargs)
        except TypeError as err:
            raise ModelError(f"bad arguments for model {name!r}: {err}") from err
        if not isinstance(model, HubModel):
            raise ModelError(f"entry point of {name!r} did not return a HubModel")
        return model

    return load_pretrained(
        str(pretrained),
        expected_model=spec.name,
        overrides=kwargs,
        revision=revision,
        cache_dir=cache_dir,
        local_files_only=local_files_only,
        token=token,
    )
