"""PyTorch Hub: hubconf.py at the root serves every registered model, with or without weights."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

import model_zoo
from model_zoo import PretrainedError
from model_zoo.torch_hub import weights_source

ROOT = Path(__file__).resolve().parents[2]
NAME = "dmf_mixed_rgb_rgdd"


@pytest.fixture
def from_github(monkeypatch: pytest.MonkeyPatch) -> None:
    """torch.hub's GitHub verbs (list, help) on this checkout: its download step returns ROOT."""
    monkeypatch.setattr(torch.hub, "_get_cache_or_reload", lambda *args, **kwargs: str(ROOT))


def hub_load(name: str, **kwargs) -> model_zoo.HubModel:
    return torch.hub.load(str(ROOT), name, source="local", **kwargs)


def logits(model, make_inputs) -> torch.Tensor:
    with torch.no_grad():
        return model.eval()(make_inputs(model.required_inputs, batch=1, seed=3))


def test_one_entry_point_per_registered_model(from_github) -> None:
    assert torch.hub.list("owner/repo") == model_zoo.list_models()
    spec = model_zoo.get_model_spec(NAME)
    assert spec.description in torch.hub.help("owner/repo", NAME)
    with pytest.raises(RuntimeError, match="Cannot find callable nope in hubconf"):
        hub_load("nope")


def test_random_weights_are_create_models(tiny_model) -> None:
    tiny = dict(model_zoo.get_model_spec(NAME).tiny_kwargs)
    torch.manual_seed(4)
    got = hub_load(NAME, weights=None, **tiny)
    want = tiny_model(NAME, seed=4)
    assert type(got) is type(want)
    assert got.training == want.training  # train mode, as create_model leaves it
    assert got.get_config() == want.get_config()
    mine, theirs = got.state_dict(), want.state_dict()
    assert list(mine) == list(theirs)
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)


@pytest.mark.parametrize("layout", ["run folder", "model folder"])
def test_folder_weights_give_from_pretraineds_logits(
    layout, tmp_path: Path, tiny_model, make_inputs
) -> None:
    run = tmp_path / "run"
    tiny_model(NAME, seed=5).save_pretrained(run / "model")  # as tomd train writes OUT/model
    weights = run if layout == "run folder" else run / "model"
    assert weights_source(weights) == str(run / "model")
    got = hub_load(NAME, weights=str(weights))
    assert not got.training
    want = model_zoo.from_pretrained(run / "model")
    assert torch.equal(logits(got, make_inputs), logits(want, make_inputs))
    with pytest.raises(PretrainedError, match="holds 'dmf_mixed_rgb_rgdd'"):
        hub_load("dmf_none_rgb_rgb", weights=str(weights))


def test_hub_id_weights_give_from_pretraineds_logits(hub, tiny_model, make_inputs) -> None:
    tiny_model(NAME, seed=6).push_to_hub("tomd/tiny-hubconf")
    got = hub_load(NAME, weights="tomd/tiny-hubconf")
    want = model_zoo.from_pretrained("tomd/tiny-hubconf")
    assert torch.equal(logits(got, make_inputs), logits(want, make_inputs))


@pytest.mark.slow
def test_a_checkout_that_is_not_installed(tmp_path: Path) -> None:
    """As torch.hub runs a downloaded checkout: nothing of it importable but through hubconf."""
    script = f"""
import sys
sys.path = [p for p in sys.path if p not in ("", {str(ROOT)!r})]
import torch.hub
torch.hub._get_cache_or_reload = lambda *args, **kwargs: {str(ROOT)!r}
names = torch.hub.list("owner/repo")
tiny = {{"backbone": "test_resnet", "reduced_channels": 16, "bottleneck_channels": 32}}
model = torch.hub.load({str(ROOT)!r}, {NAME!r}, source="local", weights=None, **tiny)
import model_zoo
print(len(names), type(model).__name__, model_zoo.__file__)
"""
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    count, cls, where = done.stdout.split()
    assert int(count) == len(model_zoo.list_models())
    assert cls == "DynamicFusionNet"
    assert where == str(ROOT / "model_zoo" / "__init__.py")


def test_hubconf_is_not_installed_as_a_module() -> None:
    """hubconf.py is the checkout's, for torch.hub: a wheel ships no top-level `hubconf`."""
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "py-modules" not in setuptools
    assert "hubconf" not in setuptools["packages"]
    assert (
        "hubconf.py"
        in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]["files"]
    )
