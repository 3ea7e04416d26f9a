"""Decoded rows → the model zoo's input tensors: :class:`Decoder`, :func:`fill_inputs`,
:func:`model_tensors` and the copy-free :func:`collate` (see :mod:`.loading`'s table).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.dataset import schema
from tomd_datasets.dataset._buffers import BatchBuffers, Shapes
from tomd_datasets.dataset._decode import (
    _depth_u16,
    _mask_raw,
    decode_image,
    resize_colour,
    resize_nearest,
)
from tomd_datasets.dataset._depth import depth_to_png_units
from tomd_datasets.errors import ConfigError, DatasetError
from tomd_datasets.geometry.chroma import rg_planes_into
from tomd_datasets.inputs import MODALITIES
from tomd_datasets.rig import Calibration, parse_calibration, scale_intrinsics

__all__ = ["IGNORE_INDEX", "MASK_DTYPES", "Decoder", "collate", "fill_inputs", "model_tensors"]

#: The key of a batch's scratch array in its set of output arrays (not handed out).
_SCRATCH = "_scratch"

#: Mask value of unlabelled pixels / frames (PyTorch's cross-entropy default).
IGNORE_INDEX = -100

#: dtypes the decoded ``mask`` can have: ``int64`` (default; what
#: ``torch.nn.functional.cross_entropy`` takes as class targets) or ``int8``
#: (1 traversable, 0 not, ``IGNORE_INDEX`` unlabelled, at an eighth of the
#: memory: convert with ``.long()`` where the loss needs it, after the copy to
#: the device).
MASK_DTYPES = ("int64", "int8")


class Decoder:
    """Stored rows → training tensors (see the module docstring). Picklable for DataLoader workers.

    A batch of rows (the form ``datasets.Dataset.with_transform`` calls) is
    decoded straight into one array per key, ``(B, ...)``: the rows a
    ``Dataset.__getitems__`` hands a DataLoader are then consecutive views of
    it, and :func:`collate` returns the batch without copying it again.
    Those arrays are an earlier batch's once nothing holds that batch any more
    (:class:`~tomd_datasets.dataset._buffers.BatchBuffers`: no fresh memory to
    fault in per batch; the arrays of up to two batches stay with the decoder).

    Args:
        size: ``(width, height)`` of the output tensors; ``None`` keeps the stored size.
        modalities: which of :data:`MODALITIES` to produce (default all).
        mask_dtype: ``"int64"`` (default) or ``"int8"`` (:data:`MASK_DTYPES`).

    Raises:
        ConfigError: an unknown modality or mask dtype, or a non-positive size.
    """

    def __init__(
        self,
        size: tuple[int, int] | None = None,
        modalities: tuple[str, ...] = MODALITIES,
        *,
        mask_dtype: str = "int64",
    ) -> None:
        bad = [m for m in modalities if m not in MODALITIES]
        if bad:
            raise ConfigError(f"unknown modalities {bad}; choose from {', '.join(MODALITIES)}")
        if size is not None and min(size) <= 0:
            raise ConfigError(f"size must be positive (width, height), got {size}")
        if mask_dtype not in MASK_DTYPES:
            raise ConfigError(
                f"mask_dtype must be one of {', '.join(MASK_DTYPES)}, got {mask_dtype!r}"
            )
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self.modalities = tuple(modalities)
        self.mask_dtype = mask_dtype
        self._intrinsics: dict[tuple[str, int, int], npt.NDArray[np.float32]] = {}
        self._buffers = BatchBuffers()

    @property
    def columns(self) -> tuple[str, ...]:
        """The stored columns the decoder reads (the others are never fetched)."""
        want = set(self.modalities)
        cols = [schema.LEFT]
        if want & {"sparse_depth", "rgd_s"}:
            cols.append(schema.SPARSE_DEPTH)
        if want & {"dense_depth", "rgd_d"}:
            cols.append(schema.DENSE_DEPTH)
        if "intrinsics" in want:
            cols.append(schema.CALIBRATION)
        cols += [schema.MASK, schema.LUX, schema.ILLUMINATION, schema.SEQUENCE]
        return (*cols, schema.FRAME_INDEX, schema.TIMESTAMP)

    def _shapes(self, w: int, h: int) -> Shapes:
        """Shape and dtype of each image-like output (and K) for ``w × h`` tensors."""
        want = set(self.modalities)
        shapes: Shapes = {}
        if "rgb" in want:
            shapes["rgb"] = ((3, h, w), np.uint8)
        for key, channels in (
            ("sparse_depth", 1),
            ("dense_depth", 1),
            ("rgd_s", 3),
            ("rgd_d", 3),
        ):
            if key in want:
                shapes[key] = ((channels, h, w), np.float32)
        if "intrinsics" in want:
            shapes["intrinsics"] = ((3, 3), np.float32)
        shapes["mask"] = ((h, w), np.dtype(self.mask_dtype).type)
        return shapes

    def _k(self, text: str, size: tuple[int, int], key: str) -> npt.NDArray[np.float32]:
        """K for ``size`` from a row's calibration JSON (parsed once per distinct text)."""
        cache_key = (text, *size)
        K = self._intrinsics.get(cache_key)
        if K is None:
            calib = parse_calibration(text, source=f"{key} calibration")
            k64 = (
                calib.K
                if calib.image_size == size
                else scale_intrinsics(calib.K, calib.image_size, size)
            )
            K = self._intrinsics[cache_key] = k64.astype(np.float32)
        return K

    def _left(self, row: dict[str, Any]) -> tuple[npt.NDArray[np.uint8], tuple[int, int]]:
        """The left image at the output size, and its stored ``(width, height)``."""
        key = f"{row.get(schema.SEQUENCE)}/{row.get(schema.TIMESTAMP)}"
        rgb = decode_image(row[schema.LEFT], f"{key} left")
        h0, w0 = rgb.shape[:2]
        return resize_colour(rgb, self.size or (w0, h0)), (w0, h0)

    def _fill(
        self,
        row: dict[str, Any],
        rgb: npt.NDArray[np.uint8],
        stored: tuple[int, int],
        dest: dict[str, npt.NDArray[Any]],
        scratch: npt.NDArray[np.float32] | None,
    ) -> None:
        """Decode one row into ``dest``'s arrays (shaped by :meth:`_shapes`); ``rgb`` is its
        left image at the output size already (``scratch``: see :func:`fill_inputs`)."""
        key = f"{row.get(schema.SEQUENCE)}/{row.get(schema.TIMESTAMP)}"
        w0, h0 = stored
        h, w = rgb.shape[:2]
        raws: dict[str, npt.NDArray[np.uint16] | None] = {"s": None, "d": None}
        for name, col, full in (
            ("s", schema.SPARSE_DEPTH, "sparse_depth"),
            ("d", schema.DENSE_DEPTH, "dense_depth"),
        ):
            if full in dest or f"rgd_{name}" in dest:
                raw = _depth_u16(row[col], f"{key} {col}")
                if raw.shape != (h0, w0):
                    raise DatasetError(
                        f"{key}: {col} is {raw.shape[1]}x{raw.shape[0]}, left {w0}x{h0}"
                    )
                raws[name] = raw
        K = None
        if "intrinsics" in dest:
            K = self._k(str(row[schema.CALIBRATION]), (w, h), key)
        fill_inputs(rgb, raws["s"], raws["d"], K, dest, scratch=scratch)
        mask = _mask_raw(row.get(schema.MASK), f"{key} mask")
        if mask is None:
            dest["mask"].fill(IGNORE_INDEX)
        else:
            if mask.shape != (h0, w0):
                raise DatasetError(
                    f"{key}: mask is {mask.shape[1]}x{mask.shape[0]}, left {w0}x{h0}"
                )
            np.greater(resize_nearest(mask, (w, h)), 0, out=dest["mask"], casting="unsafe")

    def __call__(self, batch: dict[str, list[Any]]) -> dict[str, Any]:
        """A batch of stored rows → a dict of ``(B, ...)`` tensors (and lists of the keys).

        The batched form ``datasets.Dataset.with_transform`` calls. Frames of
        several sizes in one batch (``size=None`` over a mixed repository) come
        as lists of per-frame tensors instead.
        """
        import torch  # heavy: torch, needed by training only (validate decodes without it)

        n = len(next(iter(batch.values()))) if batch else 0
        if n == 0:
            return {}
        rows = [{k: v[i] for k, v in batch.items()} for i in range(n)]
        lefts = [self._left(r) for r in rows]
        sizes = {rgb.shape[:2] for rgb, _ in lefts}
        if len(sizes) > 1:
            one = [self({k: [v] for k, v in r.items()}) for r in rows]
            return {k: [o[k][0] for o in one] for k in one[0]}
        h, w = sizes.pop()
        # the arrays of an earlier batch once it is released (every element is written)
        shapes = {k: ((n, *shape), dt) for k, (shape, dt) in self._shapes(w, h).items()}
        if {"rgd_s", "rgd_d"} & set(self.modalities):
            shapes[_SCRATCH] = ((h, w), np.float32)  # R + G + B of each frame in turn
        dest = self._buffers.take(shapes)
        scratch = dest.pop(_SCRATCH, None)
        for i, (row, (rgb, stored)) in enumerate(zip(rows, lefts, strict=True)):
            self._fill(row, rgb, stored, {k: v[i] for k, v in dest.items()}, scratch)
        out: dict[str, Any] = {k: torch.from_numpy(v) for k, v in dest.items()}
        lux = [r.get(schema.LUX) for r in rows]
        illum = [r.get(schema.ILLUMINATION) for r in rows]
        out["illumination"] = torch.tensor(
            [-1 if v is None else int(v) for v in illum], dtype=torch.int64
        )
        out["lux"] = torch.tensor(
            [float("nan") if v is None else float(v) for v in lux], dtype=torch.float32
        )
        out[schema.SEQUENCE] = [r.get(schema.SEQUENCE) for r in rows]
        out[schema.FRAME_INDEX] = [int(r.get(schema.FRAME_INDEX) or 0) for r in rows]
        out[schema.TIMESTAMP] = [int(r.get(schema.TIMESTAMP) or 0) for r in rows]
        return out

    def decode_example(self, row: dict[str, Any]) -> dict[str, Any]:
        """One stored row → a dict of tensors (and the key columns)."""
        return {k: v[0] for k, v in self({k: [v] for k, v in row.items()}).items()}


def _channels_first_into(img: npt.NDArray[np.uint8], out: npt.NDArray[np.uint8]) -> None:
    """``out[c] = img[..., c]``: an H×W×C image into the planes of a ``(C, H, W)`` array.

    ``cv2.split`` into the planes themselves, a tenth of the time of numpy's
    strided copy; should OpenCV ever hand back planes of its own instead, they
    are copied over.
    """
    planes = list(out)
    got = cv2.split(img, planes)
    if not all(np.shares_memory(g, p) for g, p in zip(got, planes, strict=True)):
        np.copyto(out, img.transpose(2, 0, 1))


def _metres_into(raw: npt.NDArray[np.uint16], out: npt.NDArray[np.float32]) -> None:
    """``out = raw / 256``: stored depth units to float32 metres, as depth_from_png_units.

    1/256 is a power of two, so ``raw × 1/256`` is exact in float32 (16-bit
    integers, a 24-bit significand), and so is OpenCV's weighted sum
    ``raw × 1/256 + raw × 0 + 0``, which converts in one SIMD pass, a third
    faster than numpy's mixed-type multiply. Into strided views (which OpenCV
    would not write into) numpy's.
    """
    scale = 1.0 / schema.DEPTH_SCALE
    if out.flags.c_contiguous and out.shape == raw.shape:
        got = cv2.addWeighted(raw, scale, raw, 0.0, 0.0, dst=out, dtype=cv2.CV_32F)
        if np.shares_memory(got, out):
            return
    np.multiply(raw, np.float32(scale), out=out)


def fill_inputs(
    rgb: npt.NDArray[np.uint8],
    sparse_u16: npt.NDArray[np.uint16] | None,
    dense_u16: npt.NDArray[np.uint16] | None,
    K: npt.NDArray[np.float32] | None,
    dest: dict[str, npt.NDArray[Any]],
    *,
    scratch: npt.NDArray[np.float32] | None = None,
) -> None:
    """Write a frame's model inputs into ``dest`` (arrays shaped as :class:`Decoder` makes them).

    The one place the training path (:class:`Decoder`) and ``tomd predict``
    (:func:`model_tensors`) turn pixels and depths into what a model reads.
    ``rgb`` is at the output size already; the depths are the stored uint16
    values at the stored size (resized here, nearest, on the integers); ``K``
    is for the output size. Keys of ``dest`` other than the inputs are left alone.
    ``scratch``, an ``(H, W)`` float32 array at the output size, holds the rgD
    stacks' ``R + G + B`` (overwritten) instead of fresh memory.
    """
    h, w = rgb.shape[:2]
    if "rgb" in dest:
        _channels_first_into(rgb, dest["rgb"])
    for name, raw in (("s", sparse_u16), ("d", dense_u16)):
        full = "sparse_depth" if name == "s" else "dense_depth"
        stack = f"rgd_{name}"
        if full not in dest and stack not in dest:
            continue
        if raw is None:
            raise DatasetError(f"{full} is needed for {sorted(dest)} but was not given")
        # nearest on the stored integers, then metres: the same values, fewer pixels
        small = resize_nearest(raw, (w, h))
        planes = [t[-1] for t in (dest.get(full), dest.get(stack)) if t is not None]
        _metres_into(small, planes[0])
        for plane in planes[1:]:
            np.copyto(plane, planes[0])  # a copy: faster than converting again
    stacks = [dest[k] for k in ("rgd_s", "rgd_d") if k in dest]
    if stacks:
        # the rgb tensor's planes when it is made, else the image split once here
        colour = dest["rgb"] if "rgb" in dest else cv2.split(rgb)
        red, green, blue = (np.asarray(p, np.uint8) for p in colour)
        rg_planes_into(red, green, blue, stacks, total=scratch)
    if "intrinsics" in dest:
        if K is None:
            raise DatasetError("intrinsics are needed but no calibration was given")
        dest["intrinsics"][...] = K


def model_tensors(
    rgb: npt.NDArray[np.uint8],
    sparse: npt.NDArray[np.float32] | None,
    dense: npt.NDArray[np.float32] | None,
    calib: Calibration | None,
    *,
    size: tuple[int, int] | None = None,
    modalities: tuple[str, ...] = MODALITIES,
) -> dict[str, Any]:
    """A frame's model inputs as tensors (the table in the module docstring), resized.

    What :class:`Decoder` gives for the same frame once stored (through
    :func:`fill_inputs`), from arrays in memory: ``tomd predict`` feeds a model
    the numbers it was trained on.

    Args:
        rgb: H×W×3 uint8 RGB at the stored size.
        sparse, dense: H×W float32 metres (quantised as stored on the way in);
            needed only when a modality asks for them.
        calib: the calibration (K for the stored size); needed for ``intrinsics``.
        size: ``(width, height)`` of the tensors; ``None`` keeps the stored size.
        modalities: which of :data:`MODALITIES` to produce.

    Raises:
        DatasetError: a modality needs a depth or calibration that was not given.
        ConfigError: an unknown modality or a non-positive size.
    """
    import torch  # heavy: torch, needed by models only

    dec = Decoder(size, modalities)
    h0, w0 = rgb.shape[:2]
    small = resize_colour(rgb, dec.size or (w0, h0))
    h, w = small.shape[:2]
    shapes = dec._shapes(w, h)
    shapes.pop("mask")
    dest = {k: np.empty(shape, dt) for k, (shape, dt) in shapes.items()}
    K = None
    if calib is not None and "intrinsics" in dest:
        k64 = (
            calib.K
            if calib.image_size == (w, h)
            else scale_intrinsics(calib.K, calib.image_size, (w, h))
        )
        K = k64.astype(np.float32)
    raws = [None if d is None else depth_to_png_units(d) for d in (sparse, dense)]
    fill_inputs(small, raws[0], raws[1], K, dest)
    return {k: torch.from_numpy(v) for k, v in dest.items()}


def _batch_of_views(values: list[Any]) -> Any:
    """The ``(B, ...)`` tensor whose rows ``values`` are, in order, or ``None``."""
    import torch  # heavy: torch, needed by training only

    first = values[0]
    if not isinstance(first, torch.Tensor) or first.ndim == 0 or not first.is_contiguous():
        return None
    base, step = first.untyped_storage().data_ptr(), first.numel()
    for i, v in enumerate(values):
        if not (
            isinstance(v, torch.Tensor)
            and v.untyped_storage().data_ptr() == base
            and v.shape == first.shape
            and v.dtype == first.dtype
            and v.is_contiguous()
            and v.storage_offset() == first.storage_offset() + i * step
            and not v.requires_grad
        ):
            return None
    size = (len(values), *first.shape)
    return first.as_strided(size, (step, *first.stride()), first.storage_offset())


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """``torch.utils.data.default_collate`` for decoded samples, without a second copy.

    Pass it as a DataLoader's ``collate_fn``. The samples of one DataLoader
    batch come from one :class:`Decoder` call (``datasets``' ``__getitems__``),
    as consecutive views of its ``(B, ...)`` arrays: in the process that
    iterates (``num_workers=0``) that array is returned as it is, where
    ``default_collate`` would stack a copy (a full-size every-modality sample
    is 89 MB). Anything else, and everything inside a DataLoader worker (where
    the batch must go to shared memory anyway), is ``default_collate``'s.
    """
    from torch.utils.data import default_collate, get_worker_info

    if get_worker_info() is not None or not samples:
        return dict(default_collate(samples))
    out: dict[str, Any] = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        whole = _batch_of_views(values)
        out[key] = default_collate(values) if whole is None else whole
    return out
