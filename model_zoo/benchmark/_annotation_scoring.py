"""Scoring a predictions folder against an annotation folder, no converted repository needed.

``tomd evaluate SRC... --predictions PRED --annotations ANN``: the ground truth
is the annotation masks themselves (``tomd synth``'s ``annotations/``, or a
user's own: ``ANN/<sequence>/<stamp>.png``, found as ``tomd convert
--annotations`` finds them), each matched to its frame of the recording ``SRC``
as conversion matches them (by the frame's LiDAR or left-image stamp, within
1 ms; :mod:`tomd_datasets.frame_stamps` reads the stamps without decoding an
image or a cloud). The frame's lux from the recording gives its illumination
level (``unknown`` where no reading lies in tolerance). The prediction of a
frame is ``PRED/<sequence>/<timestamp_ns>.png`` (``tomd predict``'s ``masks/``),
at the annotation's size.

The metric, the result and its reader are those of a converted split
(:mod:`.evaluate`); the result's ``dataset`` names the annotation folder
(config ``annotations``, split ``all``, ``data_sha256`` over its files'
names and bytes). Predictions of frames without an annotation, and
annotations that match no frame of the recording (or name a sequence not
given), are counted and named in ``ignored``; an annotated frame without a
prediction is refused, naming how many and the first few.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import torch
from tqdm import tqdm

from tomd_datasets.dataset.plan import find_annotations
from tomd_datasets.errors import AnnotationError, LabelError
from tomd_datasets.frame_stamps import recording_stamps
from tomd_datasets.frames import match_annotations
from tomd_datasets.illumination import UNKNOWN_LEVEL
from tomd_datasets.labels import illumination_level, load_mask
from tomd_datasets.sources.base import SourceSpec, check_unique_names, discover_sources
from tomd_datasets.sources.topicmap import TopicMap

from ._errors import SubmissionError
from ._folders import Key, folder_submission, ignored, prediction_files, scored_files
from ._result import (
    DatasetIdentity,
    FrameJSON,
    IgnoredJSON,
    Result,
    build_result,
    confusion_json,
)
from .metrics import confusion

__all__ = ["ANNOTATIONS_CONFIG", "ANNOTATIONS_SPLIT", "evaluate_annotations"]

#: The ``dataset.config`` and ``dataset.split`` of a result scored on an annotation folder.
ANNOTATIONS_CONFIG: Final = "annotations"
ANNOTATIONS_SPLIT: Final = "all"
#: An annotation belongs to the frame whose LiDAR or left-image stamp is this near (convert's).
_TOLERANCE_NS: Final = 1_000_000


@dataclass(frozen=True)
class _Truth:
    """The annotated frames of the recording (mask file and lux each) and the leftovers."""

    frames: dict[Key, tuple[Path, float | None]]
    unmatched: list[str]


def _sequence_truth(spec: SourceSpec, root: Path, topic_map: TopicMap | None) -> _Truth:
    files, _ = find_annotations(spec, root)
    if not files:
        return _Truth({}, [])
    stamps = recording_stamps(spec, topic_map)
    pairs = [
        (f.timestamp_ns, f.timestamp_ns if f.left_ns is None else f.left_ns) for f in stamps.frames
    ]
    match = match_annotations(files, pairs, tolerance_ns=_TOLERANCE_NS)
    lux = {f.timestamp_ns: f.lux for f in stamps.frames}
    frames = {(spec.name, t): (p, lux[t]) for t, p in match.by_frame.items()}
    rest = sorted(f"{spec.name}/{p.name}" for p in (*match.unmatched, *match.unreadable))
    return _Truth(frames, rest)


def _truth(root: Path, specs: Sequence[SourceSpec], topic_map: TopicMap | None) -> _Truth:
    """Every annotated frame of the recordings, and the annotations left over (named)."""
    frames: dict[Key, tuple[Path, float | None]] = {}
    unmatched: list[str] = []
    for spec in specs:
        part = _sequence_truth(spec, root, topic_map)
        frames.update(part.frames)
        unmatched += part.unmatched
    names = {s.name for s in specs}
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in names):
        unmatched += sorted(f"{folder.name}/{f.name}" for f in folder.iterdir() if f.is_file())
    if not frames:
        raise SubmissionError(
            f"{root}: no annotation matches a frame of {', '.join(s.name for s in specs)} "
            "(annotations are ANN/<sequence>/<stamp>.png, the sequence named as its recording)"
        )
    return _Truth(frames, unmatched)


def _identity(root: Path, truth: Mapping[Key, tuple[Path, float | None]]) -> DatasetIdentity:
    """The annotation folder as a result's dataset: its version is its files' bytes."""
    digest = hashlib.sha256()
    for key in sorted(truth):
        path = truth[key][0]
        digest.update(
            f"{key[0]}/{path.name}\t{hashlib.sha256(path.read_bytes()).hexdigest()}\n".encode()
        )
    return DatasetIdentity(
        repository=str(root),
        format_version=None,
        config=ANNOTATIONS_CONFIG,
        split=ANNOTATIONS_SPLIT,
        groups=[ANNOTATIONS_SPLIT],
        data_sha256=digest.hexdigest(),
        num_examples=len(truth),
    )


def _level(lux: float | None) -> str:
    if lux is None:
        return UNKNOWN_LEVEL
    try:
        return illumination_level(lux)
    except LabelError:
        return UNKNOWN_LEVEL


def _score(
    key: Key, truth: Path, lux: float | None, prediction: Path
) -> tuple[FrameJSON, tuple[int, int]]:
    try:
        gt = load_mask(truth)
        h, w = gt.shape
        pred = load_mask(prediction, expected_size=(w, h))
    except AnnotationError as err:
        raise SubmissionError(f"rejected: {err}") from err
    c = confusion(torch.from_numpy(pred), torch.from_numpy(gt))
    frame = FrameJSON(
        sequence=key[0],
        timestamp_ns=key[1],
        lux=lux,
        illumination=_level(lux),
        confusion=confusion_json(c),
    )
    return frame, (w, h)


def evaluate_annotations(
    pred_dir: str | Path,
    annotations: str | Path,
    sources: Sequence[str | Path],
    *,
    topic_map: TopicMap | None = None,
    name: str | None = None,
    progress: bool = True,
) -> Result:
    """Score a predictions folder against an annotation folder (see the module docstring).

    Args:
        pred_dir: ``PRED/<sequence>/<timestamp_ns>.png``.
        annotations: ``ANN/<sequence>/<stamp>.png`` (or flat, for one sequence).
        sources: the recordings (bags, released folders, folders of them) the
            annotations are of; their lux gives each frame's level.

    Raises:
        SubmissionError: a folder is missing; no annotation matches a frame; annotated
            frames without a prediction; a mask that does not decode or whose size
            differs from its annotation's.
        SourceError: a recording cannot be read.
    """
    root, ann_root = Path(pred_dir), Path(annotations)
    found = prediction_files(root)
    if not ann_root.is_dir():
        raise SubmissionError(f"{ann_root}: no such annotation folder")
    specs = discover_sources(sources, topic_map)
    check_unique_names(specs)
    truth = _truth(ann_root, specs, topic_map)
    files, extra = scored_files(root, found, truth.frames, f"the annotated frames of {ann_root}")
    per_frame: list[FrameJSON] = []
    resolution = (0, 0)
    for key in tqdm(
        sorted(truth.frames), desc="evaluate", unit="frame", disable=not progress or None
    ):
        frame, resolution = _score(key, *truth.frames[key], files[key])
        per_frame.append(frame)
    submission = folder_submission(name or root.name, root)
    result = build_result(
        _identity(ann_root, truth.frames), submission, per_frame, resolution, None
    )
    left: list[IgnoredJSON] = [
        *ignored("predictions", extra, f"frames without an annotation in {ann_root}"),
        *ignored("annotations", truth.unmatched, "no frame of the recordings given"),
    ]
    if left:
        result["ignored"] = left
    return result
