"""The resized copy: a split stored again at the training size with ``Dataset.map``
(cached by ``datasets``' fingerprint), so that training need not decode full-size
frames every epoch (see :mod:`.loading`).
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy.typing as npt

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._decode import (
    _depth_u16,
    _mask_raw,
    decode_image,
    resize_colour,
    resize_nearest,
)
from tomd_datasets.errors import ConfigError
from tomd_datasets.rig import parse_calibration

if TYPE_CHECKING:
    import datasets

__all__ = ["RESIZE_VERSION", "resize_rows", "resized_copy", "stored_size"]


def _raw_images(ds: Any) -> Any:
    """Image columns as stored bytes: decoding happens in the Decoder (exact uint16 depth)."""
    import datasets as hfds  # heavy: datasets (seconds), not for validate's decode helpers

    feats = ds.features
    if feats is None:
        return ds
    for col in schema.IMAGE_COLUMNS:
        if col in feats and feats[col] != hfds.Image(decode=False):
            ds = ds.cast_column(col, hfds.Image(decode=False))
    return ds


#: Bumped when :func:`resize_rows` changes what it stores; it is one of the
#: ``fn_kwargs`` of the ``Dataset.map`` call, so it is part of the copy's fingerprint.
RESIZE_VERSION = 1
#: Stored rows per ``map`` batch: a full-size row is several MB of PNGs.
_RESIZE_BATCH = 8


def _png_value(img: npt.NDArray[Any], kind: str) -> dict[str, Any]:
    from tomd_datasets.dataset.builder import encode_png  # the writer's settings (PNG_SETTINGS)

    return {"bytes": encode_png(img, kind), "path": None}


def resize_rows(
    batch: dict[str, list[Any]], size: tuple[int, int], version: int = RESIZE_VERSION
) -> dict[str, list[Any]]:
    """``Dataset.map(batched=True)`` function: stored rows with their images at ``size``.

    ``left`` is resized by :func:`resize_colour`, depth and masks by
    :func:`resize_nearest` (on the stored uint16 / uint8 values), each stored
    again as lossless PNG with the converter's settings, and ``calibration``
    gets K for ``size``. A :class:`Decoder` reading the result therefore gives
    the tensors it gives when it resizes the full-size rows itself. ``right``
    is not resized: drop it (:func:`resized_copy` does).

    Args:
        batch: stored rows, image columns as ``{"bytes", "path"}`` (``Image(decode=False)``).
        size: ``(width, height)``.
        version: :data:`RESIZE_VERSION` (passed, so that it is part of the map's fingerprint).
    """
    del version
    w, h = size
    n = len(batch[schema.LEFT])
    keys = [f"{batch[schema.SEQUENCE][i]}/{batch[schema.TIMESTAMP][i]}" for i in range(n)]
    out: dict[str, list[Any]] = {
        schema.LEFT: [
            _png_value(resize_colour(decode_image(v, f"{k} left"), size), "colour")
            for v, k in zip(batch[schema.LEFT], keys, strict=True)
        ]
    }
    for col in (schema.SPARSE_DEPTH, schema.DENSE_DEPTH):
        if col in batch:
            out[col] = [
                _png_value(resize_nearest(_depth_u16(v, f"{k} {col}"), size), col)
                for v, k in zip(batch[col], keys, strict=True)
            ]
    if schema.MASK in batch:
        masks: list[Any] = []
        for v, k in zip(batch[schema.MASK], keys, strict=True):
            m = _mask_raw(v, f"{k} mask")
            masks.append(None if m is None else _png_value(resize_nearest(m, size), "mask"))
        out[schema.MASK] = masks
    if schema.CALIBRATION in batch:
        out[schema.CALIBRATION] = [
            json.dumps(
                parse_calibration(str(t), source=f"{k} calibration").scaled(w, h).to_dict(),
                sort_keys=True,
            )
            for t, k in zip(batch[schema.CALIBRATION], keys, strict=True)
        ]
    return out


def stored_size(ds: Any) -> tuple[int, int] | None:
    """``(width, height)`` of a stored split's images (its first row's calibration), or
    ``None`` for an empty split."""
    if len(ds) == 0:
        return None
    text = ds.select_columns([schema.CALIBRATION])[0][schema.CALIBRATION]
    return parse_calibration(str(text), source="calibration").image_size


def resized_copy(
    ds: datasets.Dataset, size: tuple[int, int], *, num_proc: int | None = None
) -> datasets.Dataset:
    """A stored split with its images at ``size``, made once by ``Dataset.map``.

    ``ds.map(resize_rows, batched=True, fn_kwargs={"size": size, ...})`` on the
    stored rows (``right`` dropped): ``datasets`` writes the result as an Arrow
    cache file beside the split's own cache, named by the fingerprint of the
    split and the map's arguments, and a later call with the same split and
    size loads that file instead of resizing again. Values: see
    :func:`resize_rows`. A split already stored at ``size`` is returned as it is.

    Args:
        ds: a map-style split as ``datasets.load_dataset`` returns it (not one of
            :func:`load`'s decoded ones).
        size: ``(width, height)``.
        num_proc: processes for the one-time resizing (``Dataset.map``'s).

    Raises:
        ConfigError: a non-positive size.
        DatasetError: a stored image does not decode (names the frame).
    """
    import datasets as hfds  # heavy: datasets (seconds), not for validate's decode helpers

    if len(size) != 2 or min(size) <= 0:
        raise ConfigError(f"size must be positive (width, height), got {size}")
    w, h = int(size[0]), int(size[1])
    ds = _raw_images(ds)
    if stored_size(ds) in (None, (w, h)):
        return ds
    drop = [c for c in (schema.RIGHT,) if c in ds.features]
    feats = hfds.Features({k: v for k, v in ds.features.items() if k not in drop})
    return ds.map(
        resize_rows,
        batched=True,
        batch_size=_RESIZE_BATCH,
        writer_batch_size=_RESIZE_BATCH * 8,
        fn_kwargs={"size": (w, h), "version": RESIZE_VERSION},
        remove_columns=drop,
        features=feats,
        num_proc=num_proc,
        desc=f"resized copy at {w}x{h} (made once, then cached)",
    )
