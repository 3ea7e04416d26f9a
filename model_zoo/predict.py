"""``tomd predict``: run a model on any recording, frame by frame.

A recording (anything ``tomd inspect`` reads: ROS1 bags, ROS2 folders, MCAP,
released folders) becomes frames through the same assembly as conversion (the
LiDAR clock, :func:`~tomd_datasets.frames.assemble_frames`). A recording without
a LiDAR (a camera, ``Image`` or ``CompressedImage``, and no ``PointCloud2``)
gives frames on the left camera's clock instead, for a model whose inputs need
no depth; a model that reads D_s, D_d or rgD is refused there, in one line that
names its inputs and what the recording holds (:mod:`model_zoo._predict_frames`).
``predict.json``'s accounting names each recording's clock. Each frame's model
inputs are computed on the fly by the training path's own code: D_s and D_d by
:func:`~tomd_datasets.dataset.builder.sparse_depth` /
:func:`~tomd_datasets.dataset.builder.dense_depth`, quantised as a converted
dataset stores them (:func:`~tomd_datasets.dataset.loading.as_stored_depth`),
then resized and stacked by :func:`~tomd_datasets.dataset.loading.model_tensors`,
which the training :class:`~tomd_datasets.dataset.loading.Decoder` also calls.
So a model sees exactly the numbers it would see on the converted frames.

Output folder ``OUT``::

    OUT/masks/<sequence>/<timestamp_ns>.png   the prediction at the left image's size, in the
                                              annotation palette (what `tomd evaluate
                                              --predictions OUT/masks` scores); named by the
                                              frame's LiDAR stamp, as the dataset's rows (on
                                              the camera clock, the left image's stamp)
    OUT/overlay/<sequence>.mp4                the left image with the predicted trail drawn over
                                              it (H.264 through PyAV), at the frames' own times
    OUT/predict.json                          :class:`PredictReport`: model, sources, per-stage
                                              latency (median, p95), frames/s, real-time factor

With ``recording`` (``--recording out.mcap`` or ``out.bag``), also a copy of the
source bag with each predicted frame's mask and overlay added beside its left
image (:mod:`model_zoo._recording`), to open in Foxglove or rviz.

Pipelined (the default; ``pipeline=False``, ``--no-pipeline``, runs them one
after another): while the model runs on one frame, the next frames are read and
their D_s, D_d and inputs made, and the outputs of the previous ones written
(:mod:`model_zoo._predict_pipeline`); frames come out in order and the masks are
the same bytes either way.

Streaming: a bounded number of frames is held at a time (one sequentially, at most
:data:`~model_zoo._predict_pipeline.DEPTH` ``* 2 + 3`` pipelined; the assembly buffers
a fixed time window), so memory does not grow with the recording. Every mask file is
written whole (to a temporary name, then renamed) and the video and the
recording are closed on the way out, also on Ctrl-C, so what was written stays
readable; the report then says ``"interrupted": true``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tqdm import tqdm

from tomd_datasets.dataset.builder import Completion
from tomd_datasets.errors import ConfigError, SourceError
from tomd_datasets.frames import FrameReport, assemble_frames
from tomd_datasets.sources.base import SourceSpec, discover_sources, open_source
from tomd_datasets.sources.records import Stream
from tomd_datasets.sources.topicmap import TopicMap

from ._predict_frames import (
    TOLERANCES,
    calibration_for,
    clock_for,
    span_ns,
)
from ._predict_outputs import (
    OVERLAY_ALPHA,
    OVERLAY_RGB,
    overlay_image,
)
from ._predict_pipeline import run_pipeline, run_sequential
from ._predict_report import (
    LIDAR_HZ,
    REPORT_FILE,
    REPORT_FORMAT,
    REPORT_VERSION,
    STAGES,
    PredictReport,
    SourceSummary,
    read_report,
)
from ._predict_stages import Outputs, PredictFrame, Work, prepared, written
from ._predictors import (
    ExportingPredictor,
    OnnxPredictor,
    Predictor,
    RuntimeOptions,
    TorchPredictor,
    device_for,
    weights_folder,
)
from ._recording import OverlayFormat, RecordingWriter, TeeSource, check_recording_path
from .benchmark.evaluate import load_model
from .benchmark.metrics import logits_to_classes
from .errors import ModelError

__all__ = [
    "LIDAR_HZ",
    "OVERLAY_ALPHA",
    "OVERLAY_RGB",
    "REPORT_FILE",
    "REPORT_FORMAT",
    "REPORT_VERSION",
    "STAGES",
    "PredictConfig",
    "PredictFrame",
    "PredictReport",
    "Predictor",
    "RuntimeOptions",
    "SourceSummary",
    "load_predictor",
    "overlay_image",
    "predict",
    "read_report",
]

Backend = Literal["torch", "onnx"]


# -- settings and records --------------------------------------------------------------------


@dataclass(frozen=True)
class PredictConfig:
    """What ``tomd predict`` does; every field is a CLI option.

    Attributes:
        sources: bags, MCAP files, ROS2 folders, released folders, or folders of them.
        weights: a ``tomd train`` run folder (``OUT`` or ``OUT/model``), a
            ``save_pretrained`` folder, a Hub id ``ORG/NAME``, or an ``.onnx`` file
            written by :func:`model_zoo.export.export_onnx`.
        out: the output folder (layout in the module docstring).
        model: registry name; with ``weights`` it is checked against them.
        backend: ``torch`` or ``onnx`` (ONNX Runtime; a torch model is exported to
            ``OUT/model.onnx`` first). An ``.onnx`` file implies ``onnx``.
        device: ``cpu``, ``cuda``, ``cuda:1``; default: CUDA if available.
        size: ``(width, height)`` the model reads; default: the size the run was
            trained at (``train_log.json``), an ONNX graph's own size, else the
            images' size.
        every: predict every Nth frame (of the frames in ``[start_s, end_s)``).
        start_s, end_s: seconds from the recording's first message; ``None``: open.
        topic_map: which topic is which stream (default: the shipped map).
        calibration: one calibration file for every source (``--calib``).
        scale_calibration: rescale K to the images' size (``--scale-calib``).
        completion: IP_Basic variant for D_d, as ``tomd convert --completion``.
        overlay: write ``overlay/<sequence>.mp4``.
        recording: write the source bag, with masks and overlays added, to this
            ``.mcap`` (ROS2) or ``.bag`` (ROS1) file; one bag source only.
        recording_overlay: the recorded overlay's compression, ``jpeg`` or ``png``.
        pipeline: run the stages side by side (:mod:`model_zoo._predict_pipeline`);
            ``False`` (``--no-pipeline``): one after another, in this thread.
        runtime: the model's own settings (``--threads``; the rest for benchmarks).
        progress: show a progress bar.
    """

    sources: tuple[str | Path, ...]
    weights: str
    out: Path
    model: str | None = None
    backend: Backend | None = None
    device: str | None = None
    size: tuple[int, int] | None = None
    every: int = 1
    start_s: float | None = None
    end_s: float | None = None
    topic_map: TopicMap | None = None
    calibration: Path | None = None
    scale_calibration: bool = False
    completion: Completion = "fast"
    overlay: bool = True
    recording: Path | None = None
    recording_overlay: OverlayFormat = "jpeg"
    pipeline: bool = True
    runtime: RuntimeOptions = dataclasses.field(default_factory=RuntimeOptions)
    progress: bool = True

    def model_runtime(self) -> RuntimeOptions:
        """The model's settings as run: pipelined, ONNX Runtime's intra-op threads do not
        spin unless ``runtime.spin`` says so (spinning, they take the core the reading
        stage needs: 1.18x fp32 and 1.34x int8 frames/s without it at 640x360 on 2 cores,
        masks identical; ``benchmarks/results/bench_predict_pipelined.json``)."""
        if self.pipeline and self.runtime.spin is None:
            return dataclasses.replace(self.runtime, spin=False)
        return self.runtime

    def validated(self) -> PredictConfig:
        """Self, after checking the options that do not need the files.

        Raises:
            ConfigError: naming the option.
        """
        if not self.sources:
            raise ConfigError("nothing to predict on: give one or more recordings")
        if self.every < 1:
            raise ConfigError(f"--every must be at least 1, got {self.every}")
        for name in ("start_s", "end_s"):
            value = getattr(self, name)
            if value is not None and (not math.isfinite(value) or value < 0):
                raise ConfigError(f"--{name[:-2]} must be seconds >= 0, got {value}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ConfigError(f"--end ({self.end_s} s) must be after --start ({self.start_s} s)")
        if self.size is not None and min(self.size) <= 0:
            raise ConfigError(f"--size must be positive, got {self.size}")
        if self.backend not in (None, "torch", "onnx"):
            raise ConfigError(f"--backend must be torch or onnx, got {self.backend!r}")
        if self.completion not in ("fast", "multiscale"):
            raise ConfigError(f"--completion must be fast or multiscale, got {self.completion!r}")
        self.runtime.validated()
        if self.recording is not None:
            check_recording_path(Path(self.recording))
            if self.recording_overlay not in ("jpeg", "png"):
                raise ConfigError(
                    f"--recording-overlay must be jpeg or png, got {self.recording_overlay!r}"
                )
        return self


# -- the model -------------------------------------------------------------------------------


def _onnx_predictor(cfg: PredictConfig, dev: torch.device) -> OnnxPredictor:
    """An ``.onnx`` file's predictor (``cfg.weights``), checked against ``cfg``.

    Raises:
        ConfigError: ``--backend torch``; a ``--size`` other than the graph's.
        ModelError: no such file, or one ONNX Runtime cannot use.
    """
    path = Path(cfg.weights)
    if cfg.backend == "torch":
        raise ConfigError(f"{path}: an ONNX file runs with --backend onnx, not torch")
    if not path.is_file():
        raise ModelError(f"{path}: no such ONNX file")
    onnx_pred = OnnxPredictor(path, dev, cfg.model_runtime())
    baked = onnx_pred.size
    if cfg.size is not None and baked is not None and baked != cfg.size:
        raise ConfigError(
            f"{path}: the graph reads {baked[0]}x{baked[1]}, "
            f"not --size {cfg.size[0]}x{cfg.size[1]} (export it at that size)"
        )
    onnx_pred.description = {
        "name": cfg.model,
        "weights": str(path),
        "backend": "onnx",
        "providers": onnx_pred.providers,
        "inputs": list(onnx_pred.inputs),
        "input_size": None if onnx_pred.size is None else list(onnx_pred.size),
    }
    return onnx_pred


def load_predictor(cfg: PredictConfig, out: Path) -> Predictor:
    """The model ``cfg`` asks for, ready to call.

    A torch model asked to run on ONNX Runtime is exported to ``out/model.onnx``
    on its first call (batch 1, at that frame's size).

    Raises:
        ModelError: weights that do not load (naming them), a ``--model`` that
            does not match them, an unusable ONNX file.
        ConfigError: ``--backend torch`` with an ``.onnx`` file; a ``--size``
            other than an ONNX graph's.
    """
    dev = device_for(cfg.device)
    if cfg.weights.lower().endswith(".onnx"):
        return _onnx_predictor(cfg, dev)
    source, trained = weights_folder(cfg.weights)
    model = load_model(cfg.model, source)
    size = cfg.size or trained
    name = getattr(model, "model_name", None) or type(model).__name__
    description: dict[str, Any] = {
        "name": name,
        "weights": cfg.weights,
        "inputs": list(model.required_inputs),
        "input_size": None if size is None else list(size),
    }
    pred: Predictor
    if cfg.backend == "onnx":
        pred = ExportingPredictor(model, out / "model.onnx", dev, cfg.model_runtime())
        description.update(backend="onnx", onnx=str(out / "model.onnx"))
    else:
        pred = TorchPredictor(model, dev, size, cfg.runtime)
        description.update(backend="torch", device=str(dev))
    pred.size = size
    pred.description = description
    return pred


# -- the loop --------------------------------------------------------------------------------


def _open_recording(
    stack: ExitStack, src: Any, cfg: PredictConfig, span: tuple[int | None, int | None]
) -> tuple[Any, RecordingWriter | None]:
    """``src``, or with ``--recording`` a tee of it into a new recording (closed by ``stack``)."""
    if cfg.recording is None:
        return src, None
    rec = stack.enter_context(
        RecordingWriter(
            Path(cfg.recording),
            src,
            overlay_format=cfg.recording_overlay,
            start_ns=span[0],
            stop_ns=span[1],
        )
    )
    return TeeSource(src, rec), rec


def _modelled(
    work: Work,
    pred: Predictor,
    sequence: str,
    on_frame: Callable[[PredictFrame], None] | None,
) -> Work:
    """The model stage: the forward pass, the mask at the left image's size, ``on_frame``."""
    if not work.predicted or work.inputs is None:
        return work
    frame, times = work.frame, work.times
    t0 = time.perf_counter()
    logits = pred(work.inputs)
    h, w = frame.left.shape[:2]
    work.mask = logits_to_classes(logits, (h, w))[0].numpy().astype(np.uint8)
    times["model"] = time.perf_counter() - t0
    if on_frame is not None:
        on_frame(
            PredictFrame(
                sequence, frame.timestamp_ns, frame.left_timestamp_ns, work.inputs, work.mask, times
            )
        )
    work.inputs = None  # not held while the frame waits to be written
    return work


def _run_stages(
    cfg: PredictConfig,
    works: Iterator[Work],
    pred: Predictor,
    outputs: Outputs,
    report: PredictReport,
    bar: Any,
    on_frame: Callable[[PredictFrame], None] | None,
) -> None:
    """The three stages, pipelined over threads or one after another (``cfg.pipeline``)."""

    def model(work: Work) -> Work:
        return _modelled(work, pred, outputs.sequence, on_frame)

    def write(work: Work) -> None:
        written(work, outputs, report, bar)

    stats = (
        run_pipeline(works, model, write) if cfg.pipeline else run_sequential(works, model, write)
    )
    held = report.settings.setdefault("peak_frames_in_flight", 0)
    report.settings["peak_frames_in_flight"] = max(held, stats.peak_in_flight)


def _predict_source(
    spec: SourceSpec,
    cfg: PredictConfig,
    pred: Predictor,
    report: PredictReport,
    bar: Any,
    on_frame: Callable[[PredictFrame], None] | None,
) -> None:
    calib, calib_from = calibration_for(spec, cfg.calibration, pred.inputs)
    summary = SourceSummary(spec.name, str(spec.paths[0]), calib_from)
    report.sources.append(summary)
    accounting = FrameReport(spec.name)
    outputs = Outputs(cfg, spec.name, summary)
    try:
        with ExitStack() as stack:
            src = stack.enter_context(
                open_source(spec, cfg.topic_map, streams=(Stream.LIDAR, Stream.LEFT))
            )
            clock = accounting.clock = clock_for(
                src, spec, pred.inputs, pred.description.get("name")
            )
            start_ns, stop_ns = span_ns(src, cfg.start_s, cfg.end_s)
            read, outputs.rec = _open_recording(stack, src, cfg, (start_ns, stop_ns))
            if outputs.rec is not None:
                summary.outputs["recording"] = str(cfg.recording)
            frames = assemble_frames(
                read,
                spec.name,
                TOLERANCES[clock],
                clock=clock,
                report=accounting,
                start_ns=start_ns,
                stop_ns=stop_ns,
            )
            works = prepared(frames, cfg, pred, (calib, calib_from), summary, spec.paths[0])
            _run_stages(cfg, works, pred, outputs, report, bar, on_frame)
    finally:
        if outputs.video is not None:
            outputs.video.close()
        summary.accounting = accounting.to_dict()
        if outputs.rec is not None:
            summary.recording = {"copied": outputs.rec.copied, "masks": outputs.rec.masks}


def _check_recordable(specs: Sequence[SourceSpec], path: Path) -> None:
    """Refuse ``--recording`` for anything but one bag (MCAP file, ROS2 folder).

    Raises:
        ConfigError: several sources, or a released folder (no messages to copy).
    """
    if len(specs) != 1:
        raise ConfigError(
            f"--recording {path} copies one recording: give one SRC, not {len(specs)}"
        )
    if specs[0].kind != "bag":
        raise ConfigError(
            f"--recording {path}: {specs[0].paths[0]} is a released folder, which holds no ROS "
            "messages to copy; give a bag, MCAP file or ROS2 bag folder"
        )


def predict(
    cfg: PredictConfig, *, on_frame: Callable[[PredictFrame], None] | None = None
) -> PredictReport:
    """Run ``cfg.weights`` on every frame of ``cfg.sources``; write ``cfg.out`` (see module).

    Args:
        cfg: what to do.
        on_frame: called with each frame's inputs and mask before its outputs are
            written (a hook for tests and tools; an exception there stops the run
            as Ctrl-C would, the frame unwritten).

    Returns:
        The report, also written to ``OUT/predict.json`` (on Ctrl-C too, marked
        ``interrupted``, before the interrupt propagates).

    Raises:
        SourceError, StreamError, CalibrationError: a recording that cannot be
            read (the same one-line errors as ``tomd convert``).
        ModelError: weights that do not load.
        ConfigError: bad options.
    """
    cfg = cfg.validated()
    specs = discover_sources(list(cfg.sources), cfg.topic_map)
    names: dict[str, SourceSpec] = {}
    for spec in specs:
        if spec.name in names:
            raise SourceError(
                f"two sources share the sequence name {spec.name!r} ({names[spec.name].paths[0]} "
                f"and {spec.paths[0]}); their masks would share masks/{spec.name}/"
            )
        names[spec.name] = spec
    if cfg.recording is not None:
        _check_recordable(specs, Path(cfg.recording))
    out = Path(cfg.out)
    predictor = load_predictor(cfg, out)
    settings = {
        "sources": [str(s) for s in cfg.sources],
        "every": cfg.every,
        "start_s": cfg.start_s,
        "end_s": cfg.end_s,
        "completion": cfg.completion,
        "size": None if predictor.size is None else list(predictor.size),
        "torch_threads": torch.get_num_threads(),
        "pipeline": cfg.pipeline,
        "runtime": dataclasses.asdict(cfg.model_runtime()),
    }
    report = PredictReport(model=predictor.description, settings=settings)
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(desc="predict", unit="frame", disable=not cfg.progress or None)
    started = time.perf_counter()
    try:
        for spec in specs:
            _predict_source(spec, cfg, predictor, report, bar, on_frame)
    except KeyboardInterrupt:
        report.interrupted = True
        raise
    finally:
        bar.close()
        report.seconds = time.perf_counter() - started
        report.write(out)
    return report
