"""Fuzzing mask decoding (``decode_mask``, ``load_mask``).

For any array (any dtype, shape and values) ``decode_mask`` returns an
``(H, W)`` bool mask of the input's height and width, or raises
:class:`AnnotationError` naming the source. For any file content
``load_mask`` does the same, naming the path. Palette round trips are exact.
"""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tomd_datasets.errors import AnnotationError
from tomd_datasets.labels import decode_mask, encode_mask_palette, load_mask

FUZZ = settings(
    max_examples=250,
    deadline=timedelta(seconds=5),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
_DTYPES = st.sampled_from(
    [np.uint8, np.uint16, np.int8, np.int64, np.float32, np.float64, np.bool_, np.complex64]
)
_SHAPES = hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=6)
_PALETTE = [(128, 64, 128), (244, 35, 232), (0, 255, 0), (0, 0, 0), (255, 255, 255), (1, 1, 1)]


def _check(img: object, **kw: object) -> None:
    try:
        out = decode_mask(img, source="fuzz-mask", **kw)  # type: ignore[arg-type]
    except AnnotationError as err:
        assert "fuzz-mask" in str(err)  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        return
    arr = np.asarray(img)
    assert out.dtype == np.bool_
    assert out.shape == arr.shape[:2]


@FUZZ
@given(hnp.arrays(_DTYPES, _SHAPES))
def test_any_array(img: np.ndarray) -> None:
    """Random dtype, shape and values (NaN, negatives, 65535, complex)."""
    _check(img)


@st.composite
def near_palette(draw: st.DrawFn) -> np.ndarray:
    h, w = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    idx = draw(hnp.arrays(np.int64, (h, w), elements=st.integers(0, len(_PALETTE) - 1)))
    img = np.asarray(_PALETTE, np.int64)[idx]
    noise = draw(hnp.arrays(np.int64, (h, w, 3), elements=st.integers(-12, 12)))
    return np.clip(img + noise, 0, 255).astype(np.uint8)


@FUZZ
@given(near_palette(), st.integers(0, 63))
def test_mixed_conventions(img: np.ndarray, tol: int) -> None:
    """Mixtures of every convention's colours with noise, at any tolerance."""
    _check(img, tolerance=tol)


@FUZZ
@given(hnp.arrays(np.bool_, st.tuples(st.integers(1, 16), st.integers(1, 16))))
def test_palette_round_trip(mask: np.ndarray) -> None:
    """encode_mask_palette then decode_mask gives the mask back, exactly."""
    assert np.array_equal(decode_mask(encode_mask_palette(mask)), mask)


_PNG = cv2.imencode(".png", np.full((5, 7, 3), (128, 64, 128), np.uint8))[1].tobytes()


@FUZZ
@given(
    cut=st.integers(0, len(_PNG)),
    flips=st.lists(st.tuples(st.integers(0, len(_PNG) - 1), st.integers(1, 255)), max_size=4),
)
def test_load_damaged_png(tmp_path: Path, bounded, cut: int, flips: list[tuple[int, int]]) -> None:
    """Truncated or byte-flipped PNG masks: a mask or AnnotationError naming the file."""
    raw = bytearray(_PNG[:cut])
    for pos, x in flips:
        if pos < len(raw):
            raw[pos] ^= x
    p = tmp_path / "1718359200000000000.png"
    p.write_bytes(bytes(raw))
    with bounded():
        try:
            m = load_mask(p)
        except AnnotationError as err:
            assert str(p) in str(err)  # noqa: PT017 - the outcome, not a raises block: success is allowed too
        else:
            assert m.dtype == np.bool_
            assert m.ndim == 2


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
def test_out_of_range_values(dtype: type) -> None:
    """A 16-bit or float mask of values outside 0..255 is refused, not wrapped to uint8."""
    img = np.full((3, 3), 300, dtype)
    with pytest.raises(AnnotationError, match="fuzz-mask"):
        decode_mask(img, source="fuzz-mask")
