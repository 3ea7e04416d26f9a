"""The paper's dynamic multiscale fusion network (DMF) and its Table IV configurations.

Architecture (TOMD paper, section IV-A; DMNet, He et al., ICCV 2019)::

    Input 1 ──► shared backbone ──► F1 ─┬──────────────────────────────┐
    Input 2 ──► shared backbone ──► F2 ─┼─► DCM_k (k = 1, 3, 5, 7) ──► O_k
                                        │                              │
                              concat [F1, O_1, O_3, O_5, O_7] ◄─────────┘
                              → 3×3 conv 512 + BN + ReLU → dropout 0.1 → 1×1 conv
                              → bilinear upsampling to the input size → logits

* **Backbone**: a timm ``features_only`` model at output stride 8, its last
  feature map used (default ``resnet50`` with ``output_stride=8``: layer3/4
  dilated 2/4, the parameter shapes of DRN-A-50). One backbone, shared by both
  inputs (the paper's "shared backbone"); when both inputs are the same key
  (the single-input rows of Table IV) it runs once and F2 = F1.
* **Batch norm in the shared backbone** (``backbone_norm``): with two
  different inputs the convolutions are shared but each input has its own
  batch-norm layers (``per_input``, the default; as in CEN, Wang et al.,
  NeurIPS 2020). One shared set (``shared``) averages RGB and rgD statistics
  into running means that fit neither: on the demo's synthetic TOMD the mixed
  RGB + rgD_d model trained to the same loss as RGB-only but scored IoU 0.00 in
  eval mode, and 0.74 with per-input normalisation. The paper does not say
  which it used; ``shared`` remains available to reproduce either reading.
* **Inputs with 1 channel** (D_s, D_d) reach the 3-channel backbone through a
  per-input 1×1 convolution 1 → 3 (no bias) whose weights start at 1: it feeds
  (D, D, D) to the RGB stem, which equals timm's ``in_chans=1`` adaptation of a
  pretrained first conv (the three RGB kernels summed), and is then learned.
  3-channel inputs (RGB, rgD) go straight in, so with RGB + rgD every layer,
  the first conv included, is shared, as the paper describes.
* **DCM** (``DynamicConvModule``): f_k = 1×1 conv + BN + ReLU reduces F1 to
  c' channels; g_k = adaptive average pooling of F2 to k×k then a 1×1 conv
  gives one k×k filter per sample and channel; depthwise convolution of
  f_k(F1) with g_k(F2) — all samples in one grouped conv (groups = B·c') —
  then BN + ReLU and the 1×1 conv (+ BN + ReLU) that gives O_k, as in DMNet's
  reference implementation.
* **Which F is concatenated**: F1, the features the filters are applied to
  (DMNet concatenates the map its DCMs filter). In cross/mixed fusion F1 is
  the RGB stream and F2 (depth or rgD) only shapes the filters. The paper
  leaves open whether F2 joins too; ``concat_f2=True`` (the ``*_catf2``
  registry entries) concatenates [F1, F2, O_1..O_7], as a diagnostic.
* **ImageNet initialisation** (``backbone_pretrained`` or
  :meth:`DynamicFusionNet.load_backbone_weights`): torchvision's ResNet-50
  weights, ``timm/resnet50.tv_in1k``, the ones DRN-A-50 starts from (see
  ``model_zoo._backbone``); ``backbone_init`` in config.json records where the
  backbone started (``random``, ``imagenet:<repo>``, ``file:<sha256>``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch.nn.functional as F
from torch import Tensor, nn

from tomd_datasets.inputs import DENSE_DEPTH, INPUT_LABELS, RGB, RGD_D, RGD_S, SPARSE_DEPTH

from ._backbone import (
    RANDOM_INIT,
    check_backbone_init,
    classifier_prefixes,
    fetch_imagenet_weights,
    file_init,
    imagenet_init,
    imagenet_weights_id,
    load_backbone_state,
    read_state_dict,
)
from ._dcm_blocks import (
    DynamicConvModule,
    DynamicMultiscaleHead,
    adaptive_avg_pool_matmul,
    dynamic_depthwise_conv,
    input_adapter,
)
from ._inputs import INPUTS
from ._layers import InputBatchNorm, split_batchnorms
from ._registry import ModelSpec, entry_point, register_architecture
from .errors import ModelError
from .hub import HubModel

__all__ = [
    "DynamicConvModule",
    "DynamicFusionNet",
    "DynamicMultiscaleHead",
    "adaptive_avg_pool_matmul",
    "dynamic_depthwise_conv",
]


# -- model -----------------------------------------------------------------------


def _timm_backbone(name: str, output_stride: int) -> Any:
    """timm's ``name`` as a ``features_only`` model at ``output_stride``, random weights.

    Raises:
        ModelError: timm cannot build it.
    """
    import timm  # deferred: listing the registry (which imports this module) stays light

    try:
        # ImageNet weights are loaded afterwards, by load_backbone_weights: timm's
        # pretrained=True would take timm's default tag, not torchvision's.
        return timm.create_model(
            name,
            pretrained=False,
            features_only=True,
            out_indices=(-1,),
            output_stride=output_stride,
        )
    except (RuntimeError, ValueError, TypeError, OSError) as err:
        raise ModelError(f"cannot build timm backbone {name!r}: {err}") from err


@register_architecture
class DynamicFusionNet(HubModel):
    """Dynamic multiscale fusion network: shared backbone, parallel DCMs, DMNet head.

    Args:
        input1: input key whose features F1 are filtered and concatenated.
        input2: input key whose features F2 generate the filters (same key as
            ``input1`` for the single-input configurations).
        backbone: timm model name (``features_only`` and ``output_stride``
            must be supported).
        output_stride: backbone output stride (8 = DRN-A).
        kernel_sizes: DCM filter sizes.
        reduced_channels: c' of each DCM.
        bottleneck_channels: width of the 3×3 bottleneck.
        dropout: dropout before the classifier.
        num_classes: output classes (2: non-traversable, traversable).
        backbone_pretrained: start the backbone from ImageNet weights through
            the Hub (``timm/resnet50.tv_in1k`` for ``resnet50``; downloads once,
            then the cache; never needed when loading saved weights). See
            :meth:`load_backbone_weights`.
        backbone_norm: ``per_input`` (default): shared convolutions, one set of
            batch-norm layers per input when the two inputs differ; ``shared``:
            one set for both (see the module docstring for why not).
        max_depth_m: depth clip/scale used by ``preprocess``, metres.
        concat_f2: concatenate F2 beside F1 and the O_k before the bottleneck
            (a diagnostic; the paper's reading is ``False``).
        backbone_init: where the backbone's weights started, recorded in
            config.json (``random``, ``imagenet:<repo>``, ``file:<sha256>``);
            a record only, it loads nothing (:meth:`load_backbone_weights` sets it).
        model_name: registry name, recorded in config.json.

    Forward:
        ``model({input1: x1, input2: x2})`` with raw tensors (see
        ``model_zoo.INPUTS``) → logits ``(B, num_classes, H, W)``.
    """

    def __init__(
        self,
        input1: str = "rgb",
        input2: str = "rgd_d",
        *,
        backbone: str = "resnet50",
        output_stride: int = 8,
        kernel_sizes: Sequence[int] = (1, 3, 5, 7),
        reduced_channels: int = 512,
        bottleneck_channels: int = 512,
        dropout: float = 0.1,
        num_classes: int = 2,
        backbone_pretrained: bool = False,
        backbone_norm: str = "per_input",
        max_depth_m: float = 100.0,
        concat_f2: bool = False,
        backbone_init: str = RANDOM_INIT,
        model_name: str | None = None,
    ) -> None:
        super().__init__()
        if backbone_norm not in ("per_input", "shared"):
            raise ModelError(f"backbone_norm must be per_input or shared, not {backbone_norm!r}")
        for key in (input1, input2):
            if key not in INPUTS or INPUTS[key].channels == 0:
                raise ModelError(f"{key!r} is not an image-like input of the vocabulary")
        self.input1 = input1
        self.input2 = input2
        self.required_inputs = (input1,) if input1 == input2 else (input1, input2)
        self.backbone_name = backbone
        self.output_stride = output_stride
        self.kernel_sizes = tuple(int(k) for k in kernel_sizes)
        self.reduced_channels = reduced_channels
        self.bottleneck_channels = bottleneck_channels
        self.dropout_rate = dropout
        self.num_classes = num_classes
        self.backbone_pretrained = backbone_pretrained
        self.backbone_norm = backbone_norm
        self.max_depth_m = max_depth_m
        self.concat_f2 = concat_f2
        self.backbone_init = check_backbone_init(backbone_init)
        self.model_name = model_name

        backbone_net = _timm_backbone(backbone, output_stride)
        self.backbone: nn.Module = backbone_net
        two_inputs = input1 != input2
        self._input_norms: list[InputBatchNorm] = (
            split_batchnorms(backbone_net, 2) if two_inputs and backbone_norm == "per_input" else []
        )
        in_channels = int(backbone_net.feature_info.channels()[-1])
        self.adapters = nn.ModuleDict(
            {key: input_adapter() for key in self.required_inputs if INPUTS[key].channels == 1}
        )
        self.head = DynamicMultiscaleHead(
            in_channels,
            reduced_channels,
            self.kernel_sizes,
            bottleneck_channels,
            num_classes,
            dropout,
            concat_f2=concat_f2,
        )
        if backbone_pretrained:
            self.load_backbone_weights()

    def load_backbone_weights(self, path: str | Path | None = None) -> str:
        """Initialise the shared backbone from ImageNet weights, strictly.

        Every batch-norm copy of a per-input backbone gets the file's values.
        Only the backbone changes (adapters and head keep their weights).

        Args:
            path: a local weight file (safetensors, or a torch ``.pth``/``.bin``
                state dict of the plain timm model; its classifier is ignored);
                ``None``: the Hub's weights for this backbone
                (:func:`model_zoo._backbone.imagenet_weights_id`), through the
                huggingface_hub cache.

        Returns:
            The new ``backbone_init`` record (``imagenet:<repo>`` or ``file:<sha256>``).

        Raises:
            BackboneWeightsNotFoundError: no such file, or the Hub weights are
                not cached and cannot be downloaded (the message says how to
                supply them).
            BackboneWeightsError: an unreadable file, or tensors that do not fit
                (named in the message).
        """
        if path is None:
            label = imagenet_weights_id(self.backbone_name)
            source = fetch_imagenet_weights(label)
        else:
            source = Path(path)
            label = str(source)
        state = read_state_dict(source)
        load_backbone_state(
            self.backbone, state, label, ignore=classifier_prefixes(self.backbone_name)
        )
        self.backbone_init = imagenet_init(label) if path is None else file_init(source)
        return self.backbone_init

    def get_config(self) -> dict[str, Any]:
        return {
            "input1": self.input1,
            "input2": self.input2,
            "backbone": self.backbone_name,
            "output_stride": self.output_stride,
            "kernel_sizes": list(self.kernel_sizes),
            "reduced_channels": self.reduced_channels,
            "bottleneck_channels": self.bottleneck_channels,
            "dropout": self.dropout_rate,
            "num_classes": self.num_classes,
            "backbone_pretrained": self.backbone_pretrained,
            "backbone_norm": self.backbone_norm,
            "max_depth_m": self.max_depth_m,
            "concat_f2": self.concat_f2,
            "backbone_init": self.backbone_init,
            "model_name": self.model_name,
        }

    def extract(self, key: str, x: Tensor) -> Tensor:
        """Backbone features of one normalised input: ``(B, C_in, H, W)`` → ``(B, c, H/8, W/8)``."""
        if key in self.adapters:
            x = self.adapters[key](x)
        active = 0 if key == self.input1 else 1
        for norm in self._input_norms:
            norm.active = active
        features: list[Tensor] = self.backbone(x)
        return features[-1]

    def forward_features(self, inputs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """F1, F2 from normalised inputs (F2 is F1 for single-input configurations)."""
        f1 = self.extract(self.input1, inputs[self.input1])
        f2 = f1 if self.input2 == self.input1 else self.extract(self.input2, inputs[self.input2])
        return f1, f2

    def forward_normalized(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """Normalised inputs → logits ``(B, num_classes, H, W)`` at the input size."""
        size = inputs[self.input1].shape[-2:]
        f1, f2 = self.forward_features(inputs)
        logits = self.head(f1, f2)
        return F.interpolate(logits, size=size, mode="bilinear", align_corners=False)


# -- builder ---------------------------------------------------------------------


def _create(name: str, **kwargs: Any) -> DynamicFusionNet:
    spec = default_cfgs[name]
    config: dict[str, Any] = {"input1": spec.input1, "input2": spec.input2, **spec.kwargs}
    config.update(kwargs)
    config["model_name"] = name
    return DynamicFusionNet(**config)


# -- default configurations (Table IV) ---------------------------------------------

#: Short input codes of the model names → input keys.
_SHORT = {"rgb": RGB, "ds": SPARSE_DEPTH, "dd": DENSE_DEPTH, "rgds": RGD_S, "rgdd": RGD_D}
_LABEL = {short: INPUT_LABELS[key] for short, key in _SHORT.items()}

_PAPER_KWARGS: Mapping[str, Any] = {
    "backbone": "resnet50",
    "output_stride": 8,
    "kernel_sizes": (1, 3, 5, 7),
    "reduced_channels": 512,
    "bottleneck_channels": 512,
    "dropout": 0.1,
}
_TINY_KWARGS: Mapping[str, Any] = {
    "backbone": "test_resnet",
    "reduced_channels": 16,
    "bottleneck_channels": 32,
}


def _m(acc: float, iou: float, f1: float) -> dict[str, float]:
    return {"accuracy": acc, "iou": iou, "f1": f1}


# Table IV of the paper, (a) low, (b) medium, (c) high, (d) summary. The
# single-modality depth rows appear in the summary only.
_TABLE_IV: dict[tuple[str, str], dict[str, dict[str, float]]] = {
    ("rgb", "rgb"): {
        "low": _m(91.06, 80.13, 88.46),
        "medium": _m(96.71, 91.71, 95.36),
        "high": _m(92.68, 79.58, 79.58),  # F1 = IoU as printed (likely a typo)
        "overall": _m(94.18, 85.47, 89.30),
    },
    ("ds", "ds"): {"overall": _m(94.74, 86.10, 91.72)},
    ("dd", "dd"): {"overall": _m(94.91, 86.52, 92.09)},
    ("rgds", "rgds"): {
        "low": _m(94.51, 86.65, 92.36),
        "medium": _m(96.54, 90.95, 94.67),
        "high": _m(91.09, 75.34, 84.33),
        "overall": _m(94.53, 85.59, 91.25),
    },
    ("rgdd", "rgdd"): {
        "low": _m(94.65, 87.02, 92.72),
        "medium": _m(95.77, 89.88, 94.40),
        "high": _m(92.71, 79.88, 87.95),
        "overall": _m(95.07, 87.18, 92.59),
    },
    ("rgb", "ds"): {
        "low": _m(95.49, 89.27, 94.15),
        "medium": _m(97.61, 93.71, 96.56),
        "high": _m(90.88, 73.19, 80.60),
        "overall": _m(95.30, 87.18, 91.72),
    },
    ("rgb", "dd"): {
        "low": _m(95.78, 89.99, 94.57),
        "medium": _m(97.60, 93.79, 96.63),
        "high": _m(91.52, 75.40, 83.05),
        "overall": _m(95.41, 87.57, 92.25),
    },
    ("rgb", "rgds"): {
        "low": _m(95.32, 89.02, 94.01),
        "medium": _m(97.24, 92.87, 96.11),
        "high": _m(91.50, 75.48, 83.11),
        "overall": _m(95.24, 87.23, 92.09),
    },
    ("rgb", "rgdd"): {
        "low": _m(95.62, 89.62, 94.37),
        "medium": _m(97.19, 93.05, 96.17),
        "high": _m(93.76, 82.01, 88.90),
        # Table III adds the speed: 25.58 FPS on an A100.
        "overall": {**_m(95.85, 89.16, 94.27), "fps": 25.58},
    },
}


def _cfg(fusion: str, short1: str, short2: str, *, concat_f2: bool = False) -> ModelSpec:
    name = f"dmf_{fusion}_{short1}_{short2}" + ("_catf2" if concat_f2 else "")
    key1, key2 = _SHORT[short1], _SHORT[short2]
    pair = f"{_LABEL[short1]}/{_LABEL[short2]}"
    description = (
        f"Dynamic multiscale fusion network, {fusion} fusion, Input 1 / Input 2 = {pair} "
        "(TOMD paper, Table IV)."
    )
    if concat_f2:
        # the other reading of the paper's concatenation; no paper figures belong to it
        description = (
            description[:-1] + ", with F2 concatenated too (diagnostic, not in the paper)."
        )
    return ModelSpec(
        name=name,
        family="dmf",
        fusion=fusion,
        inputs=(key1,) if key1 == key2 else (key1, key2),
        input1=key1,
        input2=key2,
        description=description,
        kwargs={**_PAPER_KWARGS, "concat_f2": True} if concat_f2 else _PAPER_KWARGS,
        tiny_kwargs=_TINY_KWARGS,
        paper={} if concat_f2 else _TABLE_IV[(short1, short2)],
    )


default_cfgs: dict[str, ModelSpec] = {
    spec.name: spec
    for spec in (
        _cfg("none", "rgb", "rgb"),
        _cfg("none", "ds", "ds"),
        _cfg("none", "dd", "dd"),
        _cfg("early", "rgds", "rgds"),
        _cfg("early", "rgdd", "rgdd"),
        _cfg("cross", "rgb", "ds"),
        _cfg("cross", "rgb", "dd"),
        _cfg("mixed", "rgb", "rgds"),
        _cfg("mixed", "rgb", "rgdd"),
        _cfg("cross", "rgb", "dd", concat_f2=True),
        _cfg("mixed", "rgb", "rgdd", concat_f2=True),
    )
}

# -- entry points -----------------------------------------------------------------


_entry_point = entry_point(default_cfgs)


@_entry_point
def dmf_none_rgb_rgb(name: str, **kwargs: Any) -> DynamicFusionNet:
    """No fusion: RGB / RGB."""
    return _create(name, **kwargs)


@_entry_point
def dmf_none_ds_ds(name: str, **kwargs: Any) -> DynamicFusionNet:
    """No fusion: sparse depth / sparse depth."""
    return _create(name, **kwargs)


@_entry_point
def dmf_none_dd_dd(name: str, **kwargs: Any) -> DynamicFusionNet:
    """No fusion: dense depth / dense depth."""
    return _create(name, **kwargs)


@_entry_point
def dmf_early_rgds_rgds(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Early fusion: rgD_s / rgD_s."""
    return _create(name, **kwargs)


@_entry_point
def dmf_early_rgdd_rgdd(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Early fusion: rgD_d / rgD_d."""
    return _create(name, **kwargs)


@_entry_point
def dmf_cross_rgb_ds(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Cross fusion: RGB / sparse depth."""
    return _create(name, **kwargs)


@_entry_point
def dmf_cross_rgb_dd(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Cross fusion: RGB / dense depth."""
    return _create(name, **kwargs)


@_entry_point
def dmf_mixed_rgb_rgds(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Mixed fusion: RGB / rgD_s."""
    return _create(name, **kwargs)


@_entry_point
def dmf_mixed_rgb_rgdd(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Mixed fusion: RGB / rgD_d, the paper's best configuration."""
    return _create(name, **kwargs)


@_entry_point
def dmf_cross_rgb_dd_catf2(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Cross fusion RGB / dense depth, concatenating [F1, F2, O_k] (diagnostic)."""
    return _create(name, **kwargs)


@_entry_point
def dmf_mixed_rgb_rgdd_catf2(name: str, **kwargs: Any) -> DynamicFusionNet:
    """Mixed fusion RGB / rgD_d, concatenating [F1, F2, O_k] (diagnostic)."""
    return _create(name, **kwargs)
