"""Scoring a model or a folder of predicted masks on a split (``tomd evaluate``).

Both paths produce the same versioned result (:class:`~._result.Result`, see
:data:`RESULT_VERSION`) from the metric of
:mod:`model_zoo.benchmark.metrics`: one confusion matrix over all pixels at the
stored resolution, overall and per illumination level, plus frames/s for models.

The result's format (its typed shape, reader and writer) is
:mod:`model_zoo.benchmark._result`; this module scores.

Predictions folder: ``DIR/<sequence>/<timestamp_ns>.png``, one for every frame of
the split and any number for other frames (counted and named, not scored; see
:mod:`._folders`), single-channel 0/1 or 0/255 or the palette, at the stored mask
size; ``DIR/predictions.json`` (written by ``--save-predictions``) names the
split and dataset version and is checked when present. Against an annotation
folder instead of a converted split: :mod:`._annotation_scoring`.
"""

from __future__ import annotations

import json
import math
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

import model_zoo
from tomd_datasets.dataset import load
from tomd_datasets.errors import AnnotationError
from tomd_datasets.labels import load_mask

from ._errors import BenchmarkError, SubmissionError
from ._folders import (
    PREDICTIONS_MANIFEST,
    examples,
    folder_submission,
    ignored,
    prediction_files,
    scored_files,
)
from ._result import (
    LEVELS,
    RESULT_FORMAT,
    RESULT_VERSION,
    DatasetIdentity,
    FrameJSON,
    Result,
    SpeedJSON,
    SubmissionJSON,
    build_result,
    confusion_json,
    dataset_identity,
    read_result,
    write_result,
)
from .metrics import Confusion, confusion, logits_to_classes

__all__ = [
    "LEVELS",
    "PREDICTIONS_MANIFEST",
    "RESULT_FORMAT",
    "RESULT_VERSION",
    "dataset_identity",
    "evaluate_model",
    "evaluate_predictions",
    "format_result",
    "load_model",
    "read_result",
    "write_result",
]

_FPS_DEFINITION: Final = (
    "frames / seconds spent in preprocessing + forward + upsampling + argmax on the device, "
    "batches after the first (warm-up) timed, data loading and decoding excluded"
)


# -- the split ---------------------------------------------------------------------------


def _level_name(index: int) -> str:
    return LEVELS[index] if 0 <= index < 3 else "unknown"


class _EvalFrames(torch.utils.data.Dataset[dict[str, Any]]):
    """Model inputs at the model's size, mask and keys at the stored size."""

    def __init__(self, native: Any, model_view: Any | None, keys: Sequence[str]) -> None:
        self.native = native
        self.model_view = model_view
        self.keys = tuple(keys)

    def __len__(self) -> int:
        return len(self.native)

    def __getitem__(self, index: int) -> dict[str, Any]:
        row = self.native[index]
        out: dict[str, Any] = {
            "mask": row["mask"],
            "sequence": str(row["sequence"]),
            "timestamp_ns": int(row["timestamp_ns"]),
            "lux": float(row["lux"]),
            "illumination": int(row["illumination"]),
        }
        if self.model_view is not None:
            inputs = self.model_view[index]
            if inputs["timestamp_ns"] != out["timestamp_ns"]:  # pragma: no cover - same table
                raise BenchmarkError("frame order differs between two views of one split")
            out.update({k: inputs[k] for k in self.keys})
        return out


def _collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        same = isinstance(values[0], Tensor) and all(v.shape == values[0].shape for v in values)
        out[key] = torch.stack(values) if same else values
    return out


def _open(
    data: str | Path,
    config: str,
    split: str,
    keys: Sequence[str],
    input_size: tuple[int, int] | None,
    limit: int | None,
    *,
    cache_resized: bool = False,
    spread: bool = False,
) -> _EvalFrames:
    """The split's frames; ``cache_resized``: model inputs from the copy stored at ``input_size``
    (as ``tomd train`` reads them; the tensors are the same). ``limit`` keeps the first
    frames, or with ``spread`` that many spread evenly over the split (a split's rows
    are ordered by sequence and time: its first frames are one sequence's)."""
    native = load(data, config, split=split, modalities=())
    view = None
    if keys:
        copy = cache_resized and input_size is not None
        view = load(
            data, config, split=split, size=input_size, modalities=tuple(keys), cache_resized=copy
        )
    if limit is not None:
        rows = _limited_rows(len(native), limit, spread)
        native = native.select(rows)
        if view is not None:
            view = view.select(rows)
    if len(native) == 0:
        raise SubmissionError(f"{data}: split {split!r} of {config!r} has no frames")
    return _EvalFrames(native, view, keys)


def _limited_rows(total: int, limit: int, spread: bool) -> list[int]:
    """Rows ``limit`` keeps of ``total``: the first, or evenly spaced from the first."""
    if limit >= total:
        return list(range(total))
    if not spread:
        return list(range(limit))
    return [(i * total) // limit for i in range(limit)]


# -- models -------------------------------------------------------------------------------


def load_model(name: str | None, weights: str | None, **kwargs: Any) -> Any:
    """A model to evaluate: registry ``name`` and/or ``weights`` (folder or Hub id).

    ``weights`` alone dispatches on its ``config.json``; ``name`` alone builds an
    untrained model (a baseline); both check that the weights are for ``name``.

    Raises:
        BenchmarkError: neither given. ModelError: unknown name, bad weights.
    """

    if weights is None and name is None:
        raise BenchmarkError("give a model name, weights, or both")
    if weights is None:
        assert name is not None
        return model_zoo.create_model(name, **kwargs).eval()
    if name is None:
        return model_zoo.from_pretrained(weights, **kwargs).eval()
    return model_zoo.create_model(name, pretrained=weights, **kwargs).eval()


def _submission_of_model(
    model: Any, weights: str | None, input_size: tuple[int, int] | None
) -> SubmissionJSON:
    name = getattr(model, "model_name", None) or type(model).__name__
    entry = SubmissionJSON(
        kind="model",
        name=name,
        weights=weights,
        inputs=list(model.required_inputs),
        input_size=None if input_size is None else list(input_size),
        parameters=int(sum(p.numel() for p in model.parameters())),
        fusion=None,
        input1=None,
        input2=None,
    )
    if name in model_zoo.list_models():
        spec = model_zoo.get_model_spec(name)
        entry["fusion"], entry["input1"], entry["input2"] = spec.fusion, spec.input1, spec.input2
        if spec.family == "offnet":
            entry["input1"], entry["input2"] = "rgb", "dense_depth"
    return entry


@dataclass
class _Scoring:
    """Frames scored so far, and the device time of the batches after the first."""

    per_frame: list[FrameJSON] = field(default_factory=list)
    resolution: tuple[int, int] | None = None
    timed_frames: int = 0
    timed_s: float = 0.0
    batches: int = 0
    last_s: float = 0.0

    def timed(self, frames: int, seconds: float) -> None:
        if self.batches > 0:  # the first batch warms up
            self.timed_frames += frames
            self.timed_s += seconds
        self.batches += 1
        self.last_s = seconds

    def speed(self, batch_size: int, dev: torch.device) -> SpeedJSON:
        frames, seconds = self.timed_frames, self.timed_s
        if frames == 0:  # one batch only: time it, warm-up included
            frames, seconds = len(self.per_frame), max(self.last_s, 1e-9)
        return SpeedJSON(
            fps=frames / seconds,
            frames_timed=frames,
            seconds=seconds,
            batch_size=batch_size,
            device=_device_name(dev),
            threads=torch.get_num_threads(),
            definition=_FPS_DEFINITION,
        )


def _predict(model: Any, inputs: dict[str, Tensor], masks: Any) -> list[Tensor]:
    """Class maps at each frame's stored mask size."""
    if isinstance(masks, Tensor):
        hw = (int(masks.shape[-2]), int(masks.shape[-1]))
        return list(logits_to_classes(model(inputs), hw))
    logits = model(inputs)  # frames of different stored sizes in one batch
    return [
        logits_to_classes(logits[i : i + 1], (int(m.shape[-2]), int(m.shape[-1])))[0]
        for i, m in enumerate(masks)
    ]


def _score_batch(
    model: Any,
    batch: dict[str, Any],
    keys: Sequence[str],
    dev: torch.device,
    state: _Scoring,
    pred_dir: Path | None,
) -> int:
    """Score one batch into ``state`` (timing the device part); returns its frames."""
    masks = batch["mask"]
    inputs = {k: batch[k].to(dev) for k in keys}
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    t0 = time.perf_counter()
    preds = _predict(model, inputs, masks)
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    state.timed(len(preds), time.perf_counter() - t0)
    for i, pred in enumerate(preds):
        gt = masks[i]
        pred_cpu = pred.cpu()
        state.resolution = (int(gt.shape[-1]), int(gt.shape[-2]))
        state.per_frame.append(_frame_record(batch, i, confusion(pred_cpu, gt)))
        if pred_dir is not None:
            _write_mask(pred_dir, batch["sequence"][i], batch["timestamp_ns"][i], pred_cpu)
    return len(preds)


def _write_manifest(pred_dir: Path, identity: DatasetIdentity, frames: int, name: str) -> None:
    manifest = {
        "format": "tomd-predictions",
        "config": identity["config"],
        "split": identity["split"],
        "data_sha256": identity["data_sha256"],
        "frames": frames,
        "name": name,
    }
    (pred_dir / PREDICTIONS_MANIFEST).write_text(json.dumps(manifest, indent=1), "utf-8")


def evaluate_model(
    model: Any,
    data: str | Path,
    *,
    split: str = "test",
    config: str = "annotated",
    input_size: tuple[int, int] | None = None,
    batch_size: int = 8,
    device: str | torch.device | None = None,
    num_workers: int = 0,
    limit: int | None = None,
    spread: bool = False,
    weights: str | None = None,
    save_predictions: str | Path | None = None,
    progress: bool = True,
) -> Result:
    """Score a model on a split (see :mod:`._result` for the result).

    Args:
        model: a zoo model (``forward(inputs) -> (B, 2, h, w)`` logits).
        data: converted repository (folder or Hub id).
        split, config: what to score on (default ``annotated`` / ``test``).
        input_size: ``(width, height)`` fed to the model (its training size);
            ``None``: the stored size. Scoring is at the stored size either way.
        batch_size: frames per forward pass (also for the speed measurement).
        device: default: CUDA if available, else CPU.
        num_workers: DataLoader workers for decoding.
        limit: score only the first N frames (smoke tests), or with ``spread`` N
            frames evenly spaced over the split.
        weights: where the weights came from, recorded in the result.
        save_predictions: also write the predicted masks as a predictions folder.
        progress: show a progress bar.

    Raises:
        SubmissionError: empty split, unknown config/split.
        ModelError: the model rejects the inputs.
    """
    if batch_size < 1:
        raise BenchmarkError(f"batch size must be at least 1, got {batch_size}")
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    identity = dataset_identity(data, config, split)
    keys = tuple(model.required_inputs)
    frames = _open(data, config, split, keys, input_size, limit, spread=spread)
    loader = torch.utils.data.DataLoader(
        frames, batch_size=batch_size, collate_fn=_collate, num_workers=num_workers
    )
    model = model.to(dev).eval()
    pred_dir = None if save_predictions is None else Path(save_predictions)
    if pred_dir is not None:
        pred_dir.mkdir(parents=True, exist_ok=True)
    state = _Scoring()
    with (
        tqdm(total=len(frames), desc="evaluate", unit="frame", disable=not progress or None) as bar,
        torch.inference_mode(),
    ):
        for batch in loader:
            bar.update(_score_batch(model, batch, keys, dev, state, pred_dir))
    assert state.resolution is not None
    submission = _submission_of_model(model, weights, input_size)
    speed = state.speed(batch_size, dev)
    result = build_result(identity, submission, state.per_frame, state.resolution, speed)
    if pred_dir is not None:
        _write_manifest(pred_dir, identity, len(state.per_frame), submission["name"])
    return result


def _device_name(dev: torch.device) -> str:
    if dev.type == "cuda":
        return f"cuda ({torch.cuda.get_device_name(dev)})"
    return f"cpu ({platform.processor() or platform.machine()})"


def _frame_record(batch: Mapping[str, Any], i: int, c: Confusion) -> FrameJSON:
    lux = float(batch["lux"][i])
    return FrameJSON(
        sequence=str(batch["sequence"][i]),
        timestamp_ns=int(batch["timestamp_ns"][i]),
        lux=None if math.isnan(lux) else lux,
        illumination=_level_name(int(batch["illumination"][i])),
        confusion=confusion_json(c),
    )


def _write_mask(root: Path, sequence: str, timestamp_ns: int, pred: Tensor) -> None:
    folder = root / sequence
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{timestamp_ns}.png"), (pred.numpy() > 0).astype(np.uint8))


# -- predictions folders ------------------------------------------------------------------


def _check_manifest(pred_dir: Path, identity: DatasetIdentity) -> str | None:
    path = pred_dir / PREDICTIONS_MANIFEST
    if not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise SubmissionError(f"{path}: unreadable manifest ({err})") from err
    for key in ("config", "split"):
        want = identity["config"] if key == "config" else identity["split"]
        if manifest.get(key) != want:
            raise SubmissionError(
                f"{pred_dir}: predictions are for {key} {manifest.get(key)!r}, "
                f"not {want!r} (wrong split)"
            )
    if manifest.get("data_sha256") not in (None, identity["data_sha256"]):
        raise SubmissionError(
            f"{pred_dir}: predictions were made on another version of the dataset "
            f"(data_sha256 {str(manifest.get('data_sha256'))[:12]}… vs "
            f"{identity['data_sha256'][:12]}…)"
        )
    name = manifest.get("name")
    return None if name is None else str(name)


def _score_files(
    frames: _EvalFrames, found: Mapping[tuple[str, int], Path], progress: bool
) -> tuple[list[FrameJSON], tuple[int, int]]:
    per_frame: list[FrameJSON] = []
    resolution: tuple[int, int] | None = None
    for i in tqdm(range(len(frames)), desc="evaluate", unit="frame", disable=not progress or None):
        row = frames[i]
        gt: Tensor = row["mask"]
        h, w = int(gt.shape[-2]), int(gt.shape[-1])
        path = found[(row["sequence"], row["timestamp_ns"])]
        try:
            pred = load_mask(path, expected_size=(w, h))
        except AnnotationError as err:
            raise SubmissionError(f"rejected: {err}") from err
        resolution = (w, h)
        c = confusion(torch.from_numpy(pred), gt)
        batch = {k: [row[k]] for k in ("sequence", "timestamp_ns", "lux", "illumination")}
        per_frame.append(_frame_record(batch, 0, c))
    assert resolution is not None
    return per_frame, resolution


def evaluate_predictions(
    pred_dir: str | Path,
    data: str | Path,
    *,
    split: str = "test",
    config: str = "annotated",
    name: str | None = None,
    progress: bool = True,
) -> Result:
    """Score a folder of predicted masks (layout in the module docstring) on a split.

    The folder may hold more than the split (``tomd predict`` on whole
    recordings): the split's frames are scored, the others counted and named in
    the result's ``ignored``. Everything is checked before anything is scored,
    and a bad submission is rejected as a whole, with the reason.

    Raises:
        SubmissionError: no such folder; a manifest for another split or dataset
            version; predictions missing for some frames of the split (how many, the
            first few); a mask of the wrong size or that does not decode as a mask.
    """
    root = Path(pred_dir)
    found = prediction_files(root)
    identity = dataset_identity(data, config, split)
    manifest_name = _check_manifest(root, identity)
    frames = _open(data, config, split, (), None, None)
    wanted = {
        (str(s), int(t))
        for s, t in zip(frames.native["sequence"], frames.native["timestamp_ns"], strict=True)
    }
    what = f"split {split!r} of {config!r}"
    files, extra = scored_files(root, found, wanted, what)
    per_frame, resolution = _score_files(frames, files, progress)
    submission = folder_submission(name or manifest_name or root.name, root)
    result = build_result(identity, submission, per_frame, resolution, None)
    if extra:
        result["ignored"] = ignored("predictions", extra, f"frames not in {what}")
    return result


def format_result(result: Result) -> str:
    """A few lines: per level frames, accuracy, precision, recall, IoU, F1 (per cent)."""
    ds = result["dataset"]
    lines = [
        f"{result['submission']['name']} on {ds['config']}/{ds['split']} "
        f"({ds['frames']} frames, metric {result['metric']['version']})",
        f"  {'level':8} {'frames':>6} {'acc':>7} {'prec':>7} {'recall':>7} {'IoU':>7} {'F1':>7}",
    ]
    entries = [*result["by_illumination"].items(), ("overall", result["overall"])]
    for level, e in entries:
        figures = (e["accuracy"], e["precision"], e["recall"], e["iou"], e["f1"])
        vals = ["      -" if v is None else f"{100 * v:7.2f}" for v in figures]
        lines.append(f"  {level:8} {e['frames']:6d} " + " ".join(vals))
    for entry in result.get("ignored", []):
        lines.append(
            f"  ignored {entry['count']} {entry['what']}: {entry['reason']} "
            f"({examples(entry['names'])})"
        )
    speed = result["speed"]
    if speed:
        lines.append(
            f"  {speed['fps']:.1f} frames/s on {speed['device']} (batch {speed['batch_size']})"
        )
    return "\n".join(lines)
