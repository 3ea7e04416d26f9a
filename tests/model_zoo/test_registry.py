"""The registry, the input vocabulary and input normalisation."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

import model_zoo
from model_zoo._inputs import IMAGENET_MEAN, IMAGENET_STD, normalize_input, validate_inputs
from model_zoo.errors import ModelError

# Table IV of the paper, row by row: (name, fusion, Input 1, Input 2).
TABLE_IV = [
    ("dmf_none_rgb_rgb", "none", "rgb", "rgb"),
    ("dmf_none_ds_ds", "none", "sparse_depth", "sparse_depth"),
    ("dmf_none_dd_dd", "none", "dense_depth", "dense_depth"),
    ("dmf_early_rgds_rgds", "early", "rgd_s", "rgd_s"),
    ("dmf_early_rgdd_rgdd", "early", "rgd_d", "rgd_d"),
    ("dmf_cross_rgb_ds", "cross", "rgb", "sparse_depth"),
    ("dmf_cross_rgb_dd", "cross", "rgb", "dense_depth"),
    ("dmf_mixed_rgb_rgds", "mixed", "rgb", "rgd_s"),
    ("dmf_mixed_rgb_rgdd", "mixed", "rgb", "rgd_d"),
]


def test_registry_holds_every_table_iv_row_and_offnet() -> None:
    diagnostics = ["dmf_cross_rgb_dd_catf2", "dmf_mixed_rgb_rgdd_catf2"]
    expected = sorted([row[0] for row in TABLE_IV] + diagnostics + ["offnet_rgb_dd"])
    assert model_zoo.list_models() == expected
    assert model_zoo.list_models("dmf_mixed_*") == [
        "dmf_mixed_rgb_rgdd",
        "dmf_mixed_rgb_rgdd_catf2",
        "dmf_mixed_rgb_rgds",
    ]
    assert model_zoo.list_models(family="offnet") == ["offnet_rgb_dd"]


@pytest.mark.parametrize(("name", "fusion", "input1", "input2"), TABLE_IV)
def test_dmf_specs_declare_their_inputs(name: str, fusion: str, input1: str, input2: str) -> None:
    spec = model_zoo.get_model_spec(name)
    assert (spec.family, spec.fusion, spec.input1, spec.input2) == ("dmf", fusion, input1, input2)
    # Single-input rows feed the same tensor twice: the dict carries it once.
    assert spec.inputs == ((input1,) if input1 == input2 else (input1, input2))
    assert spec.kwargs["backbone"] == "resnet50"
    assert spec.kwargs["output_stride"] == 8
    assert tuple(spec.kwargs["kernel_sizes"]) == (1, 3, 5, 7)
    assert "overall" in spec.paper


@pytest.mark.parametrize("name", ["dmf_cross_rgb_dd_catf2", "dmf_mixed_rgb_rgdd_catf2"])
def test_catf2_diagnostics_are_their_rows_plus_the_flag(name: str) -> None:
    spec, row = model_zoo.get_model_spec(name), model_zoo.get_model_spec(name[: -len("_catf2")])
    assert (spec.fusion, spec.inputs, spec.input1, spec.input2) == (
        row.fusion,
        row.inputs,
        row.input1,
        row.input2,
    )
    assert dict(spec.kwargs) == {**row.kwargs, "concat_f2": True}
    assert spec.tiny_kwargs == row.tiny_kwargs
    assert spec.paper == {}  # not a configuration the paper reports
    assert "diagnostic" in spec.description


def test_offnet_spec() -> None:
    spec = model_zoo.get_model_spec("offnet_rgb_dd")
    assert spec.inputs == ("rgb", "dense_depth", "intrinsics")
    assert spec.paper["overall"] == {"accuracy": 95.70, "iou": 84.70, "f1": 91.70, "fps": 15.65}


def test_paper_figures_of_the_best_configuration() -> None:
    paper = model_zoo.get_model_spec("dmf_mixed_rgb_rgdd").paper
    assert paper["overall"] == {"accuracy": 95.85, "iou": 89.16, "f1": 94.27, "fps": 25.58}
    assert paper["high"]["iou"] == 82.01


@pytest.mark.parametrize("name", model_zoo.list_models())
def test_model_knows_its_inputs(name: str, tiny_model) -> None:
    model = tiny_model(name)
    assert model.required_inputs == model_zoo.get_model_spec(name).inputs
    assert model.model_name == name


def test_unknown_model_and_bad_kwargs_are_model_errors() -> None:
    with pytest.raises(ModelError, match="unknown model 'nope'"):
        model_zoo.create_model("nope")
    with pytest.raises(ModelError, match="bad arguments"):
        model_zoo.create_model("dmf_none_rgb_rgb", no_such_argument=1)
    with pytest.raises(ModelError, match="timm backbone 'no_such_net'"):
        model_zoo.create_model("dmf_none_rgb_rgb", backbone="no_such_net")
    with pytest.raises(ModelError, match="no ImageNet weights"):
        model_zoo.create_model("offnet_rgb_dd", backbone_pretrained=True)


def test_spec_rejects_inputs_outside_the_vocabulary() -> None:
    with pytest.raises(ModelError, match="unknown inputs"):
        model_zoo.ModelSpec(name="x", family="dmf", fusion="none", inputs=("thermal",))


def test_vocabulary() -> None:
    assert set(model_zoo.INPUTS) == {
        "rgb",
        "sparse_depth",
        "dense_depth",
        "rgd_s",
        "rgd_d",
        "intrinsics",
    }
    channels = {k: v.channels for k, v in model_zoo.INPUTS.items()}
    assert channels == {
        "rgb": 3,
        "sparse_depth": 1,
        "dense_depth": 1,
        "rgd_s": 3,
        "rgd_d": 3,
        "intrinsics": 0,
    }


def test_rgb_normalisation_uint8_and_float_agree() -> None:
    pixel = torch.tensor([255, 0, 51], dtype=torch.uint8).view(1, 3, 1, 1)
    out = normalize_input("rgb", pixel)
    expected = [(1.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0], -IMAGENET_MEAN[1] / IMAGENET_STD[1]]
    expected.append((0.2 - IMAGENET_MEAN[2]) / IMAGENET_STD[2])
    torch.testing.assert_close(out.flatten(), torch.tensor(expected))
    torch.testing.assert_close(normalize_input("rgb", pixel.float() / 255), out)


def test_depth_normalisation() -> None:
    depth = torch.tensor([0.0, 25.0, 50.0, 150.0, float("nan"), -3.0]).view(1, 1, 1, 6)
    out = normalize_input("dense_depth", depth)
    torch.testing.assert_close(out.flatten(), torch.tensor([0.0, 0.25, 0.5, 1.0, 0.0, 0.0]))
    out = normalize_input("sparse_depth", depth, max_depth_m=50.0)
    torch.testing.assert_close(out.flatten(), torch.tensor([0.0, 0.5, 1.0, 1.0, 0.0, 0.0]))
    with pytest.raises(ModelError, match="metres"):
        normalize_input("dense_depth", (depth.nan_to_num() * 256).to(torch.int32))


def test_rgd_normalisation_scales_only_depth() -> None:
    rgd = torch.tensor([0.2, 0.5, 40.0]).view(1, 3, 1, 1)
    out = normalize_input("rgd_d", rgd)
    torch.testing.assert_close(out.flatten(), torch.tensor([0.2, 0.5, 0.4]))


def test_validate_inputs_names_what_is_wrong() -> None:
    good = {"rgb": torch.zeros(2, 3, 8, 8), "dense_depth": torch.zeros(2, 1, 8, 8)}
    assert validate_inputs(good, ("rgb", "dense_depth")) == (8, 8)
    with pytest.raises(ModelError, match=r"missing model inputs \['rgd_d'\]"):
        validate_inputs(good, ("rgb", "rgd_d"))
    with pytest.raises(ModelError, match="expected \\(B, 1, H, W\\)"):
        validate_inputs({"dense_depth": torch.zeros(2, 3, 8, 8)}, ("dense_depth",))
    with pytest.raises(ModelError, match="is 8x9"):
        validate_inputs({**good, "dense_depth": torch.zeros(2, 1, 8, 9)}, ("rgb", "dense_depth"))
    with pytest.raises(ModelError, match="batch size 1"):
        validate_inputs({**good, "dense_depth": torch.zeros(1, 1, 8, 8)}, ("rgb", "dense_depth"))
    with pytest.raises(ModelError, match=r"\(B, 3, 3\)"):
        validate_inputs({**good, "intrinsics": torch.eye(3)}, ("rgb", "intrinsics"))


def test_model_forward_refuses_missing_inputs(tiny_model) -> None:
    model = tiny_model("dmf_mixed_rgb_rgdd")
    with pytest.raises(ModelError, match="rgd_d"):
        model({"rgb": torch.zeros(1, 3, 32, 32, dtype=torch.uint8)})


def test_importing_model_zoo_does_not_import_timm() -> None:
    root = Path(__file__).resolve().parents[2]
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import model_zoo; "
        "assert 'timm' not in sys.modules, 'timm imported'; print(len(model_zoo.list_models()))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code, str(root)], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "12"
