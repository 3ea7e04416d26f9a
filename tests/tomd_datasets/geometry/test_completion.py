"""IP_Basic depth completion: behaviour on constructed inputs, and fast == reference."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ipbasic_reference import fill_in_fast_reference, fill_in_multiscale_reference

from tomd_datasets.errors import GeometryError
from tomd_datasets.geometry.completion import (
    clear_scratch,
    fill_in_fast,
    fill_in_multiscale,
)
from tomd_datasets.geometry.projection import project_to_depth
from tomd_datasets.rig import default_calibration

FUNCS = {
    "fast": (fill_in_fast, fill_in_fast_reference),
    "multiscale": (fill_in_multiscale, fill_in_multiscale_reference),
}
VARIANTS = [
    (name, extrapolate, blur)
    for name in FUNCS
    for extrapolate in (False, True)
    for blur in ("bilateral", "gaussian")
]
VARIANT_IDS = [f"{n}-{'extrap' if e else 'noextrap'}-{b}" for n, e, b in VARIANTS]


def complete(name, depth, extrapolate=False, blur="bilateral", **kw):
    return FUNCS[name][0](depth, extrapolate=extrapolate, blur_type=blur, **kw)


def lidar_like(height=1080, width=1920, seed=0, rows=128, cols=2048, max_range=120.0) -> np.ndarray:
    """D_s of a ray-cast trail scan (ground, walls, trees, sky) with the default rig."""
    rng = np.random.default_rng(seed)
    el = np.deg2rad(np.linspace(22.5, -22.5, rows))[:, None]
    az = np.deg2rad(np.arange(cols) * 360.0 / cols)[None, :]
    d = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), -1
    ).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, -0.55 / d[:, 2], np.inf)
        t_side = np.where(np.abs(d[:, 1]) > 0, 3.5 / np.abs(d[:, 1]), np.inf)
        t_side = np.where(t_side * d[:, 2] < 4.0, t_side, np.inf)
        t_end = np.where(d[:, 0] > 0, 40.0 / d[:, 0], np.inf)
    t = np.minimum(np.minimum(t_ground, t_side), t_end)
    t = t * rng.uniform(0.97, 1.03, t.shape)  # vegetation-like noise
    hit = (t < max_range) & (rng.random(t.shape) > 0.1)
    pts = d * np.where(hit, t, 0.0)[:, None]
    calib = default_calibration()
    if (width, height) != calib.image_size:
        calib = calib.scaled(width, height)
    return project_to_depth(pts.astype(np.float32), calib)


def grid(shape, value_fn, step=3, region=None):
    """Sparse map: every ``step``-th pixel inside ``region`` (r0, r1, c0, c1) gets a depth."""
    h, w = shape
    r0, r1, c0, c1 = region or (0, h, 0, w)
    d = np.zeros(shape, np.float32)
    rr, cc = np.mgrid[r0:r1:step, c0:c1:step]
    d[rr, cc] = value_fn(rr, cc)
    return d


# -- constructed inputs ---------------------------------------------------------------


@pytest.mark.parametrize(("name", "extrapolate", "blur"), VARIANTS, ids=VARIANT_IDS)
def test_empty_input_gives_zeros(name, extrapolate, blur):
    out = complete(name, np.zeros((40, 50), np.float32), extrapolate, blur)
    assert out.shape == (40, 50)
    assert out.dtype == np.float32
    assert not out.any()


@pytest.mark.parametrize(("name", "extrapolate", "blur"), VARIANTS, ids=VARIANT_IDS)
def test_constant_plane_stays_constant(name, extrapolate, blur):
    d = grid((60, 80), lambda r, c: 12.0, step=3, region=(15, 45, 10, 70))
    out = complete(name, d, extrapolate, blur)
    inner = out[20:40, 16:64]
    np.testing.assert_allclose(inner, 12.0, atol=1e-5)


@pytest.mark.parametrize(("name", "extrapolate", "blur"), VARIANTS, ids=VARIANT_IDS)
def test_step_edge_stays_a_step(name, extrapolate, blur):
    d = grid((60, 80), lambda r, c: np.where(c < 40, 5.0, 20.0), step=2, region=(10, 50, 0, 80))
    out = complete(name, d, extrapolate, blur)
    left, right = out[20:40, 5:30], out[20:40, 50:75]
    np.testing.assert_allclose(left, 5.0, atol=1e-4)
    np.testing.assert_allclose(right, 20.0, atol=1e-4)
    # Near the edge nothing outside the two sides' depths appears.
    band = out[20:40, 30:50]
    assert band.min() >= 5.0 - 1e-4
    assert band.max() <= 20.0 + 1e-4


def test_isolated_points_spread_but_stay_in_range():
    d = np.zeros((60, 80), np.float32)
    d[20, 20], d[22, 24], d[30, 50], d[35, 60], d[45, 30] = 7.0, 9.0, 13.0, 11.0, 8.5
    for extrapolate in (False, True):
        out = fill_in_fast(d, extrapolate=extrapolate)
        assert np.count_nonzero(out) > 20 * np.count_nonzero(d)
        filled = out[out > 0]
        assert filled.min() >= 7.0 - 1e-4
        assert filled.max() <= 13.0 + 1e-4
    # each point grows to at least its 5x5 neighbourhood, at its own depth
    out = fill_in_fast(d)
    np.testing.assert_allclose(out[33:38, 58:63], 11.0, atol=1e-5)


@pytest.mark.parametrize("extrapolate", [False, True])
def test_multiscale_spreads_small_clusters_but_drops_lone_points(extrapolate):
    d = np.zeros((60, 80), np.float32)
    for (r, c), depth in {(15, 15): 7.0, (30, 50): 13.0, (45, 25): 22.0, (40, 65): 45.0}.items():
        d[r - 2 : r + 3 : 2, c - 2 : c + 3 : 2] = depth  # 3x3 points, 2 px apart
    lone = d.copy()
    lone[5, 75] = 9.0  # far from everything
    out = fill_in_multiscale(lone, extrapolate=extrapolate)
    filled = out[out > 0]
    assert filled.min() >= 7.0 - 1e-4
    assert filled.max() <= 45.0 + 1e-4
    assert out[30, 50] == pytest.approx(13.0, abs=1e-4)
    assert out[45, 25] == pytest.approx(22.0, abs=1e-4)
    if not extrapolate:
        # the median (noise removal) erases a lone point: nothing is left near it
        assert not out[0:10, 70:80].any()
        np.testing.assert_array_equal(out, fill_in_multiscale(d))


@pytest.mark.parametrize(("name", "extrapolate", "blur"), VARIANTS, ids=VARIANT_IDS)
def test_never_invents_depth_beyond_the_input_range(name, extrapolate, blur):
    # Below ~90 m: beyond that the published unmasked bilateral of fill_in_fast
    # gives empty neighbours a visible weight (inverted depths near 0).
    d = lidar_like(270, 480, rows=64, cols=1024, max_range=80.0)
    valid = d[d > 0.1]
    lo, hi = float(valid.min()), float(valid.max())
    out = complete(name, d, extrapolate, blur)
    filled = out > 0
    assert filled.sum() > 3 * (d > 0).sum()
    if blur == "gaussian":
        # The published masked Gaussian mixes empty neighbours into the rim of
        # the filled region; judge the pixels whose 5x5 neighbourhood is filled.
        filled = cv2.erode(filled.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    vals = out[filled]
    assert vals.min() >= lo - 1e-3
    assert vals.max() <= hi + 1e-3


def test_depths_beyond_max_depth_are_clipped_away():
    d = grid((40, 50), lambda r, c: 150.0, step=2)
    for name in FUNCS:
        assert not complete(name, d).any()
    d = grid((40, 50), lambda r, c: np.where(c < 25, 60.0, 10.0), step=2)
    out = complete("fast", d, max_depth=50.0)
    assert out.max() <= 50.0
    assert out[10:30, 30:45] == pytest.approx(10.0, abs=1e-4)
    # the 60 m side was clipped to 50 m, which inverts to 0 = empty: only the
    # 10 m side's dilation can reach into it.
    assert not out[10:30, 2:15].any()


def test_nan_negative_and_tiny_depths_count_as_empty():
    base = grid((40, 50), lambda r, c: 8.0, step=3, region=(10, 30, 10, 40))
    noisy = base.copy()
    noisy[2, 2], noisy[3, 45], noisy[36, 5], noisy[37, 40] = np.nan, -5.0, 0.05, 0.1
    for name in FUNCS:
        np.testing.assert_array_equal(complete(name, noisy), complete(name, base))


def test_input_is_not_modified():
    d = lidar_like(270, 480, rows=64, cols=1024)
    before = d.copy()
    for name, extrapolate, blur in VARIANTS:
        complete(name, d, extrapolate, blur)
    np.testing.assert_array_equal(d, before)


def test_float64_input_gives_the_float32_result():
    d = lidar_like(270, 480, rows=64, cols=1024)
    np.testing.assert_array_equal(fill_in_fast(d.astype(np.float64)), fill_in_fast(d))
    np.testing.assert_array_equal(fill_in_fast(d[:, :, None]), fill_in_fast(d))


@pytest.mark.parametrize("name", list(FUNCS))
def test_extrapolation_fills_above_the_data(name):
    d = grid((60, 40), lambda r, c: 10.0 + 0.01 * c, step=2, region=(30, 50, 0, 40))
    plain = complete(name, d)
    extra = complete(name, d, extrapolate=True)
    assert not plain[:20].any()  # nothing above the data without extrapolation
    assert (extra[:20] > 0).all()  # columns extended to the top
    # constant up each column (OpenCV's bilateral rounds the first two rows'
    # corner pixels slightly differently, hence the tolerance)
    np.testing.assert_allclose(extra[0], extra[10], atol=1e-4)


def test_multiscale_top_mask_blocks_fills_above_each_column():
    d = np.zeros((60, 40), np.float32)
    d[40:58:2, 0:40:2] = 6.0  # low in the image on the left...
    d[10:58:2, 30:40:2] = 6.0  # ...and high on the right
    out = fill_in_multiscale(d)
    assert not out[:30, :15].any()
    assert (out[12:40, 32:38] > 0).all()


# -- fast == reference -------------------------------------------------------------------


@pytest.mark.parametrize(("name", "extrapolate", "blur"), VARIANTS, ids=VARIANT_IDS)
def test_fast_equals_reference_at_full_size(name, extrapolate, blur):
    d = lidar_like()
    fast, ref = FUNCS[name]
    got = fast(d, extrapolate=extrapolate, blur_type=blur)
    want = ref(d, extrapolate=extrapolate, blur_type=blur)
    assert np.count_nonzero(want) > 0.5 * want.size
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(("name", "extrapolate", "blur"), VARIANTS, ids=VARIANT_IDS)
@pytest.mark.parametrize("shift", ["top", "bottom", "both"])
def test_fast_equals_reference_when_the_band_touches_the_border(name, extrapolate, blur, shift):
    d = lidar_like(270, 480, rows=64, cols=1024)
    rows = np.flatnonzero(d.any(axis=1))
    if shift == "top":
        d = np.roll(d, -int(rows[0]), axis=0)
    elif shift == "bottom":
        d = np.roll(d, 269 - int(rows[-1]), axis=0)
    else:
        d = d[rows[0] : rows[-1] + 1]
    fast, ref = FUNCS[name]
    np.testing.assert_array_equal(
        fast(d, extrapolate=extrapolate, blur_type=blur),
        ref(d, extrapolate=extrapolate, blur_type=blur),
    )


_SPECIAL = np.array(
    [0.05, 0.1, 0.10000001, 3.0, 14.99, 15.0, 15.01, 30.0, 30.01, 55.5, 99.85, 99.95, 100.0, 150.0],
    np.float32,
)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    height=st.integers(1, 70),
    width=st.integers(1, 45),
    density=st.floats(0.0, 0.4),
    max_depth=st.sampled_from([100.0, 50.0, 80.3]),
)
def test_fast_equals_reference_on_random_maps(seed, height, width, density, max_depth):
    rng = np.random.default_rng(seed)
    d = np.zeros((height, width), np.float32)
    # a band of rows holding data, like a LiDAR's field of view
    top = int(rng.integers(0, height))
    bottom = int(rng.integers(top, height)) + 1
    hits = rng.random((bottom - top, width)) < density
    values = np.where(
        rng.random(hits.shape) < 0.2,
        rng.choice(_SPECIAL, hits.shape),
        rng.uniform(0.5, 90.0, hits.shape).astype(np.float32),
    )
    d[top:bottom][hits] = values[hits]
    if rng.random() < 0.1:
        d[rng.integers(0, height), rng.integers(0, width)] = np.nan
    for fast, ref in FUNCS.values():
        for extrapolate in (False, True):
            for blur in ("bilateral", "gaussian"):
                kw = {"extrapolate": extrapolate, "blur_type": blur, "max_depth": max_depth}
                np.testing.assert_array_equal(fast(d, **kw), ref(d, **kw))


def test_scratch_reuse_and_threads_do_not_change_results():
    a = lidar_like(270, 480, rows=64, cols=1024, seed=1)
    b = lidar_like(135, 240, rows=32, cols=512, seed=2)
    want_a = fill_in_multiscale_reference(a)
    want_b = fill_in_multiscale_reference(b)
    # alternate sizes so scratch buffers are reused at other shapes
    for _ in range(2):
        np.testing.assert_array_equal(fill_in_multiscale(a), want_a)
        np.testing.assert_array_equal(fill_in_multiscale(b), want_b)
    clear_scratch()
    np.testing.assert_array_equal(fill_in_multiscale(b), want_b)
    results: dict[int, np.ndarray] = {}

    def work(i: int) -> None:
        for _ in range(3):
            results[i] = fill_in_multiscale(a if i % 2 else b)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, got in results.items():
        np.testing.assert_array_equal(got, want_a if i % 2 else want_b)


# -- validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(10, np.float32),
        np.zeros((4, 5, 3), np.float32),
        np.zeros((4, 5), np.uint16),
        np.zeros((0, 5), np.float32),
        np.zeros((4, 5), bool),
    ],
)
@pytest.mark.parametrize("name", list(FUNCS))
def test_bad_depth_maps_raise_geometry_error(name, bad):
    with pytest.raises(GeometryError, match="depth"):
        complete(name, bad)


@pytest.mark.parametrize("name", list(FUNCS))
def test_bad_options_raise_geometry_error(name):
    d = np.zeros((4, 5), np.float32)
    with pytest.raises(GeometryError, match="blur_type"):
        complete(name, d, blur="box")
    for bad in (0.0, -1.0, float("nan"), float("inf"), 1e7, "far"):
        with pytest.raises(GeometryError, match="max_depth"):
            complete(name, d, max_depth=bad)


@pytest.mark.parametrize("name", ["fast", "multiscale"])
@pytest.mark.parametrize("extrapolate", [False, True])
@pytest.mark.parametrize("blur", ["bilateral", "gaussian"])
@pytest.mark.parametrize("value", [0.0, 0.05, 0.3, 7.25, 33.0, 99.95, 150.0])
def test_single_pixel_equals_reference(name, extrapolate, blur, value):
    fast, ref = FUNCS[name]
    d = np.full((1, 1), value, np.float32)
    got = fast(d, extrapolate=extrapolate, blur_type=blur)
    assert got.shape == (1, 1)
    np.testing.assert_array_equal(got, ref(d, extrapolate=extrapolate, blur_type=blur))
