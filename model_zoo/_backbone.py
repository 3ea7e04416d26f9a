"""ImageNet initialisation of a timm backbone: which weights, where from, strict loading.

DRN-A-50 (Yu et al., CVPR 2017), the DMF backbone, is torchvision's ResNet-50
with layer3/layer4 dilated, and it starts from torchvision's ImageNet weights.
timm publishes those weights on the Hub as ``timm/resnet50.tv_in1k``; timm's
*default* ``resnet50`` weights (``a1_in1k``) come from another training recipe,
so :data:`IMAGENET_TAGS` picks the torchvision ones. Other backbones use timm's
default tag.

The weights arrive the way timm fetches any weight (``hf_hub_download`` of the
repo's ``model.safetensors``, same cache), or from a local file for machines
without the Hub: safetensors, or a torch ``.pth``/``.bin`` state dict of the
same timm model (torchvision's own ResNet checkpoints have timm's key names).
Loading is strict: every backbone tensor must be in the file with its shape,
and nothing but the classifier (which ``features_only`` drops) may be left
over. Batch-norm layers split per input (``InputBatchNorm``) get the file's
values in every copy.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor, nn

from ._layers import InputBatchNorm
from .hub import PretrainedError, PretrainedNotFoundError

__all__ = [
    "BACKBONE_WEIGHTS_NAME",
    "IMAGENET_TAGS",
    "RANDOM_INIT",
    "BackboneWeightsError",
    "BackboneWeightsNotFoundError",
    "check_backbone_init",
    "classifier_prefixes",
    "fetch_imagenet_weights",
    "file_init",
    "file_sha256",
    "imagenet_init",
    "imagenet_weights_id",
    "load_backbone_state",
    "read_state_dict",
]

#: The file timm's Hub repositories hold the weights in.
BACKBONE_WEIGHTS_NAME = "model.safetensors"
#: timm pretrained tag per backbone where the paper calls for other weights than timm's default.
IMAGENET_TAGS: Mapping[str, str] = {"resnet50": "tv_in1k"}
#: ``backbone_init`` of a backbone that kept timm's random initialisation.
RANDOM_INIT = "random"

_IMAGENET_PREFIX = "imagenet:"
_FILE_PREFIX = "file:"
_SHOWN = 5


class BackboneWeightsError(PretrainedError):
    """ImageNet weights for a backbone cannot be read or do not fit it."""


class BackboneWeightsNotFoundError(BackboneWeightsError, PretrainedNotFoundError):
    """The backbone weights are not on the Hub, not in the cache, or the file does not exist."""


def imagenet_weights_id(backbone: str) -> str:
    """Hub repo of the ImageNet weights for timm model ``backbone``.

    ``resnet50`` → ``timm/resnet50.tv_in1k`` (see :data:`IMAGENET_TAGS`); a name
    with a tag (``resnet18.a1_in1k``) or any other model → timm's pretrained
    config for it.

    Raises:
        BackboneWeightsNotFoundError: timm knows no Hub weights for the name.
    """
    from timm.models import get_pretrained_cfg

    name = backbone
    if "." not in name and name in IMAGENET_TAGS:
        name = f"{name}.{IMAGENET_TAGS[name]}"
    cfg = get_pretrained_cfg(name)
    if cfg is None or not cfg.hf_hub_id:
        raise BackboneWeightsNotFoundError(f"timm has no Hub weights for backbone {name!r}")
    return str(cfg.hf_hub_id)


def classifier_prefixes(backbone: str) -> tuple[str, ...]:
    """Module names of the classifier in a full checkpoint of ``backbone`` (``fc`` for ResNets)."""
    from timm.models import get_pretrained_cfg

    cfg = get_pretrained_cfg(backbone)
    classifier = None if cfg is None else cfg.classifier
    if classifier is None:
        return ()
    return (classifier,) if isinstance(classifier, str) else tuple(classifier)


def _missing_message(repo_id: str) -> str:
    return (
        f"ImageNet backbone weights {repo_id} ({BACKBONE_WEIGHTS_NAME}) are not in the "
        "Hugging Face cache and cannot be downloaded (offline?); give a local copy with "
        f"--backbone-weights FILE, or fetch them once with HF_HUB_OFFLINE=0 or "
        f"`hf download {repo_id} {BACKBONE_WEIGHTS_NAME}`"
    )


def fetch_imagenet_weights(repo_id: str) -> Path:
    """Local path of ``repo_id``'s ``model.safetensors``, downloaded or from the Hub cache.

    Raises:
        BackboneWeightsNotFoundError: offline (or no connection) and not cached,
            or the repo/file does not exist; the message says how to supply it.
        BackboneWeightsError: any other Hub failure.
    """
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import (
        EntryNotFoundError,
        LocalEntryNotFoundError,
        RepositoryNotFoundError,
        RevisionNotFoundError,
    )

    try:
        return Path(hf_hub_download(repo_id=repo_id, filename=BACKBONE_WEIGHTS_NAME))
    except LocalEntryNotFoundError as err:
        raise BackboneWeightsNotFoundError(_missing_message(repo_id)) from err
    except (RepositoryNotFoundError, RevisionNotFoundError, EntryNotFoundError) as err:
        raise BackboneWeightsNotFoundError(
            f"the Hub has no {BACKBONE_WEIGHTS_NAME} in {repo_id}; "
            "give a local copy with --backbone-weights FILE"
        ) from err
    except (OSError, ValueError) as err:
        raise BackboneWeightsError(
            f"cannot fetch {repo_id}/{BACKBONE_WEIGHTS_NAME}: {err}"
        ) from err


def _is_safetensors(path: Path) -> bool:
    # safetensors: an 8-byte little-endian header length, then the JSON header
    with path.open("rb") as f:
        head = f.read(9)
    return len(head) == 9 and head[8:9] == b"{"


def read_state_dict(path: Path) -> dict[str, Tensor]:
    """The tensors of a safetensors file or a torch state dict (``.pth``/``.bin``).

    A torch file may hold the state dict itself or wrap it under ``state_dict``
    or ``model`` (common training checkpoints). Torch files are read with
    ``weights_only=True``: no code in them runs.

    Raises:
        BackboneWeightsNotFoundError: no such file.
        BackboneWeightsError: not a readable weight file, or not a mapping of tensors.
    """
    if not path.is_file():
        raise BackboneWeightsNotFoundError(f"{path}: no such backbone weight file")
    try:
        if _is_safetensors(path):
            from safetensors.torch import load_file

            return load_file(str(path), device="cpu")
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # safetensors and torch raise many types for a bad file
        raise BackboneWeightsError(f"{path}: not a readable weight file ({err})") from err
    for wrapper in ("state_dict", "model"):
        if isinstance(loaded, Mapping) and isinstance(loaded.get(wrapper), Mapping):
            loaded = loaded[wrapper]
    if not isinstance(loaded, Mapping) or not all(
        isinstance(k, str) and isinstance(v, Tensor) for k, v in loaded.items()
    ):
        raise BackboneWeightsError(f"{path}: holds no state dict (name → tensor)")
    return dict(loaded)


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file (recorded as ``backbone_init = "file:<sha256>"``)."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _file_keys(backbone: nn.Module) -> dict[str, list[str]]:
    """Checkpoint name → the backbone's state-dict names that take its value.

    An ``InputBatchNorm`` at ``p`` holds ``p.norms.<i>.<name>``; a checkpoint of
    the plain timm model has ``p.<name>``, which fills every copy.
    """
    copies = {
        name: len(module.norms)
        for name, module in backbone.named_modules()
        if isinstance(module, InputBatchNorm)
    }
    out: dict[str, list[str]] = {}
    for key in backbone.state_dict():
        plain = key
        for prefix, n in copies.items():
            for i in range(n):
                marker = f"{prefix}.norms.{i}."
                if key.startswith(marker):
                    plain = f"{prefix}.{key[len(marker) :]}"
        out.setdefault(plain, []).append(key)
    return out


def _listed(label: str, items: list[str]) -> str:
    more = f" (+{len(items) - _SHOWN} more)" if len(items) > _SHOWN else ""
    return f"{len(items)} {label}: {', '.join(items[:_SHOWN])}{more}"


def load_backbone_state(
    backbone: nn.Module,
    state: Mapping[str, Tensor],
    source: str,
    *,
    ignore: tuple[str, ...] = (),
) -> None:
    """Copy a plain timm checkpoint into ``backbone`` (a ``features_only`` model), strictly.

    Args:
        backbone: the backbone, possibly with per-input batch norms.
        state: the checkpoint's tensors.
        source: what to call the checkpoint in errors (its path or repo).
        ignore: module prefixes in the checkpoint the backbone lacks on purpose
            (the classifier, ``fc`` for ResNets).

    Raises:
        BackboneWeightsError: a backbone tensor is missing from the checkpoint,
            the checkpoint has tensors the backbone does not, or shapes differ;
            the message names the first of each.
    """
    targets = _file_keys(backbone)
    own = backbone.state_dict()
    offered = {k for k in state if not any(k == p or k.startswith(f"{p}.") for p in ignore)}
    # BatchNorm's step counter is absent from torchvision checkpoints and means nothing here
    needed = {k for k in targets if not k.endswith("num_batches_tracked")}
    missing = sorted(needed - offered)
    unexpected = sorted(offered - set(targets))
    wrong = sorted(
        f"{k} {tuple(state[k].shape)} vs {tuple(own[targets[k][0]].shape)}"
        for k in offered & set(targets)
        if state[k].shape != own[targets[k][0]].shape
    )
    problems = [
        _listed(label, items)
        for label, items in (
            ("missing", missing),
            ("unexpected", unexpected),
            ("wrong shape", wrong),
        )
        if items
    ]
    if problems:
        raise BackboneWeightsError(
            f"{source} does not fit the backbone ({type(backbone).__name__}): "
            + "; ".join(problems)
        )
    new = {
        key: state[plain] if plain in state else own[key]
        for plain, keys in targets.items()
        for key in keys
    }
    backbone.load_state_dict(new, strict=True)


def check_backbone_init(value: str) -> str:
    """``value`` if it is a ``backbone_init`` record: random, imagenet:<repo>, file:<sha256>.

    Raises:
        BackboneWeightsError: anything else.
    """
    if value == RANDOM_INIT or (
        value.startswith(_IMAGENET_PREFIX) and len(value) > len(_IMAGENET_PREFIX)
    ):
        return value
    digest = value.removeprefix(_FILE_PREFIX)
    if (
        value.startswith(_FILE_PREFIX)
        and len(digest) == 64
        and all(c in "0123456789abcdef" for c in digest)
    ):
        return value
    raise BackboneWeightsError(
        f"backbone_init must be 'random', 'imagenet:<repo>' or 'file:<sha256>', not {value!r}"
    )


def imagenet_init(repo_id: str) -> str:
    """The ``backbone_init`` record of weights from Hub repo ``repo_id``."""
    return f"{_IMAGENET_PREFIX}{repo_id}"


def file_init(path: Path) -> str:
    """The ``backbone_init`` record of weights from a local file (its content hash)."""
    return f"{_FILE_PREFIX}{file_sha256(path)}"
