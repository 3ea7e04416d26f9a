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
normalises its own inputs (``model.preprocess``). Importing this package does
not import timm; building a DMF model does.
"""

from __future__ import annotations

from ._builder import create_model
from ._inputs import IMAGENET_MEAN, IMAGENET_STD, INPUTS, InputSpec
from ._registry import ModelSpec, get_model_spec, list_models
from .dcm import DynamicFusionNet
from .export import export_onnx
from .hub import (
    HubModel,
    PretrainedError,
    PretrainedNotFoundError,
    from_pretrained,
    load_weights,
)
from .offnet import OFFNet, SurfaceNormalEstimator

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "INPUTS",
    "DynamicFusionNet",
    "HubModel",
    "InputSpec",
    "ModelSpec",
    "OFFNet",
    "PretrainedError",
    "PretrainedNotFoundError",
    "SurfaceNormalEstimator",
    "create_model",
    "export_onnx",
    "from_pretrained",
    "get_model_spec",
    "list_models",
    "load_weights",
]
