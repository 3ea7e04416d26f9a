"""Loading a converted repository for training: decoded tensors, the paper's modalities.

:func:`load` wraps ``datasets.load_dataset`` (local folder or Hub id, map-style
or streaming), checks the repository's format version, and attaches a
:class:`Decoder` that turns each stored row into torch tensors named as the
model zoo's inputs (``model_zoo._inputs.INPUTS``):

==================  ================  ==============================================
key                 shape, dtype      content
==================  ================  ==============================================
``rgb``             (3, H, W) uint8   left image, RGB
``sparse_depth``    (1, H, W) f32     D_s, metres, 0 = no depth
``dense_depth``     (1, H, W) f32     D_d, metres, 0 = no depth
``rgd_s``           (3, H, W) f32     r, g chromaticity and D_s (metres)
``rgd_d``           (3, H, W) f32     r, g chromaticity and D_d (metres)
``intrinsics``      (3, 3) f32        K for the (resized) tensors, pixels
``mask``            (H, W) int64      1 traversable, 0 not, ``IGNORE_INDEX`` unlabelled
                    (or int8)         (``mask_dtype="int8"``: an eighth of the bytes)
``illumination``    () int64          0 low, 1 medium, 2 high, -1 unknown
``lux``             () f32            lux, NaN when unknown
==================  ================  ==============================================

plus ``sequence`` (str), ``frame_index`` and ``timestamp_ns`` (int).

Resizing to ``size = (width, height)``: colour by area averaging when shrinking
(bilinear when enlarging); depth and masks nearest, so no depth value or label
is invented between pixels; K by :func:`~tomd_datasets.rig.scale_intrinsics`
(pixel edges scale, one-based origin kept). rgD is computed after resizing.

Training at a reduced size need not decode full-size frames every epoch:
``load(..., size=(640, 360), cache_resized=True)`` first makes a copy of each
split stored at that size with ``Dataset.map`` (:func:`resized_copy`, the
:func:`resize_rows` function: the same interpolations, stored again as lossless
PNG), which ``datasets`` caches by fingerprint, and decodes from it; the tensors
equal those of the full-size rows resized on the fly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from huggingface_hub import hf_hub_download
from huggingface_hub.errors import EntryNotFoundError
from huggingface_hub.errors import RepositoryNotFoundError as HubMissing

from tomd_datasets import __version__
from tomd_datasets.dataset import schema
from tomd_datasets.dataset._decode import (
    decode_depth,
    decode_image,
    decode_mask_png,
    resize_colour,
    resize_nearest,
)
from tomd_datasets.dataset._decoder import (
    IGNORE_INDEX,
    MASK_DTYPES,
    Decoder,
    collate,
    fill_inputs,
    model_tensors,
)
from tomd_datasets.dataset._depth import as_stored_depth, depth_from_png_units, depth_to_png_units
from tomd_datasets.dataset._errors import FormatVersionError, RepositoryNotFoundError
from tomd_datasets.dataset._repoid import check_repo_id, check_revision
from tomd_datasets.dataset._resized import (
    RESIZE_VERSION,
    _raw_images,
    resize_rows,
    resized_copy,
    stored_size,
)
from tomd_datasets.errors import ConfigError
from tomd_datasets.inputs import MODALITIES

if TYPE_CHECKING:
    import datasets

__all__ = [
    "IGNORE_INDEX",
    "MASK_DTYPES",
    "MODALITIES",
    "RESIZE_VERSION",
    "Decoder",
    "as_stored_depth",
    "check_format_version",
    "collate",
    "decode_depth",
    "decode_image",
    "decode_mask_png",
    "depth_from_png_units",
    "depth_to_png_units",
    "fill_inputs",
    "load",
    "model_tensors",
    "read_info",
    "resize_colour",
    "resize_nearest",
    "resize_rows",
    "resized_copy",
    "stored_size",
]


# -- format version --------------------------------------------------------------------------


def check_format_version(info: dict[str, Any], where: str) -> None:
    """Raise :class:`FormatVersionError` unless ``info`` is in a format this package reads.

    The message names the release to install: the repository's own
    ``requires`` when it is newer, the release that wrote it when older.
    """
    raw = info.get("format_version")
    try:
        major, _minor = schema.parse_version(str(raw))
    except ValueError as err:
        raise FormatVersionError(f"{where}: no valid TOMD format version ({raw!r})") from err
    if major == schema.FORMAT_MAJOR:
        return
    if major > schema.FORMAT_MAJOR:
        need = info.get("requires") or f"a tomd-datasets release that reads format {major}.x"
        hint = f'upgrade: pip install "{need}"'
    else:
        writer = str(info.get("writer", ""))
        version = writer.split()[-1] if writer.startswith("tomd-datasets ") else None
        hint = (
            f'use the release that wrote it: pip install "tomd-datasets=={version}"'
            if version
            else "reconvert it with this release (tomd convert)"
        )
    raise FormatVersionError(
        f"{where} is in TOMD format {raw}, but tomd-datasets {__version__} reads format "
        f"{schema.FORMAT_MAJOR}.x; {hint}"
    )


def read_info(path: str | Path, *, revision: str | None = None) -> dict[str, Any]:
    """A repository's ``tomd_info.json``: from a local folder, else from the Hub.

    Raises:
        RepositoryNotFoundError: no such folder / repository, or it holds no
            ``tomd_info.json`` (not a TOMD conversion).
    """
    p = Path(path)
    if p.is_dir():
        f = p / schema.INFO_FILE
        if not f.is_file():
            raise RepositoryNotFoundError(
                f"{p}: no {schema.INFO_FILE}, so not a converted TOMD repository "
                "(run tomd convert first)"
            )
        return dict(json.loads(f.read_text(encoding="utf-8")))
    if str(path).count("/") != 1:
        raise RepositoryNotFoundError(f"{path}: no such folder (and not a Hub id ORG/NAME)")
    check_repo_id(str(path))
    check_revision(revision)
    try:
        local = hf_hub_download(str(path), schema.INFO_FILE, repo_type="dataset", revision=revision)
    except (EntryNotFoundError, HubMissing) as err:
        raise RepositoryNotFoundError(
            f"{path}: no {schema.INFO_FILE} on the Hub (not a TOMD repository?)"
        ) from err
    return dict(json.loads(Path(local).read_text(encoding="utf-8")))


def load(
    path: str | Path = "tomd",
    config: str | None = None,
    split: str | None = None,
    *,
    size: tuple[int, int] | None = None,
    modalities: tuple[str, ...] = MODALITIES,
    mask_dtype: str = "int64",
    streaming: bool = False,
    cache_resized: bool = False,
    revision: str | None = None,
    check_version: bool = True,
    **load_kwargs: Any,
) -> (
    datasets.Dataset
    | datasets.DatasetDict
    | datasets.IterableDataset
    | datasets.IterableDatasetDict
):
    """A converted TOMD repository, decoded for training.

    Args:
        path: a local repository folder (default ``./tomd``) or a Hub id ``ORG/NAME``.
        config: ``annotated`` (default), ``annotated_by_sequence`` or ``sequences``.
        split: one split (``train``, ``test_low``, a sequence...), or all (a dict).
        size: ``(width, height)`` of the output tensors (training resolution).
        modalities: which inputs to build (see :data:`MODALITIES`).
        mask_dtype: ``"int64"`` (default, what ``cross_entropy`` takes) or ``"int8"``
            (the same values in an eighth of the memory; ``.long()`` it on the device).
        streaming: stream from the files instead of preparing an Arrow cache.
        cache_resized: decode from a copy of each split stored at ``size``
            (:func:`resized_copy`: ``Dataset.map``, made once and cached by
            ``datasets``' fingerprint) instead of decoding full-size rows and
            resizing them every time; the tensors are the same. Needs ``size``
            and a map-style dataset.
        revision: Hub revision.
        check_version: refuse repositories of another format major (default on).
        load_kwargs: passed to ``datasets.load_dataset``.

    Returns:
        The ``datasets`` object with the :class:`Decoder` attached: rows come out
        as dicts of tensors, ready for a ``torch.utils.data.DataLoader``.

    Raises:
        RepositoryNotFoundError: ``path`` is not a TOMD repository.
        RepoIdError: ``revision`` (or a Hub id ``path``) is malformed.
        FormatVersionError: the repository's format is not readable by this release.
        ConfigError: ``cache_resized`` without ``size``, or with ``streaming``; an
            unknown modality or ``mask_dtype``.
    """
    import datasets as hfds  # heavy: datasets (seconds), not for validate's decode helpers

    if cache_resized and size is None:
        raise ConfigError("cache_resized needs a size (the copy is stored at that size)")
    if cache_resized and streaming:
        raise ConfigError("cache_resized needs a map-style dataset (streaming=False)")
    check_revision(revision)
    if check_version:
        info = read_info(path, revision=revision)
        check_format_version(info, str(path))
    ds = hfds.load_dataset(
        str(path), config, split=split, streaming=streaming, revision=revision, **load_kwargs
    )
    decoder = Decoder(size, modalities, mask_dtype=mask_dtype)

    def attach(one: Any) -> Any:
        one = _raw_images(one)
        if isinstance(one, hfds.IterableDataset):
            return one.map(decoder.decode_example, remove_columns=list(one.features or {}))
        if cache_resized and size is not None:
            one = resized_copy(one, size)
        # only the columns the decoder reads are fetched from Arrow (not right, gnss, ...)
        cols = [c for c in decoder.columns if c in one.features]
        return one.with_transform(decoder, columns=cols)

    if isinstance(ds, (hfds.DatasetDict, hfds.IterableDatasetDict)):
        return type(ds)({k: attach(v) for k, v in ds.items()})
    return attach(ds)  # type: ignore[no-any-return]
