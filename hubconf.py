"""PyTorch Hub entry points: one per registered model (``model_zoo.list_models()``).

From a clone (or ``"OWNER/REPO"`` for the GitHub repository that holds this file)::

    import torch
    model = torch.hub.load(".", "dmf_mixed_rgb_rgdd", source="local", weights=None)
    model = torch.hub.load(".", "dmf_mixed_rgb_rgdd", source="local", weights="runs/mixed")

``weights`` is ``None`` (random), a ``tomd train`` run folder or a
``save_pretrained`` folder, or a Hub id ``ORG/NAME``; other keyword arguments
go to ``model_zoo.create_model``. The entry points come from the registry
when ``torch.hub`` asks for them (``dir()`` and attribute lookup, PEP 562):
importing this file imports only the two packages' light ``__init__`` modules,
while ``torch.hub`` has the repository on ``sys.path``, so that their
submodules load from this checkout afterwards. See ``model_zoo/torch_hub.py``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import model_zoo
import tomd_datasets

if TYPE_CHECKING:  # not at run time: torch.hub would list the names as entry points
    from collections.abc import Callable
    from typing import Any

#: What ``torch.hub`` checks is importable before it calls an entry point.
dependencies = [
    "torch",
    "torchvision",
    "timm",
    "safetensors",
    "huggingface_hub",
    "numpy",
    "jinja2",
    "yaml",
]

__all__ = ["dependencies"]
_PACKAGES = (model_zoo, tomd_datasets)  # imported while torch.hub has the checkout on sys.path


def __getattr__(name: str) -> Callable[..., Any]:
    if name.startswith("_"):
        raise AttributeError(f"module 'hubconf' has no attribute {name!r}")
    from model_zoo import torch_hub

    if name not in torch_hub.entry_names():
        raise AttributeError(f"module 'hubconf' has no attribute {name!r}")
    entry = torch_hub.entry_point(name)
    globals()[name] = entry
    return entry


def __dir__() -> list[str]:
    from model_zoo import torch_hub

    return sorted({*__all__, *torch_hub.entry_names()})
