"""Export of zoo models to ONNX.

Models take a dict of tensors; ONNX wants positional inputs, so
:func:`export_onnx` wraps the model in a module whose positional arguments
are the model's ``required_inputs`` in order and names the graph inputs after
them (output: ``logits``).

The graph is specialised to the example's batch size and image size: the
DCM's per-sample filters run as one grouped convolution with groups = B·c',
and ONNX's ``Conv`` takes ``group`` as a constant attribute, so B cannot stay
symbolic. Export once per deployment batch size (usually 1). Normalisation is
part of the graph, so the ONNX model takes the same raw tensors as PyTorch
(uint8 or float rgb: the example's dtype is the one baked in).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import Tensor, nn

from .errors import ModelError
from .hub import HubModel

__all__ = ["PositionalInputs", "export_onnx"]


class PositionalInputs(nn.Module):
    """``forward(*tensors)`` → ``model(dict(zip(keys, tensors)))``."""

    def __init__(self, model: HubModel) -> None:
        super().__init__()
        self.model = model
        self.keys = model.required_inputs

    def forward(self, *tensors: Tensor) -> Tensor:
        logits: Tensor = self.model(dict(zip(self.keys, tensors, strict=True)))
        return logits


def export_onnx(
    model: HubModel,
    example_inputs: Mapping[str, Tensor],
    path: str | Path,
    *,
    opset_version: int = 17,
) -> Path:
    """Write ``model`` as an ONNX file traced on ``example_inputs``.

    Uses the TorchScript-based exporter (``dynamo=False``): the torch.export
    path needs the ``onnxscript`` package, which this project does not
    require. The model is exported in eval mode and left in eval mode.

    Args:
        model: a zoo model.
        example_inputs: raw inputs with the batch and image size to bake in.
        path: output ``.onnx`` file.
        opset_version: ONNX opset.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ModelError: missing inputs, or the exporter failed.
    """
    missing = [k for k in model.required_inputs if k not in example_inputs]
    if missing:
        raise ModelError(f"example inputs lack {missing}")
    path = Path(path)
    # The exporter restores the wrapper's mode afterwards, recursively: a
    # wrapper left in train mode would switch the model back to training.
    wrapper = PositionalInputs(model).eval()
    args = tuple(example_inputs[k] for k in model.required_inputs)
    try:
        with warnings.catch_warnings():
            # The legacy exporter announces its own deprecation on every call,
            # and warns that shapes become constants, which is intended here.
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.filterwarnings("ignore", message="Converting a tensor to a Python")
            warnings.filterwarnings("ignore", message="torch.tensor results are registered")
            warnings.filterwarnings("ignore", message="Constant folding - Only steps=1")
            torch.onnx.export(
                wrapper,
                args,
                str(path),
                input_names=list(model.required_inputs),
                output_names=["logits"],
                opset_version=opset_version,
                dynamo=False,
            )
    except (RuntimeError, ValueError, TypeError, torch.onnx.errors.OnnxExporterError) as err:
        raise ModelError(f"ONNX export of {type(model).__name__} failed: {err}") from err
    finally:
        model.eval()
    return path
