"""ONNX export: the graph runs in onnxruntime and matches PyTorch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from model_zoo.errors import ModelError
from model_zoo.export import export_onnx


@pytest.mark.parametrize(
    ("name", "batch"),
    [
        ("dmf_mixed_rgb_rgdd", 1),
        ("dmf_mixed_rgb_rgdd", 2),
        ("dmf_none_ds_ds", 2),
        ("offnet_rgb_dd", 1),
    ],
)
def test_onnx_matches_pytorch(
    name: str, batch: int, tiny_model, make_inputs, tmp_path: Path
) -> None:
    model = tiny_model(name).train()
    inputs = make_inputs(model.required_inputs, batch=batch)
    path = export_onnx(model, inputs, tmp_path / f"{name}.onnx")
    assert not model.training  # exported, and left, in eval mode
    onnx.checker.check_model(str(path))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == list(model.required_inputs)
    (got,) = session.run(["logits"], {k: v.numpy() for k, v in inputs.items()})
    with torch.no_grad():
        expected = model(inputs).numpy()
    assert got.shape == expected.shape == (batch, 2, 64, 72)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-5)


def test_dmf_graph_bakes_in_the_grouped_conv(tiny_model, make_inputs, tmp_path: Path) -> None:
    model = tiny_model("dmf_mixed_rgb_rgdd")
    path = export_onnx(model, make_inputs(model.required_inputs, batch=2), tmp_path / "m.onnx")
    graph = onnx.load(str(path)).graph
    groups = [
        attr.i
        for node in graph.node
        if node.op_type == "Conv"
        for attr in node.attribute
        if attr.name == "group"
    ]
    # one grouped conv per DCM with groups = B · c' = 2 · 16
    assert groups.count(2 * model.reduced_channels) == len(model.kernel_sizes)


def test_export_needs_every_input(tiny_model, make_inputs, tmp_path: Path) -> None:
    model = tiny_model("dmf_cross_rgb_dd")
    with pytest.raises(ModelError, match="dense_depth"):
        export_onnx(model, make_inputs(("rgb",)), tmp_path / "m.onnx")
