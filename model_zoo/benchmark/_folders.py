"""Folders of predicted masks: their files by sequence and stamp, what is scored, what is not.

A predictions folder holds ``DIR/<sequence>/<timestamp_ns>.png`` (``tomd predict``'s
``masks/``, ``tomd evaluate --save-predictions``); ``DIR/predictions.json`` is
its manifest, not a mask. Scoring takes the files of the frames it scores and
leaves the rest: extra predictions give no one an advantage, so they are
counted and named in the result (:class:`~._result.IgnoredJSON`); a frame to
score that has no prediction is refused, naming how many and the first few.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Final

from ._errors import SubmissionError
from ._result import IgnoredJSON, SubmissionJSON

__all__ = [
    "PREDICTIONS_MANIFEST",
    "Key",
    "examples",
    "folder_submission",
    "ignored",
    "prediction_files",
    "scored_files",
]

PREDICTIONS_MANIFEST: Final = "predictions.json"
#: A frame: its sequence and its stamp (ns).
Key = tuple[str, int]


def examples(items: Sequence[str], n: int = 3) -> str:
    """The first ``n`` of ``items`` and how many more."""
    shown = ", ".join(items[:n])
    return shown + (f" and {len(items) - n} more" if len(items) > n else "")


def _name(key: Key) -> str:
    return f"{key[0]}/{key[1]}"


def prediction_files(root: Path) -> dict[Key, Path]:
    """Every mask file of a predictions folder, by (sequence, stamp).

    Raises:
        SubmissionError: no such folder, or files not named ``<sequence>/<timestamp_ns>.png``.
    """
    if not root.is_dir():
        raise SubmissionError(f"{root}: no such predictions folder")
    found: dict[Key, Path] = {}
    strays: list[str] = []
    for f in sorted(root.rglob("*")):
        if not f.is_file() or f.name == PREDICTIONS_MANIFEST:
            continue
        rel = f.relative_to(root)
        try:
            found[(rel.parent.as_posix(), int(f.stem))] = f
        except ValueError:
            strays.append(rel.as_posix())
    if strays:
        raise SubmissionError(
            f"{root}: files not named <sequence>/<timestamp_ns>.png: {examples(strays)}"
        )
    return found


def scored_files(
    root: Path, found: Mapping[Key, Path], wanted: Collection[Key], what: str
) -> tuple[dict[Key, Path], list[str]]:
    """The prediction of every frame of ``wanted`` (``what`` names them in errors) and the
    names of the predictions left over, sorted.

    Raises:
        SubmissionError: frames of ``wanted`` without a prediction (how many, the first
            few; with a hint when the folder's predictions are all for other frames).
    """
    missing = sorted(_name(k) for k in wanted if k not in found)
    extra = sorted(_name(k) for k in found if k not in wanted)
    if missing:
        hint = ""
        if len(missing) == len(wanted) and extra:
            hint = f"; its {len(extra)} predictions are all for other frames (wrong split?)"
        raise SubmissionError(
            f"{root}: missing predictions for {len(missing)} of {len(wanted)} frames of "
            f"{what}: {examples(missing)}{hint}"
        )
    return {k: found[k] for k in wanted}, extra


def ignored(what: str, names: Sequence[str], reason: str) -> list[IgnoredJSON]:
    """The result's ``ignored`` entry for ``names`` (none when there are none)."""
    if not names:
        return []
    return [IgnoredJSON(what=what, count=len(names), names=list(names), reason=reason)]


def folder_submission(name: str, root: Path) -> SubmissionJSON:
    """The ``submission`` of a result scored from a folder of masks: no model is known."""
    return SubmissionJSON(
        kind="predictions",
        name=name,
        weights=None,
        inputs=None,
        input_size=None,
        parameters=None,
        fusion=None,
        input1=None,
        input2=None,
        path=str(root),
    )
