"""Fixtures for the model zoo tests: tiny models, raw inputs, a loopback Hub."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import hubserver  # tests/ is on pytest's pythonpath
import pytest
import torch

import model_zoo

#: Test image size: small, and not a multiple of 32 in width so that odd
#: feature-map sizes and non-dividing adaptive pooling are exercised.
HEIGHT, WIDTH = 64, 72


def _make_inputs(
    keys: tuple[str, ...], batch: int = 2, height: int = HEIGHT, width: int = WIDTH, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Raw inputs as the data side delivers them: uint8 rgb, depth in metres, K in pixels."""
    g = torch.Generator().manual_seed(seed)
    out: dict[str, torch.Tensor] = {}
    for key in keys:
        if key == "rgb":
            out[key] = torch.randint(
                0, 256, (batch, 3, height, width), generator=g, dtype=torch.uint8
            )
        elif key in ("sparse_depth", "dense_depth"):
            depth = 2.0 + 60.0 * torch.rand(batch, 1, height, width, generator=g)
            if key == "sparse_depth":
                depth = depth * (torch.rand(batch, 1, height, width, generator=g) < 0.1)
            out[key] = depth
        elif key in ("rgd_s", "rgd_d"):
            rgb = torch.rand(batch, 3, height, width, generator=g) + 1e-3
            rg = rgb[:, :2] / rgb.sum(1, keepdim=True)
            out[key] = torch.cat(
                [rg, 2.0 + 60.0 * torch.rand(batch, 1, height, width, generator=g)], 1
            )
        elif key == "intrinsics":
            k = torch.tensor([[80.0, 0.0, width / 2], [0.0, 75.0, height / 2], [0.0, 0.0, 1.0]])
            out[key] = k.expand(batch, 3, 3).clone()
        else:  # pragma: no cover - the vocabulary is fixed
            raise KeyError(key)
    return out


def _tiny_model(name: str, seed: int = 0, **overrides: object) -> model_zoo.HubModel:
    """The registered model ``name`` with its spec's tiny kwargs, deterministic weights."""
    torch.manual_seed(seed)
    spec = model_zoo.get_model_spec(name)
    model = model_zoo.create_model(name, **{**spec.tiny_kwargs, **overrides})
    assert isinstance(model, model_zoo.HubModel)
    return model


@pytest.fixture(name="make_inputs")
def make_inputs_fixture() -> Callable[..., dict[str, torch.Tensor]]:
    """``make_inputs(keys, batch=2, height=64, width=72, seed=0)`` → raw input dict."""
    return _make_inputs


@pytest.fixture(name="tiny_model")
def tiny_model_fixture() -> Callable[..., model_zoo.HubModel]:
    """``tiny_model(name, seed=0, **overrides)`` → registered model with tiny kwargs."""
    return _tiny_model


@pytest.fixture(name="hubserver")
def hubserver_fixture() -> ModuleType:
    """The shared ``tests/support/hubserver.py`` module."""
    return hubserver


@pytest.fixture(name="imagenet_like", scope="session")
def imagenet_like_fixture(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], Path]:
    """``imagenet_like(arch)`` → a ``model.safetensors`` laid out as timm's Hub repos hold it.

    The full timm model ``arch`` (classifier included), random weights, and
    batch-norm scales and running statistics drawn at random too, so that a
    load that skipped them could not pass for one that copied them. Written
    once per session and architecture (a ResNet-50 is ~100 MB, about a second).
    """
    root = tmp_path_factory.mktemp("imagenet-like")
    made: dict[str, Path] = {}

    def make(arch: str) -> Path:
        if arch not in made:
            import timm
            from safetensors.torch import save_file

            torch.manual_seed(1234)
            state = timm.create_model(arch).state_dict()
            g = torch.Generator().manual_seed(7)
            for key, value in state.items():
                if key.endswith("running_var"):
                    value.copy_(0.5 + torch.rand(value.shape, generator=g))
                elif value.is_floating_point() and value.ndim == 1:  # BN scale, shift, mean
                    value.copy_(torch.randn(value.shape, generator=g))
            made[arch] = root / f"{arch}.safetensors"
            save_file(state, str(made[arch]))
        return made[arch]

    return make


@pytest.fixture(autouse=True)
def _few_threads() -> Iterator[None]:
    # Two shared cores: more intra-op threads only add contention.
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(old)


@pytest.fixture
def hub(tmp_path: Path) -> Iterator[object]:
    """A running loopback Hub with huggingface_hub pointed at it and a fresh cache."""
    with (
        hubserver.LoopbackHub() as server,
        hubserver.use_hub(server.url, cache_dir=tmp_path / "hf-cache"),
    ):
        yield server


@pytest.fixture
def offline_hub(tmp_path: Path) -> Iterator[Path]:
    """huggingface_hub in offline mode (HF_HUB_OFFLINE) with an empty cache; yields the cache dir."""
    cache = tmp_path / "hf-cache"
    cache.mkdir()
    with hubserver.use_hub(None, cache_dir=cache, offline=True):
        yield cache
