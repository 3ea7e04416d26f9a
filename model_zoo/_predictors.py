"""The model behind ``tomd predict``: a torch module, or an ONNX graph run by ONNX Runtime.

Split from :mod:`model_zoo.predict` (which builds them, :func:`~model_zoo.predict.load_predictor`,
and re-exports :class:`Predictor`).
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor

from tomd_datasets.errors import ConfigError

from ._inputs import INPUTS
from .errors import ModelError
from .export import export_onnx

__all__ = [
    "ExportingPredictor",
    "OnnxPredictor",
    "Predictor",
    "RuntimeOptions",
    "TorchPredictor",
    "device_for",
    "weights_folder",
]


GraphOptimization = Literal["disabled", "basic", "extended", "all"]
GRAPH_OPTIMIZATIONS: Final = ("disabled", "basic", "extended", "all")


@dataclass(frozen=True)
class RuntimeOptions:
    """The model's own cost knobs (``None``: the runtime's default).

    Attributes:
        threads: intra-op threads: ``torch.set_num_threads`` (process-wide) for torch,
            ``intra_op_num_threads`` for ONNX Runtime.
        spin: ONNX Runtime's intra-op threads spin-wait between ops (its default); off
            leaves the core to the other stages while the model waits.
        graph_optimization: ONNX Runtime's graph optimisation level.
        channels_last: torch: the model and its image inputs in channels-last memory.
        compile: torch: ``torch.compile`` the model (compiled on the first frame).
    """

    threads: int | None = None
    spin: bool | None = None
    graph_optimization: GraphOptimization = "all"
    channels_last: bool = False
    compile: bool = False

    def validated(self) -> RuntimeOptions:
        """Self, checked.

        Raises:
            ConfigError: naming the option.
        """
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"--threads must be at least 1, got {self.threads}")
        if self.graph_optimization not in GRAPH_OPTIMIZATIONS:
            raise ConfigError(
                f"graph optimisation must be one of {', '.join(GRAPH_OPTIMIZATIONS)}, "
                f"got {self.graph_optimization!r}"
            )
        return self

    def session_options(self) -> Any:
        """ONNX Runtime's ``SessionOptions`` for these settings."""
        import onnxruntime as ort  # heavy: onnxruntime, only for --backend onnx

        so = ort.SessionOptions()
        level = ort.GraphOptimizationLevel
        so.graph_optimization_level = {
            "disabled": level.ORT_DISABLE_ALL,
            "basic": level.ORT_ENABLE_BASIC,
            "extended": level.ORT_ENABLE_EXTENDED,
            "all": level.ORT_ENABLE_ALL,
        }[self.graph_optimization]
        if self.threads is not None:
            so.intra_op_num_threads = self.threads
        if self.spin is not None:
            so.add_session_config_entry("session.intra_op.allow_spinning", str(int(self.spin)))
        return so


class Predictor(ABC):
    """A model behind one call: raw inputs ``(1, C, H, W)`` → logits ``(1, 2, h, w)`` on the CPU.

    Attributes:
        inputs: the raw inputs it reads, in order.
        size: ``(width, height)`` it reads, or ``None`` (any; the images' size).
        description: what :class:`PredictReport` records about it.
    """

    inputs: tuple[str, ...]
    size: tuple[int, int] | None
    description: dict[str, Any]

    @abstractmethod
    def __call__(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """Logits ``(1, 2, h, w)`` on the CPU for one frame's raw inputs."""


class TorchPredictor(Predictor):
    def __init__(
        self,
        model: Any,
        device: torch.device,
        size: tuple[int, int] | None,
        options: RuntimeOptions | None = None,
    ) -> None:
        opts = options or RuntimeOptions()
        if opts.threads is not None:
            torch.set_num_threads(opts.threads)
        self.memory_format = torch.channels_last if opts.channels_last else torch.contiguous_format
        self.model = model.to(device, memory_format=self.memory_format).eval()
        self.device = device
        self.inputs = tuple(model.required_inputs)
        self.size = size
        self._forward: Any = torch.compile(self.model) if opts.compile else self.model

    def _tensor(self, x: Tensor) -> Tensor:
        x = x.to(self.device)
        return x.contiguous(memory_format=self.memory_format) if x.dim() == 4 else x

    def __call__(self, inputs: Mapping[str, Tensor]) -> Tensor:
        with torch.inference_mode():
            logits: Tensor = self._forward({k: self._tensor(inputs[k]) for k in self.inputs})
            return logits.float().cpu()


class OnnxPredictor(Predictor):
    def __init__(
        self, path: Path, device: torch.device, options: RuntimeOptions | None = None
    ) -> None:
        import onnxruntime as ort  # heavy: onnxruntime, only for --backend onnx

        providers = ["CPUExecutionProvider"]
        if device.type == "cuda" and "CUDAExecutionProvider" in ort.get_available_providers():
            providers.insert(0, "CUDAExecutionProvider")
        so = (options or RuntimeOptions()).session_options()
        try:
            self.session = ort.InferenceSession(str(path), so, providers=providers)
        except Exception as err:  # onnxruntime raises its own untyped errors
            raise ModelError(f"{path}: not an ONNX model ONNX Runtime can load ({err})") from err
        meta = self.session.get_inputs()
        names = tuple(i.name for i in meta)
        unknown = [n for n in names if n not in INPUTS]
        if unknown:
            raise ModelError(
                f"{path}: inputs {unknown} are not model inputs ({', '.join(INPUTS)}); "
                "was it written by model_zoo.export.export_onnx?"
            )
        self.inputs = names
        self.providers = self.session.get_providers()
        self._float_rgb = any(i.name == "rgb" and i.type != "tensor(uint8)" for i in meta)
        sizes = {
            (int(i.shape[3]), int(i.shape[2]))
            for i in meta
            if INPUTS[i.name].channels and all(isinstance(d, int) for d in i.shape)
        }
        if len(sizes) > 1:
            raise ModelError(f"{path}: its image inputs disagree in size: {sorted(sizes)}")
        self.size = next(iter(sizes)) if sizes else None

    def __call__(self, inputs: Mapping[str, Tensor]) -> Tensor:
        feed: dict[str, npt.NDArray[Any]] = {}
        for k in self.inputs:
            x = inputs[k]
            if k == "rgb" and self._float_rgb and x.dtype == torch.uint8:
                x = x.float() / 255.0
            feed[k] = x.numpy()
        (logits,) = self.session.run(["logits"], feed)
        return torch.from_numpy(np.asarray(logits, np.float32))


class ExportingPredictor(Predictor):
    """A torch model run by ONNX Runtime: exported on the first call, at that call's shapes."""

    def __init__(
        self, model: Any, path: Path, device: torch.device, options: RuntimeOptions | None = None
    ) -> None:
        self.model = model
        self.path = path
        self.device = device
        self.options = options
        self.inputs = tuple(model.required_inputs)
        self.size = None
        self._session: OnnxPredictor | None = None

    def __call__(self, inputs: Mapping[str, Tensor]) -> Tensor:
        if self._session is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            export_onnx(self.model, {k: inputs[k] for k in self.inputs}, self.path)
            self._session = OnnxPredictor(self.path, self.device, self.options)
            self.description["providers"] = self._session.providers
        return self._session(inputs)


def device_for(device: str | None) -> torch.device:
    try:
        dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    except RuntimeError as err:
        raise ConfigError(f"--device {device!r}: {err}") from err
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {device}: CUDA is not available here")
    return dev


def _train_size(folder: Path) -> tuple[int, int] | None:
    """The size a ``tomd train`` run trained at (its ``train_log.json``), if recorded."""
    log = folder / "train_log.json"
    if not log.is_file():
        return None
    try:
        size = json.loads(log.read_text(encoding="utf-8")).get("config", {}).get("size")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as err:
        raise ModelError(f"{log}: not a readable training log ({err})") from err
    return None if size is None else (int(size[0]), int(size[1]))


def weights_folder(weights: str) -> tuple[str, tuple[int, int] | None]:
    """(what ``from_pretrained`` loads, the training size) for a run folder, model folder or id."""
    p = Path(weights)
    if p.is_dir() and (p / "model" / "config.json").is_file():  # tomd train's OUT
        return str(p / "model"), _train_size(p)
    if p.is_dir():
        return str(p), _train_size(p) or _train_size(p.parent)
    return weights, None  # a Hub id (from_pretrained names a bad one)
