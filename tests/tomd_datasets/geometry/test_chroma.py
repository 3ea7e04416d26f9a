"""rg chromaticity and rgD stacks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tomd_datasets.errors import GeometryError
from tomd_datasets.geometry.chroma import rg_chromaticity, rg_chromaticity_into, rgd_stack


def test_known_pixels():
    img = np.array([[[10, 20, 70], [0, 0, 0]], [[255, 255, 255], [0, 200, 0]]], np.uint8)
    rg = rg_chromaticity(img)
    assert rg.shape == (2, 2, 2)
    assert rg.dtype == np.float32
    np.testing.assert_allclose(rg[0, 0], [0.1, 0.2], rtol=1e-7)
    assert rg[0, 1].tolist() == [0.0, 0.0]  # sum 0: defined as 0
    np.testing.assert_allclose(rg[1, 0], [1 / 3, 1 / 3], rtol=1e-7)
    assert rg[1, 1].tolist() == [0.0, 1.0]


def test_bgr_order_and_alpha():
    rgb = np.array([[[10, 20, 70]]], np.uint8)
    bgr = rgb[:, :, ::-1]
    np.testing.assert_array_equal(rg_chromaticity(bgr, order="bgr"), rg_chromaticity(rgb))
    rgba = np.concatenate([rgb, np.full((1, 1, 1), 7, np.uint8)], axis=2)
    np.testing.assert_array_equal(rg_chromaticity(rgba), rg_chromaticity(rgb))


def test_scale_invariance_across_dtypes():
    rng = np.random.default_rng(0)
    img8 = rng.integers(0, 256, (8, 9, 3), dtype=np.uint8)
    img16 = img8.astype(np.uint16) * 257
    imgf = img8.astype(np.float32) / 255.0
    np.testing.assert_allclose(rg_chromaticity(img16), rg_chromaticity(img8), atol=1e-7)
    np.testing.assert_allclose(rg_chromaticity(imgf), rg_chromaticity(img8), atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(arrays(np.uint8, st.tuples(st.integers(1, 6), st.integers(1, 6), st.just(3))))
def test_r_plus_g_plus_b_is_one(img):
    rg = rg_chromaticity(img)
    total = img.astype(np.float64).sum(axis=2)
    b = np.where(total > 0, img[:, :, 2] / np.where(total > 0, total, 1), 0.0)
    s = rg[:, :, 0] + rg[:, :, 1] + b
    np.testing.assert_allclose(s[total > 0], 1.0, atol=1e-6)
    assert (rg[total == 0] == 0).all()
    assert (rg >= 0).all()
    assert (rg <= 1).all()


def test_rgd_stack_keeps_depth_in_metres():
    img = np.array([[[10, 20, 70], [1, 1, 2]]], np.uint8)
    depth = np.array([[12.5, 0.0]], np.float64)
    out = rgd_stack(img, depth)
    assert out.shape == (1, 2, 3)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0, 0], [0.1, 0.2, 12.5], rtol=1e-7)
    np.testing.assert_allclose(out[0, 1], [0.25, 0.25, 0.0], rtol=1e-7)
    np.testing.assert_array_equal(rgd_stack(img, depth[:, :, None]), out)


@pytest.mark.parametrize(
    ("img", "depth", "match"),
    [
        (np.zeros((2, 3, 3), np.uint8), np.zeros((3, 2)), "3x2"),
        (np.zeros((2, 3, 3), np.uint8), np.full((2, 3), np.nan), "finite"),
        (np.zeros((2, 3, 3), np.uint8), -np.ones((2, 3)), "non-negative"),
        (np.zeros((2, 3, 3), np.uint8), np.zeros((2, 3, 2)), "depth"),
    ],
)
def test_rgd_stack_rejects_bad_depth(img, depth, match):
    with pytest.raises(GeometryError, match=match):
        rgd_stack(img, depth)


@pytest.mark.parametrize(
    "img",
    [
        np.zeros((4, 5), np.uint8),
        np.zeros((4, 5, 2), np.uint8),
        np.zeros((4, 5, 3), bool),
        -np.ones((4, 5, 3), np.int16),
        np.full((4, 5, 3), np.nan, np.float32),
    ],
)
def test_rg_chromaticity_rejects_bad_images(img):
    with pytest.raises(GeometryError, match="image"):
        rg_chromaticity(img)


def test_rejects_unknown_channel_order():
    with pytest.raises(GeometryError, match="order"):
        rg_chromaticity(np.zeros((1, 1, 3), np.uint8), order="rgba")  # type: ignore[arg-type]


def test_rg_chromaticity_into_equals_rg_chromaticity_for_every_r_and_sum():
    # every red value R against every sum of the other two (0..510): all (R, R+G+B) pairs
    red = np.repeat(np.arange(256, dtype=np.int64)[:, None], 511, axis=1)
    rest = np.repeat(np.arange(511, dtype=np.int64)[None, :], 256, axis=0)
    green = np.minimum(rest, 255)
    img = np.stack([red, green, rest - green], axis=2).astype(np.uint8)
    out = np.full((3, 256, 511), -1.0, np.float32)
    rg_chromaticity_into(img, out)
    want = rg_chromaticity(img)
    assert np.array_equal(out[0], want[:, :, 0])  # bit for bit, not approximately
    assert np.array_equal(out[1], want[:, :, 1])
    assert (out[2] == -1.0).all()  # plane 2 untouched
    assert out[0, 0, 0] == 0.0  # black: 0, not NaN
    swapped = np.ascontiguousarray(img[:, :, [1, 0, 2]])
    rg_chromaticity_into(swapped, out)
    assert np.array_equal(out[1], want[:, :, 0])


def test_rg_chromaticity_into_checks_shapes():
    img = np.zeros((4, 5, 3), np.uint8)
    with pytest.raises(GeometryError, match="uint8"):
        rg_chromaticity_into(img.astype(np.float32), np.zeros((2, 4, 5), np.float32))
    with pytest.raises(GeometryError, match="out must be"):
        rg_chromaticity_into(img, np.zeros((2, 5, 4), np.float32))


def test_rg_chromaticity_into_writes_strided_planes():
    # planes that are not contiguous (every other column of a wider buffer)
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (7, 9, 3), dtype=np.uint8)
    wide = np.full((2, 7, 18), -1.0, np.float32)
    out = wide[:, :, ::2]
    rg_chromaticity_into(img, out)
    want = rg_chromaticity(img)
    assert np.array_equal(out[0], want[:, :, 0])
    assert np.array_equal(out[1], want[:, :, 1])
    assert (wide[:, :, 1::2] == -1.0).all()


def test_rg_planes_into_equals_rg_chromaticity_with_a_reused_total():
    from tomd_datasets.geometry.chroma import rg_planes_into

    # every (R, R+G+B) pair, as above, from planes; the sum in a dirty reused array
    red = np.repeat(np.arange(256, dtype=np.int64)[:, None], 511, axis=1)
    rest = np.repeat(np.arange(511, dtype=np.int64)[None, :], 256, axis=0)
    green = np.minimum(rest, 255)
    img = np.stack([red, green, rest - green], axis=2).astype(np.uint8)
    planes = [np.ascontiguousarray(img[:, :, c]) for c in range(3)]
    want = rg_chromaticity(img)
    total = np.full((256, 511), np.nan, np.float32)
    for _ in range(2):
        outs = [np.full((3, 256, 511), -1.0, np.float32) for _ in range(2)]
        rg_planes_into(*planes, outs, total=total)
        for out in outs:  # each output gets the planes
            assert np.array_equal(out[0], want[:, :, 0])
            assert np.array_equal(out[1], want[:, :, 1])
            assert (out[2] == -1.0).all()
    assert total[0, 0] == 1.0  # black: the sum clamped to 1 in the given array
    assert total[5, 7] == 12.0
