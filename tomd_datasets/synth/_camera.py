"""A physically based model of the TOMD rig's camera (ZED X) and its image pipeline.

The renderer gives scene radiance in cd/m² per colour channel (linear sRGB
primaries). This module turns it into the 8-bit sRGB image the rig would have
recorded:

1. **optics**: sensor-plane illuminance ``E = π T L / (4 N²)`` (lux), the
   lens's fall-off (the camera's vignette), veiling glare (a fraction of the
   image's mean, plus the Stiles–Holladay veil of the sun when it is near the
   view);
2. **motion blur**: a line kernel as long as the image moves during the
   exposure (the robot's rotation and vibration, from the synthesised drive);
3. **sensor**: a Bayer (RGGB) sensor; electrons = E · t · responsivity per
   channel, with photo-response non-uniformity, dark current with its
   non-uniformity, Poisson shot noise, read noise, temporal row noise and
   column fixed-pattern noise; the full well clips;
4. **readout**: analogue gain, a 10-bit ADC with a black pedestal, then
   digital gain on the quantised code;
5. **ISP**: black level (the signal stays signed, so averaging does not bias
   dark noise), demosaic, grey-world auto white balance, an edge-preserving
   denoiser keyed to the noise at the frame's gain (the SDK's ``denoising``
   level), the sRGB curve.

Auto-exposure aims the metered log-mean luminance at its target: it
compensates the full change in light, with exposure time first (28 µs to
30 ms), then analogue gain (1–16 dB), then digital gain (1–256×); past that
the picture is underexposed.

Every parameter of :class:`CameraModel` says where its value comes from: the
ZED X's own defaults in Stereolabs' ``zed-ros2-wrapper``
(``zed_wrapper/config/zedx.yaml`` and ``common_stereo.yaml``), its datasheet,
or, where no public figure exists, a value *typical* of its sensor class (a
3 µm global-shutter pixel, onsemi AR0234) with the argument for it. None is
tuned against what a model trained on the images scores.

**Image size.** The reference is the full-resolution frame, 1920 photosites
across (TOMD stores the sensor's 1920×1200 as 1920×1080). An image W pixels
wide is that frame resized (area average) by ``s = 1920 / W``, and its noise
is what the resize leaves: at ``s ≤ 1`` the sensor is simulated photosite by
photosite (a real Bayer mosaic, demosaiced); at ``s > 1`` each channel of an
image pixel is drawn directly as the mean of the ~s²/4 (red, blue) or ~s²/2
(green) photosites the resize averages, with the variance and neighbour
correlation the bilinear demosaic followed by the area resize gives
(:func:`._sensor._resize_noise`, measured once per ``s`` on white noise), so no
mosaic is laid at the written resolution. The ISP's kernels are given in
full-resolution photosites and shrink by ``s``; the sRGB curve, which the full
frame applies before the resize, is applied through its expectation over the
full-resolution noise (:func:`._isp._encode_lut`), so dark noisy images keep the
mean level the resized full frame has.

The pieces: :mod:`._camera_model` (the parameters, auto-exposure), :mod:`._sensor`
(fixed patterns, noise, readout, demosaic) and :mod:`._isp` (white balance,
denoising, sRGB); this module puts them together (:func:`develop`) with the
optics (veiling glare, motion blur).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._camera_model import CameraModel, Exposure, auto_exposure
from tomd_datasets.synth._isp import (
    denoise,
    encode,
    encode_noisy,
    planckian_rgb,
    white_balance_gains,
)
from tomd_datasets.synth._noise import F32, rng_for
from tomd_datasets.synth._sensor import (
    DEMOSAIC_VAR,
    FixedPattern,
    fixed_pattern,
    sensor_blocks,
    sensor_mosaic,
)

__all__ = [
    "CameraModel",
    "Exposure",
    "FixedPattern",
    "auto_exposure",
    "develop",
    "fixed_pattern",
    "flat_patch_snr",
    "motion_kernel",
    "planckian_rgb",
    "veiling_glare",
    "white_balance_gains",
]


def veiling_glare(
    mean_cd_m2: float, sun_lux_at_lens: float, sun_angle_deg: float, model: CameraModel
) -> float:
    """Uniform veiling luminance (cd/m²) added over the image by lens flare and the sun."""
    veil = model.flare * mean_cd_m2
    if sun_lux_at_lens > 0:
        veil += model.sun_glare_k * sun_lux_at_lens / max(sun_angle_deg, 2.0) ** 2
    return float(veil)


def motion_kernel(du: float, dv: float) -> F32 | None:
    """A normalised line kernel for an image motion of (du, dv) pixels; None when < 0.5 px."""
    length = math.hypot(du, dv)
    if length < 0.5:
        return None
    r = math.ceil(length / 2) + 1
    size = 2 * r + 1
    k = np.zeros((size, size), np.float32)
    steps = max(2, math.ceil(length * 4))
    for s in np.linspace(-0.5, 0.5, steps):
        x, y = r + s * du, r + s * dv
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    k /= k.sum()
    return k


#: Bayer RGGB: which channel each site of a 2×2 cell samples.


def develop(
    radiance: F32,
    expo: Exposure,
    model: CameraModel,
    *,
    vignette: F32,
    pattern: FixedPattern | None,
    rng: np.random.Generator | None,
    veil_cd_m2: float = 0.0,
    blur: F32 | None = None,
    isp_denoise: bool = True,
) -> npt.NDArray[np.uint8]:
    """Scene radiance (H, W, 3) in cd/m² → the 8-bit sRGB image the camera records.

    The image stands for the full-resolution frame resized to (W, H) (see the
    module's notes). ``rng=None`` (and ``pattern=None``) develops without
    noise, for tests; ``isp_denoise=False`` skips the ISP's noise reduction
    (to measure raw noise). ``pattern`` must be :func:`fixed_pattern` at this size.
    """
    w = radiance.shape[1]
    s = model.photosites_per_pixel(w)
    # Optics: veil, then lens fall-off.
    lum: F32 = (radiance + np.float32(veil_cd_m2)) * vignette[..., None]
    if blur is not None:
        lum = cv2.filter2D(lum, -1, blur, borderType=cv2.BORDER_REFLECT).astype(np.float32)
    # Mean electrons per photosite of each channel.
    k = model.electrons_per_cd_m2_s * expo.time_s
    e: F32 = lum * (np.float32(k) * np.asarray(model.cfa_balance, np.float32))
    dark = np.float32(model.dark_current_e_s * expo.time_s)
    read_e = math.hypot(
        model.read_noise_at(expo.analog_gain), model.e_per_dn / expo.analog_gain / math.sqrt(12.0)
    )
    to_lin = expo.gain / model.full_well_e  # electrons → linear (1 = white)
    noisy = rng is not None
    if s <= 1.0:
        lin = sensor_mosaic(e, dark, expo, model, pattern, rng)
        mu = sigma = None
    else:
        lin, mu, sigma = sensor_blocks(e, dark, read_e, expo, model, pattern, rng, s)
    gains = white_balance_gains(lin.reshape(-1, 3).mean(axis=0), model).astype(np.float32)
    lin *= gains
    denoised = noisy and isp_denoise and model.denoising > 0
    if denoised:
        # The noise the ISP expects at this gain: a full-resolution, demosaiced
        # pixel at the AE's target level.
        e_key = model.ae_key / to_lin
        var = e_key + float(dark) + read_e**2 + model.row_noise_e**2 + model.column_fpn_e**2
        sigma_n = math.sqrt(var * DEMOSAIC_VAR[1]) * to_lin
        lin = denoise(lin, sigma_n, model, s)
    if mu is not None and sigma is not None and noisy and not denoised:
        # The sRGB curve bends the full-resolution noise before the resize averages it.
        return encode_noisy(lin, mu * gains, sigma * gains)
    return encode(lin)


def flat_patch_snr(
    lux: float,
    model: CameraModel,
    *,
    albedo: float = 0.18,
    size: tuple[int, int] = (320, 180),
    seed: int = 0,
    isp_denoise: bool = True,
) -> tuple[float, Exposure]:
    """Image SNR (mean / sd of the 8-bit green channel) of a grey card under ``lux``.

    The card fills the view, so the AE meters it; with ``isp_denoise`` the ISP's
    noise reduction runs (the recorded image), without it the SNR is the
    sensor's. The image is the full frame resized to ``size``. Returns (SNR, exposure).
    """
    w, h = size
    lum = np.full((h, w, 3), albedo * lux / math.pi, np.float32)
    expo = auto_exposure(lum[..., 1], model)
    rng = rng_for(seed, "camera/snr", int(lux * 100))
    pattern = fixed_pattern(seed, "snr", size, model)
    flat = np.ones((h, w), np.float32)
    img = develop(
        lum, expo, model, vignette=flat, pattern=pattern, rng=rng, isp_denoise=isp_denoise
    )
    g = img[8:-8, 8:-8, 1].astype(np.float64)
    sd = float(g.std())
    return (float(g.mean()) / sd if sd > 0 else float("inf")), expo
