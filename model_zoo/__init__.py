"""Models for traversable-path segmentation on TOMD.

The paper's dynamic multiscale fusion network in every fusion setting of its
Table IV, and the OFF-Net baseline, behind one registry and one interface::

    import model_zoo

    model_zoo.list_models()                      # ['dmf_cross_rgb_dd', ..., 'offnet_rgb_dd']
    spec = model_zoo.get_model_spec("dmf_mixed_rgb_rgdd")
    spec.inputs                                  # ('rgb', 'rgd_d'): keys of model_zoo.INPUTS
    model = model_zoo.create_model("dmf_mixed_rgb_rgdd")
    logits = model({"rgb": rgb_uint8, "rgd_d": rgd})   # (B, 2, H, W), class 1 = traversable

    model.save_pretrained("out/")                # config.json + model.safetensors + README.md
    model = model_zoo.from_pretrained("out/")    # or "ORG/NAME" on the Hub

Inputs are raw (uint8/[0, 1] colour, depth in metres, K in pixels); every model
normalises its own inputs (``model.preprocess``). Names are imported on first
use: ``import model_zoo`` (and the ``tomd`` command, which lives in
``model_zoo.cli``) imports no torch; the first model name used does,
and building a DMF model imports timm.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the names below, for type checkers (imported lazily at run time)
    from ._builder import create_model as create_model
    from ._inputs import IMAGENET_MEAN as IMAGENET_MEAN
    from ._inputs import IMAGENET_STD as IMAGENET_STD
    from ._inputs import INPUTS as INPUTS
    from ._inputs import InputSpec as InputSpec
    from ._registry import ModelSpec as ModelSpec
    from ._registry import get_model_spec as get_model_spec
    from ._registry import list_models as list_models
    from .dcm import DynamicFusionNet as DynamicFusionNet
    from .errors import ModelError as ModelError
    from .export import export_onnx as export_onnx
    from .hub import HubModel as HubModel
    from .hub import PretrainedError as PretrainedError
    from .hub import PretrainedNotFoundError as PretrainedNotFoundError
    from .hub import from_pretrained as from_pretrained
    from .hub import load_weights as load_weights
    from .offnet import OFFNet as OFFNet
    from .offnet import SurfaceNormalEstimator as SurfaceNormalEstimator

_EXPORTS: dict[str, str] = {
    "IMAGENET_MEAN": "model_zoo._inputs",
    "IMAGENET_STD": "model_zoo._inputs",
    "INPUTS": "model_zoo._inputs",
    "InputSpec": "model_zoo._inputs",
    "ModelSpec": "model_zoo._registry",
    "get_model_spec": "model_zoo._registry",
    "list_models": "model_zoo._registry",
    "create_model": "model_zoo._builder",
    "DynamicFusionNet": "model_zoo.dcm",
    "ModelError": "model_zoo.errors",
    "export_onnx": "model_zoo.export",
    "HubModel": "model_zoo.hub",
    "PretrainedError": "model_zoo.hub",
    "PretrainedNotFoundError": "model_zoo.hub",
    "from_pretrained": "model_zoo.hub",
    "load_weights": "model_zoo.hub",
    "OFFNet": "model_zoo.offnet",
    "SurfaceNormalEstimator": "model_zoo.offnet",
}
# the model families register themselves when imported: a registry lookup loads them all
_FAMILIES = ("model_zoo.dcm", "model_zoo.offnet")

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'model_zoo' has no attribute {name!r}")
    for family in _FAMILIES:
        importlib.import_module(family)
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
