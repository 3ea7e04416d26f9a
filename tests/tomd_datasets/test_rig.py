from __future__ import annotations

import json

import numpy as np
import pytest

from tomd_datasets.errors import CalibrationError
from tomd_datasets.rig import (
    Calibration,
    default_calibration,
    load_calibration,
    parse_calibration,
    scale_intrinsics,
)

R = default_calibration().R
T = default_calibration().t
K = default_calibration().K


def test_default_is_the_published_rig():
    c = default_calibration()
    assert c.image_size == (1920, 1080)
    assert c.K[0, 0] == 826.947
    assert c.K[1, 2] == 573.967
    assert c.t.tolist() == [-0.0902282, 0.12678, 0.0139012]
    assert c.R[0, 1] == -0.999751
    # LiDAR forward (x) maps to camera forward (z)
    p_cam = c.R @ np.array([1.0, 0, 0])
    assert p_cam[2] > 0.99


def test_release_text_form_round_trips(tmp_path):
    c = default_calibration()
    p = tmp_path / "calibration.txt"
    p.write_text(c.to_text())
    assert load_calibration(p) == c


def test_labelled_text_variants():
    text = f"""
    # exported by the rig team
    Rotation: [{R[0, 0]}, {R[0, 1]}, {R[0, 2]};
               {R[1, 0]}, {R[1, 1]}, {R[1, 2]};
               {R[2, 0]}, {R[2, 1]}, {R[2, 2]}]
    Translation = ({T[0]}, {T[1]}, {T[2]})
    camera_matrix: {" ".join(str(v) for v in K.ravel())}
    D: 0 0 0 0 0
    """
    c = parse_calibration(text)
    np.testing.assert_array_equal(c.R, R)
    np.testing.assert_array_equal(c.t, T)
    np.testing.assert_array_equal(c.K, K)


def test_json_like_form_with_single_quotes():
    text = f"{{'R': {R.tolist()}, 't': {T.tolist()}, 'K': {K.tolist()}}}"
    assert parse_calibration(text) == default_calibration()


def test_json_and_yaml_files(tmp_path):
    c = default_calibration().scaled(640, 360)
    pj = tmp_path / "c.json"
    pj.write_text(json.dumps(c.to_dict()))
    assert load_calibration(pj) == c
    import yaml

    py = tmp_path / "c.yaml"
    py.write_text(yaml.safe_dump(c.to_dict()))
    assert load_calibration(py) == c


def test_orfd_calib_file(tmp_path):
    p = tmp_path / "1623212.txt"
    p.write_text(
        "cam_K: " + " ".join(map(str, K.ravel())) + "\n"
        "cam_RT: " + " ".join(["1", "0", "0", "0"] * 4) + "\n"
        "lidar_R: " + " ".join(map(str, R.ravel())) + "\n"
        "lidar_T: " + " ".join(map(str, T)) + "\n"
    )
    assert load_calibration(p) == default_calibration()


def test_non_orthonormal_rotation_is_refused():
    bad = R.copy()
    bad[0, 0] += 0.05
    with pytest.raises(CalibrationError, match="R is not orthonormal"):
        Calibration(R=bad, t=T, K=K)


def test_reflection_is_refused():
    with pytest.raises(CalibrationError, match="reflection"):
        Calibration(R=R @ np.diag([1.0, 1.0, -1.0]), t=T, K=K)


@pytest.mark.parametrize(
    ("k", "match"),
    [
        (np.array([[826.9, 0, 1012.7], [5.0, 737.3, 574.0], [0, 0, 1]]), "upper-triangular"),
        (np.array([[-826.9, 0, 1012.7], [0, 737.3, 574.0], [0, 0, 1]]), "non-positive focal"),
        (np.array([[826.9, 0, 1012.7], [0, 737.3, 574.0], [0, 0, 2]]), r"K\[2, 2\] must be 1"),
    ],
)
def test_bad_intrinsics(k, match):
    with pytest.raises(CalibrationError, match=match):
        Calibration(R=R, t=T, K=k)


def test_image_size_that_disagrees_with_k():
    with pytest.raises(CalibrationError, match="principal point .* outside a 640x360 image"):
        Calibration(R=R, t=T, K=K, image_size=(640, 360))
    c = default_calibration()
    with pytest.raises(
        CalibrationError, match="image is 640x360 but the calibration's K is for 1920x1080"
    ):
        c.check_image_size(640, 360)
    c.check_image_size(1920, 1080)


def test_missing_and_miscounted_keys_name_the_source():
    with pytest.raises(CalibrationError, match=r"calib.txt: no t found"):
        parse_calibration(
            f"R: {' '.join(map(str, R.ravel()))}\nK: {' '.join(map(str, K.ravel()))}",
            source="calib.txt",
        )
    with pytest.raises(CalibrationError, match=r"x: R has 8 numbers, expected 9"):
        parse_calibration(
            f"R: {' '.join(map(str, R.ravel()[:8]))}\nt: 0 0 0\nK: {' '.join(map(str, K.ravel()))}",
            source="x",
        )
    with pytest.raises(CalibrationError, match="appears twice"):
        parse_calibration(
            "R: 1 0 0 0 1 0 0 0 1\nR: 1 0 0 0 1 0 0 0 1\nt: 0 0 0\nK: 1 0 1 0 1 1 0 0 1"
        )


def test_unreadable_files(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read calibration"):
        load_calibration(tmp_path / "nope.txt")
    p = tmp_path / "bin.txt"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError, match="not UTF-8"):
        load_calibration(p)


def test_scale_intrinsics_keeps_pixel_edges():
    # halving: pixel edges scale, so with a one-based origin cx' = (cx - 0.5) / 2 + 0.5
    k2 = scale_intrinsics(K, (1920, 1080), (960, 540))
    assert k2[0, 0] == pytest.approx(826.947 / 2)
    assert k2[1, 1] == pytest.approx(737.323 / 2)
    assert k2[0, 2] == pytest.approx((1012.73 - 0.5) / 2 + 0.5)
    assert k2[1, 2] == pytest.approx((573.967 - 0.5) / 2 + 0.5)
    # zero-based origin: cx' = (cx + 0.5) s - 0.5
    k0 = scale_intrinsics(K, (1920, 1080), (960, 540), pixel_origin=0.0)
    assert k0[0, 2] == pytest.approx((1012.73 + 0.5) / 2 - 0.5)
    # identity and round trip
    np.testing.assert_allclose(scale_intrinsics(K, (1920, 1080), (1920, 1080)), K)
    back = scale_intrinsics(k2, (960, 540), (1920, 1080))
    np.testing.assert_allclose(back, K, atol=1e-9)


def test_scaled_calibration_projects_the_same_ray_to_the_scaled_pixel():
    c = default_calibration()
    s = c.scaled(480, 270)
    p = np.array([0.3, -0.2, 5.0])  # a point in the camera frame
    u_full = c.K @ p / p[2]
    u_small = s.K @ p / p[2]
    # the same point, in pixel-edge coordinates (one-based origin -> subtract 0.5)
    assert (u_small[0] - 0.5) == pytest.approx((u_full[0] - 0.5) / 4)
    assert (u_small[1] - 0.5) == pytest.approx((u_full[1] - 0.5) / 4)


def test_scale_rejects_bad_sizes():
    with pytest.raises(CalibrationError):
        scale_intrinsics(K, (0, 1080), (10, 10))
    with pytest.raises(CalibrationError):
        scale_intrinsics(np.eye(2), (10, 10), (5, 5))
