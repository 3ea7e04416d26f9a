"""Sparse depth D_s: hand-computed pixels, z-buffer, dropped points, oracle equality."""

from __future__ import annotations

import platform

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tomd_datasets.errors import GeometryError
from tomd_datasets.geometry._zbuffer import round_half, zbuffer
from tomd_datasets.geometry.projection import (
    _project_reference,
    _round,
    project_points,
    project_to_depth,
)
from tomd_datasets.rig import Calibration, default_calibration

# LiDAR x forward / y left / z up -> camera x right / y down / z forward.
AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def simple_calib(t=(0.0, 0.0, 0.0), cx=50.0, cy=40.0, size=(100, 80), f=100.0) -> Calibration:
    """Axis-swap rig with focal length ``f`` px and principal point (cx, cy) (one-based)."""
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return Calibration(R=AXES, t=np.array(t), K=K, image_size=size)


def scan(rows=32, cols=512, seed=0) -> np.ndarray:
    """Small ray-cast OS1-like scan: ground 0.55 m below, side walls at ±3.5 m, zeros for sky."""
    rng = np.random.default_rng(seed)
    el = np.deg2rad(np.linspace(22.5, -22.5, rows))[:, None]
    az = np.deg2rad(np.arange(cols) * 360.0 / cols)[None, :]
    d = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), -1
    ).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[:, 2] < 0, -0.55 / d[:, 2], np.inf)
        t_side = np.where(np.abs(d[:, 1]) > 0, 3.5 / np.abs(d[:, 1]), np.inf)
        t_side = np.where(t_side * d[:, 2] < 2.5, t_side, np.inf)
    t = np.minimum(t_ground, t_side)
    hit = (t < 120) & (rng.random(t.shape) > 0.05)
    pts = d * np.where(hit, t, 0.0)[:, None]
    return pts.astype(np.float32)


# -- hand-computed cases ------------------------------------------------------------


def test_point_ahead_lands_on_the_principal_point_minus_offset():
    calib = simple_calib()
    d = project_to_depth(np.array([[10.0, 0.0, 0.0]], np.float32), calib)
    assert d.shape == (80, 100)
    assert d.dtype == np.float32
    # u = f*0/10 + 50 = 50 -> one-based 50 -> zero-based column 49; same for v.
    assert d[39, 49] == np.float32(10.0)
    assert np.count_nonzero(d) == 1


def test_pixel_follows_the_pinhole_model_and_depth_is_camera_z():
    calib = simple_calib()
    # 20 m ahead, 2 m to the left, 1 m up: camera (x, y, z) = (-2, -1, 20)
    d = project_to_depth(np.array([[20.0, 2.0, 1.0]]), calib)
    # u = 100 * -2 / 20 + 50 = 40 -> col 39; v = 100 * -1 / 20 + 40 = 35 -> row 34
    (row,), (col,) = np.nonzero(d)
    assert (row, col) == (34, 39)
    assert d[row, col] == np.float32(20.0)  # z', not the range sqrt(4 + 1 + 400)


def test_default_rig_point_ten_metres_ahead():
    # p' = R (10, 0, 0) + t = (-0.1815771, 0.529132, 10.0053812); K p'/z' =
    # (997.72, 612.96) -> rounded (998, 613) -> minus (1, 1).
    d = project_to_depth(np.array([[10.0, 0.0, 0.0]]), default_calibration())
    assert d.shape == (1080, 1920)
    assert np.argwhere(d).tolist() == [[612, 997]]
    assert d[612, 997] == pytest.approx(10.0053812, abs=1e-6)


def test_offset_option_shifts_the_pixel():
    calib = simple_calib()
    p = np.array([[10.0, 0.0, 0.0]])
    assert np.argwhere(project_to_depth(p, calib, offset=(0, 0))).tolist() == [[40, 50]]
    assert np.argwhere(project_to_depth(p, calib, offset=(1, 1))).tolist() == [[39, 49]]
    assert np.argwhere(project_to_depth(p, calib, offset=(3, 0))).tolist() == [[40, 47]]


def test_rounding_halves_away_from_zero_by_default():
    # cx = 50.5 puts the point exactly on a half pixel.
    calib = simple_calib(cx=50.5, cy=40.5)
    p = np.array([[10.0, 0.0, 0.0]])
    away = project_to_depth(p, calib)
    even = project_to_depth(p, calib, rounding="half_even")
    assert np.argwhere(away).tolist() == [[40, 50]]  # round(50.5) = 51, minus 1
    assert np.argwhere(even).tolist() == [[39, 49]]  # rint(50.5) = 50, minus 1


def test_negative_half_rounds_away_and_drops_out():
    # u = -0.5 exactly: MATLAB round gives -1 (outside); rint gives -0 -> column 0.
    calib = simple_calib(cx=0.5, cy=40.0)
    p = np.array([[10.0, 0.1, 0.0]])  # camera x = -0.1 -> u = 100 * -0.1/10 + 0.5 = -0.5
    assert np.count_nonzero(project_to_depth(p, calib, offset=(0, 0))) == 0
    even = project_to_depth(p, calib, offset=(0, 0), rounding="half_even")
    assert np.argwhere(even)[:, 1].tolist() == [0]


def test_duplicate_pixel_keeps_the_nearest_in_any_order():
    calib = simple_calib()
    near, far = [5.0, 0.0, 0.0], [30.0, 0.0, 0.0]
    for pts in ([near, far], [far, near], [far, near, far, far]):
        d = project_to_depth(np.array(pts), calib)
        assert d[39, 49] == np.float32(5.0)
        assert np.count_nonzero(d) == 1


def test_points_behind_or_on_the_camera_plane_are_dropped():
    calib = simple_calib()
    pts = np.array([[-10.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.001, 0.0, 0.0]])
    assert not project_to_depth(pts, calib).any()
    assert not project_points(pts, calib).valid.any()


def test_no_return_zeros_are_dropped_even_when_they_would_land_inside():
    calib = simple_calib(t=(0.0, 0.0, 1.0))  # (0,0,0) would project to the centre at z'=1
    pts = np.array([[0.0, 0.0, 0.0], [-0.0, 0.0, -0.0], [10.0, 0.0, 0.0]], np.float32)
    d = project_to_depth(pts, calib)
    assert np.count_nonzero(d) == 1
    assert d[39, 49] == np.float32(11.0)
    assert project_points(pts, calib).valid.tolist() == [False, False, True]


def test_nan_and_inf_points_are_dropped():
    calib = simple_calib()
    pts = np.array(
        [
            [np.nan, 0.0, 0.0],
            [10.0, np.nan, 0.0],
            [np.inf, 0.0, 0.0],
            [10.0, 0.0, -np.inf],
            [1e308, 1e308, 0.0],
            [10.0, 0.0, 0.0],
        ]
    )
    d = project_to_depth(pts, calib)
    assert np.argwhere(d).tolist() == [[39, 49]]
    assert np.isfinite(d).all()


def test_image_bounds_are_half_open():
    calib = simple_calib(cx=50.0, cy=40.0)
    # u_onebased = 100 * (-x_cam)/... choose camera x so that the one-based column
    # is exactly W (=100, kept: zero-based 99) and W + 1 (dropped).
    pts = np.array([[10.0, -5.0, 0.0], [10.0, -5.1, 0.0], [10.0, 4.9, 0.0], [10.0, 5.0, 0.0]])
    # columns: 50 + 50 = 100 -> 99 kept; 101 -> dropped; 50 - 49 = 1 -> 0 kept; 0 -> -1 dropped
    d = project_to_depth(pts, calib)
    assert sorted(np.argwhere(d)[:, 1].tolist()) == [0, 99]


def test_empty_cloud_gives_zero_map():
    calib = simple_calib()
    for empty in (np.zeros((0, 3), np.float32), np.zeros((0, 3))):
        d = project_to_depth(empty, calib)
        assert d.shape == (80, 100)
        assert not d.any()
    assert not _project_reference(np.zeros((0, 3)), calib).any()


def test_all_points_behind_give_zero_map():
    pts = scan()
    pts[:, 0] = -np.abs(pts[:, 0]) - 0.5
    assert not project_to_depth(pts, default_calibration()).any()


def test_image_size_override_sets_the_output_shape():
    d = project_to_depth(np.array([[10.0, 0.0, 0.0]]), simple_calib(), image_size=(60, 45))
    assert d.shape == (45, 60)
    assert d[39, 49] == np.float32(10.0)


def test_organised_cloud_equals_flattened():
    pts = scan(16, 256)
    calib = default_calibration()
    organised = pts.reshape(16, 256, 3)
    np.testing.assert_array_equal(project_to_depth(organised, calib), project_to_depth(pts, calib))


def test_project_points_agrees_with_the_map():
    pts = scan()
    calib = default_calibration()
    d = project_to_depth(pts, calib)
    proj = project_points(pts, calib)
    u, v, z = proj.u[proj.valid], proj.v[proj.valid], proj.z[proj.valid]
    assert (u >= 0).all()
    assert (u < 1920).all()
    assert (v >= 0).all()
    assert (v < 1080).all()
    # Every valid point's pixel holds a depth no farther than the point itself,
    # and every filled pixel is some point's depth.
    assert (d[v, u] <= z.astype(np.float32)).all()
    assert np.count_nonzero(d) == len(np.unique(v * 1920 + u))
    assert (proj.u[~proj.valid] == -1).all()


# -- oracle equality ---------------------------------------------------------------------


@pytest.mark.parametrize("rounding", ["half_away", "half_even"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fast_equals_reference_on_a_realistic_scan(rounding, dtype):
    pts = scan(64, 1024).astype(dtype)
    calib = default_calibration()
    fast = project_to_depth(pts, calib, rounding=rounding)
    ref = _project_reference(pts, calib, rounding=rounding)
    assert np.count_nonzero(ref) > 5000
    np.testing.assert_array_equal(fast, ref)


def test_fast_equals_reference_on_a_scaled_calibration():
    pts = scan(32, 512, seed=3)
    calib = default_calibration().scaled(480, 270)
    np.testing.assert_array_equal(project_to_depth(pts, calib), _project_reference(pts, calib))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(0, 400),
    offset=st.sampled_from([(0, 0), (1, 1), (2, 0)]),
    rounding=st.sampled_from(["half_away", "half_even"]),
)
def test_fast_equals_reference_on_random_clouds(seed, n, offset, rounding):
    rng = np.random.default_rng(seed)
    calib = simple_calib(cx=20.5, cy=15.0, size=(40, 30), f=30.0)
    pts = rng.uniform(-20, 20, (n, 3))
    # Quantise so that duplicates and exact half pixels are common.
    pts = np.round(pts * 4) / 4
    kinds = rng.random(n)
    pts[kinds < 0.05] = 0.0
    pts[(kinds >= 0.05) & (kinds < 0.08), 1] = np.nan
    fast = project_to_depth(pts, calib, offset=offset, rounding=rounding)
    ref = _project_reference(pts, calib, offset=offset, rounding=rounding)
    np.testing.assert_array_equal(fast, ref)


# -- validation ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((5, 4), np.float32),
        np.zeros((3,), np.float32),
        np.zeros((5, 3), np.int32),
        np.zeros(5, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")]),
        np.array([["a", "b", "c"]]),
    ],
)
def test_bad_clouds_raise_geometry_error(bad):
    with pytest.raises(GeometryError, match="points"):
        project_to_depth(bad, simple_calib())


def test_bad_arguments_raise_geometry_error():
    p = np.zeros((1, 3))
    with pytest.raises(GeometryError, match="Calibration"):
        project_to_depth(p, "calib")  # type: ignore[arg-type]
    with pytest.raises(GeometryError, match="rounding"):
        project_to_depth(p, simple_calib(), rounding="up")  # type: ignore[arg-type]
    with pytest.raises(GeometryError, match="image_size"):
        project_to_depth(p, simple_calib(), image_size=(0, 10))
    with pytest.raises(GeometryError, match="offset"):
        project_to_depth(p, simple_calib(), offset=(1.5, 1))  # type: ignore[arg-type]
    with pytest.raises(GeometryError, match="4"):
        project_to_depth(np.zeros((2, 4)), simple_calib())


# -- the fast path's own pieces -----------------------------------------------------------


@pytest.mark.parametrize("rounding", ["half_away", "half_even"])
def test_fast_rounding_gives_the_reference_integers(rounding):
    halves = [0.49999999999999994, 0.5, 1.5, 2.5, -0.5, -1.5, -2.5, -0.49999999999999994]
    large = [2.0**52 - 0.5, 2.0**52, -(2.0**52) + 0.5, 1919.5, 1079.5, 1e300, -1e300]
    edges = np.array([*halves, 0.0, -0.0, *large])
    rng = np.random.default_rng(7)
    a = np.concatenate(
        [edges, rng.uniform(-3000, 3000, 5000), np.round(rng.normal(0, 9, 999) * 2) / 2]
    )
    fast = np.array([round_half(x, rounding == "half_away") for x in a])
    np.testing.assert_array_equal(fast, _round(a.copy(), rounding))


def test_the_kernel_has_no_fused_multiply_add():
    """An FMA rounds once where the reference rounds twice: the maps would differ.

    Compiled afresh (the cached kernel keeps no assembly), with the kernel's flags.
    """
    from numba import njit

    fresh = njit(nogil=True)(zbuffer.py_func)
    calib, w, h = default_calibration(), 64, 48
    for dtype in (np.float32, np.float64):
        buf = np.zeros(w * h, dtype=np.int32)
        pts = scan(4, 64).astype(dtype)
        args = (calib.R, calib.t, calib.K, 1, 1, w, h, True, buf, np.empty(len(pts), np.int64))
        fresh(pts, *args)
    assert len(fresh.signatures) == 2
    arm = platform.machine().lower() in ("aarch64", "arm64")
    divide, fused = ("fdiv", ("fmadd", "fmsub", "fnmadd", "fnmsub")) if arm else ("divsd", FMA_X86)
    for sig in fresh.signatures:
        asm = fresh.inspect_asm(sig).lower()
        assert divide in asm  # the kernel's own machine code
        assert not [op for op in fused if op in asm]


FMA_X86 = ("vfmadd", "vfmsub", "vfnmadd", "vfnmsub")


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300))
def test_fast_equals_reference_with_a_skewed_k_and_extreme_points(seed, n):
    rng = np.random.default_rng(seed)
    calib = simple_calib(cx=20.5, cy=15.0, size=(40, 30), f=30.0)
    K = calib.K.copy()
    K[0, 1] = 0.75  # skew: u depends on y' too
    skewed = Calibration(R=calib.R, t=np.array([0.1, -0.2, 0.05]), K=K, image_size=(40, 30))
    pts = np.round(rng.uniform(-20, 20, (n, 3)) * 4) / 4
    kinds = rng.random(n)
    pts[kinds < 0.05] = 0.0
    pts[(kinds >= 0.05) & (kinds < 0.1), 0] = 1e300  # overflows to inf in the products
    pts[(kinds >= 0.1) & (kinds < 0.13), 2] = -np.inf
    for c in (skewed, calib):
        fast = project_to_depth(pts, c)
        with np.errstate(over="ignore"):  # the reference casts z' = 1e300 to float32 inf
            ref = _project_reference(pts, c)
        np.testing.assert_array_equal(fast.view(np.int32), ref.view(np.int32))
