"""The ZED X camera model: exposure limits, noise, Bayer, ISP, blur, glare."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tomd_datasets.synth._camera import (
    CameraModel,
    auto_exposure,
    develop,
    fixed_pattern,
    flat_patch_snr,
    motion_kernel,
    veiling_glare,
)
from tomd_datasets.synth._noise import rng_for

CAM = CameraModel()
ONES = np.ones((36, 64), np.float32)


def _flat(cd_m2: float, rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    return np.broadcast_to(np.float32(cd_m2) * np.asarray(rgb, np.float32), (36, 64, 3)).copy()


def test_exposure_uses_time_then_analogue_then_digital_gain() -> None:
    bright = auto_exposure(np.full(10, 5000.0), CAM)
    assert CAM.exposure_min_s <= bright.time_s < CAM.exposure_max_s
    assert bright.analog_gain == 1.0
    assert bright.digital_gain == 1.0
    dim = auto_exposure(np.full(10, 2.0), CAM)
    assert dim.time_s == pytest.approx(CAM.exposure_max_s)
    assert 1.0 < dim.analog_gain <= CAM.analog_gain_max
    cam = dataclasses.replace(CAM, digital_gain_max=4.0)
    darker = auto_exposure(np.full(10, 0.3), cam)
    assert darker.analog_gain == pytest.approx(cam.analog_gain_max)
    assert darker.digital_gain > 1.0
    dark = auto_exposure(np.full(10, 1e-3), cam)
    assert dark.underexposed
    assert not darker.underexposed
    assert dark.gain == pytest.approx(cam.analog_gain_max * cam.digital_gain_max)


def test_frame_rate_bounds_the_exposure() -> None:
    slow = dataclasses.replace(CAM, frame_rate_hz=15.0)
    fast = dataclasses.replace(CAM, frame_rate_hz=60.0)
    lum = np.full(10, 0.5)
    assert auto_exposure(lum, slow).time_s == pytest.approx(1 / 15)
    assert auto_exposure(lum, fast).time_s == pytest.approx(1 / 60)
    assert auto_exposure(lum, fast).gain > auto_exposure(lum, slow).gain


def test_noise_free_develop_follows_the_photometry() -> None:
    # 18 % of full scale in linear light → sRGB 118 (0.18 → 0.4614 → 117.7).
    expo = auto_exposure(np.full(10, 100.0), dataclasses.replace(CAM, ae_gamma=1.0))
    cd = 0.18 / (CAM.electrons_per_cd_m2_s * expo.time_s * expo.gain / CAM.full_well_e)
    img = develop(_flat(cd), expo, CAM, vignette=ONES, pattern=None, rng=None)
    assert abs(int(np.median(img)) - 118) <= 2
    # Twice the light, twice the linear value (below saturation).
    img2 = develop(_flat(2 * cd), expo, CAM, vignette=ONES, pattern=None, rng=None)
    lin = ((np.median(img2) / 255 + 0.055) / 1.055) ** 2.4
    assert lin == pytest.approx(0.36, rel=0.05)


def test_bayer_keeps_colours() -> None:
    expo = auto_exposure(np.full(10, 100.0), CAM)
    for ch in range(3):
        rgb = [0.02, 0.02, 0.02]
        rgb[ch] = 1.0
        img = develop(_flat(60.0, tuple(rgb)), expo, CAM, vignette=ONES, pattern=None, rng=None)
        centre = img[10:-10, 10:-10].reshape(-1, 3).mean(axis=0)
        assert int(np.argmax(centre)) == ch
        assert centre[ch] > 3 * np.delete(centre, ch).max()


def test_snr_falls_with_light_and_the_sensor_runs_out_of_gain() -> None:
    lux = [1.0, 10.0, 100.0, 1000.0]
    raw = [flat_patch_snr(v, CAM, isp_denoise=False)[0] for v in lux]
    assert raw == sorted(raw)
    assert raw[-1] > 4 * raw[0]
    _, expo_dark = flat_patch_snr(0.3, CAM)
    assert expo_dark.underexposed
    # The ISP's denoising raises the recorded SNR at high gain.
    assert flat_patch_snr(1.0, CAM)[0] > 1.5 * raw[0]


def test_block_averaging_lowers_noise_of_small_images() -> None:
    resized = dataclasses.replace(CAM, noise_block_px=None)  # the full frame, resized
    small = flat_patch_snr(10.0, resized, size=(320, 180), isp_denoise=False)[0]
    full_res_noise = dataclasses.replace(CAM, noise_block_px=1.0)
    native = flat_patch_snr(10.0, full_res_noise, size=(320, 180), isp_denoise=False)[0]
    assert small > 2.5 * native


def test_isp_denoise_wipes_low_contrast_texture_at_high_gain() -> None:
    # Fine stripes of ±8 % contrast: kept at base gain, flattened at high gain.
    x = np.arange(64)
    tex = (1.0 + 0.08 * np.sign(np.sin(x * math.pi / 2)))[None, :, None].astype(np.float32)
    cam = dataclasses.replace(CAM, noise_block_px=1.0)

    def contrast(cd: float, denoise: bool) -> float:
        lum = _flat(cd) * tex
        expo = auto_exposure(lum[..., 1], cam)
        rng = rng_for(0, "test/tex", int(cd * 100))
        img = develop(lum, expo, cam, vignette=ONES, pattern=None, rng=rng, isp_denoise=denoise)
        g = img[4:-4, 4:-4, 1].astype(float).mean(axis=0)
        return float(np.corrcoef(g, tex[0, 4:-4, 0])[0, 1])

    assert contrast(500.0, True) > 0.9  # bright: the texture survives the ISP
    assert contrast(1.0, False) > 0.8  # dim: visible through the noise before the ISP...
    assert contrast(1.0, True) < contrast(1.0, False) - 0.3  # ...and mostly gone after it


def test_highlights_clip_and_lose_colour() -> None:
    expo = auto_exposure(np.full(10, 100.0), CAM)
    sat = develop(_flat(3000.0, (1.0, 0.8, 0.5)), expo, CAM, vignette=ONES, pattern=None, rng=None)
    ok = develop(_flat(30.0, (1.0, 0.8, 0.5)), expo, CAM, vignette=ONES, pattern=None, rng=None)
    assert sat.min() == 255  # every channel clipped: the colour is gone
    assert ok[..., 0].mean() > ok[..., 2].mean() + 15


def test_fixed_pattern_is_fixed_per_camera() -> None:
    cam = dataclasses.replace(CAM, noise_block_px=None)
    a = fixed_pattern(0, "left", (64, 36), cam)
    b = fixed_pattern(0, "left", (64, 36), cam)
    c = fixed_pattern(0, "right", (64, 36), cam)
    assert a is b
    assert not np.array_equal(a.prnu, c.prnu)
    assert 0.5 * CAM.prnu / 30 < float(a.prnu.std()) < 2 * CAM.prnu / 30  # block of 30×30


def test_motion_kernel_and_glare() -> None:
    assert motion_kernel(0.2, 0.1) is None
    k = motion_kernel(6.0, 0.0)
    assert k is not None
    assert float(k.sum()) == pytest.approx(1.0)
    cols = np.flatnonzero(k.sum(axis=0) > 1e-3)
    assert 6 <= cols.max() - cols.min() <= 8
    assert np.allclose(k.sum(axis=1)[np.arange(k.shape[0]) != k.shape[0] // 2], 0.0)
    v10 = veiling_glare(100.0, 50_000.0, 10.0, CAM)
    v20 = veiling_glare(100.0, 50_000.0, 20.0, CAM)
    assert v10 - CAM.flare * 100 == pytest.approx(4 * (v20 - CAM.flare * 100))
    assert veiling_glare(100.0, 0.0, 10.0, CAM) == pytest.approx(CAM.flare * 100)
