"""The camera's sensor: fixed patterns, noise, readout and demosaic (see :mod:`._camera`).

At ``s ≤ 1`` photosites per image pixel the sensor is simulated photosite by
photosite (:func:`sensor_mosaic`); at ``s > 1`` each channel of an image pixel
is drawn as the mean of the photosites the resize averages (:func:`sensor_blocks`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._camera_model import CameraModel, Exposure
from tomd_datasets.synth._noise import F32, rng_for

__all__ = ["DEMOSAIC_VAR", "FixedPattern", "fixed_pattern", "sensor_blocks", "sensor_mosaic"]

#: Share of a channel's photosites in a Bayer RGGB cell.
_BAYER_SHARE = np.array([0.25, 0.5, 0.25])
#: Mean over the four Bayer phases of the bilinear demosaic's Σw² per output
#: pixel (red/blue: 1, ½, ½, ¼; green: 1, 1, ¼, ¼): the per-pixel noise variance
#: of a demosaiced full frame relative to one photosite's.
DEMOSAIC_VAR = np.array([0.5625, 0.625, 0.5625])

_BAYER = np.array([[0, 1], [1, 2]], np.intp)
#: Offset that keeps the signed, black-subtracted mosaic in uint16 for OpenCV's demosaic.
_RAW_OFFSET = 1 << 14


@dataclass(frozen=True)
class FixedPattern:
    """A sensor's fixed patterns at one image size, per channel.

    At ``s > 1`` each value is the resize's average over the photosites an
    image pixel covers (so its spread shrinks with the image).
    """

    prnu: F32  # (H, W, 3) multiplicative gain
    dsnu: F32  # (H, W, 3) multiplicative on the dark signal
    column: F32  # (W, 3) offsets in e⁻ (per photosite)


@functools.lru_cache(maxsize=8)
def fixed_pattern(seed: int, which: str, size: tuple[int, int], model: CameraModel) -> FixedPattern:
    """Fixed patterns of camera ``which`` of world ``seed`` at image ``size`` (W, H)."""
    w, h = size
    s = model.photosites_per_pixel(w)
    rng = rng_for(seed, f"camera/fpn/{which}", w, h)
    sd2, a, sd1 = _noise_scales(s)
    z = _correlate(rng.standard_normal((h, w, 3), dtype=np.float32), a) * sd2
    prnu = 1.0 + np.float32(model.prnu) * z
    z = _correlate(rng.standard_normal((h, w, 3), dtype=np.float32), a) * sd2
    dsnu = 1.0 + np.float32(model.dsnu_fraction) * z
    col = _line_noise(rng.standard_normal((w, 2), dtype=np.float32), sd1, s)
    return FixedPattern(
        prnu=prnu.astype(np.float32),
        dsnu=dsnu.astype(np.float32),
        column=(np.float32(model.column_fpn_e) * col).astype(np.float32),
    )


@functools.lru_cache(maxsize=64)
def _resize_noise(s: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Variance factor κ and lag-1 correlation ρ, per channel, of white photosite noise
    after the bilinear demosaic and an area resize by ``s`` (> 1).

    κ is the variance of an image pixel's channel over σ²/n (n = s²/4, s²/2,
    s²/4 photosites averaged); both are measured on a white-noise mosaic with
    the very operations the full frame goes through (fixed seed, so
    deterministic). Past s = 8 the border effects that make κ < 1 and ρ > 0
    fall as 1/s.
    """
    s_sim = min(s, 8.0)
    nb = 96
    n_px = round(nb * s_sim)
    z = np.random.default_rng(0x5EED).standard_normal((n_px, n_px))
    raw = np.clip(np.rint(z * 256.0 + 32768.0), 0, 65535).astype(np.uint16)
    rgb = cv2.cvtColor(raw, cv2.COLOR_BayerBG2RGB).astype(np.float32)
    small = cv2.resize(rgb, (nb, nb), interpolation=cv2.INTER_AREA)[2:-2, 2:-2].astype(np.float64)
    d = small - small.mean(axis=(0, 1))
    var = d.var(axis=(0, 1))
    kappa = var / 256.0**2 * (s_sim * s_sim * _BAYER_SHARE)
    rx = (d[:, 1:] * d[:, :-1]).mean(axis=(0, 1)) / var
    ry = (d[1:] * d[:-1]).mean(axis=(0, 1)) / var
    rho = 0.5 * (rx + ry)
    if s > s_sim:
        kappa = 1.0 - (1.0 - kappa) * s_sim / s
        rho = rho * s_sim / s
    return kappa, np.clip(rho, 0.0, 0.6)


def _noise_scales(s: float) -> tuple[F32, tuple[float, float, float], F32]:
    """For an image at ``s`` photosites per pixel: the sd of a pixel's channel per unit
    photosite sd (white noise), the correlation kernel taps, and the sd of a
    whole row/column's noise per unit photosite-row sd (R, G, B)."""
    if s <= 1.0:
        one = np.ones(3, np.float32)
        return one, (0.0, 0.0, 0.0), one
    kappa, rho = _resize_noise(round(s, 4))
    n = s * s * _BAYER_SHARE
    sd2 = np.sqrt(kappa / n).astype(np.float32)
    # A separable [a, 1, a] kernel gives lag-1 correlation 2a / (1 + 2a²).
    taps = tuple(
        float((1.0 - math.sqrt(1.0 - 2.0 * r * r)) / (2.0 * r)) if r > 0.01 else 0.0 for r in rho
    )
    # One row (or column) of photosites is common to all photosites of that
    # channel in it: ~s/2 such lines per pixel for red and blue; green lies on
    # every line. The 1-D part of κ is its square root.
    sd1 = np.sqrt(np.sqrt(kappa) * 2.0 / s).astype(np.float32)
    return sd2, (taps[0], taps[1], taps[2]), sd1


def _correlate(z: F32, taps: tuple[float, float, float]) -> F32:
    """Give unit white noise (H, W, 3) each channel's lag-1 correlation, keeping unit variance."""
    for c, a in enumerate(taps):
        if a <= 0.0:
            continue
        k = np.array([a, 1.0, a], np.float32) / np.float32(math.sqrt(1.0 + 2.0 * a * a))
        z[..., c] = cv2.sepFilter2D(z[..., c], -1, k, k, borderType=cv2.BORDER_REFLECT)
    return z


def _line_noise(u: F32, sd1: F32, s: float) -> F32:
    """Per-line noise (n, 3) from two unit draws per line (n, 2): even and odd photosite
    lines (red on even, blue on odd, green on both)."""
    if s <= 1.0:
        out: F32 = np.repeat(u[:, :1], 3, axis=1)
        return out
    out = np.empty((u.shape[0], 3), np.float32)
    out[:, 0] = u[:, 0] * sd1[0]
    out[:, 1] = (u[:, 0] + u[:, 1]) * np.float32(0.5) * sd1[1]
    out[:, 2] = u[:, 1] * sd1[2]
    return out


def _mosaic(rgb: F32) -> F32:
    h, w = rgb.shape[:2]
    ch = np.tile(_BAYER, (h // 2 + 1, w // 2 + 1))[:h, :w]
    out: F32 = np.take_along_axis(rgb, ch[..., None], axis=2)[..., 0]
    return out


def sensor_mosaic(
    e: F32,
    dark: np.float32,
    expo: Exposure,
    model: CameraModel,
    pattern: FixedPattern | None,
    rng: np.random.Generator | None,
) -> F32:
    """Photosite by photosite: Bayer mosaic, noise, readout, demosaic → linear RGB (1 = white)."""
    h, w, _ = e.shape
    es = _mosaic(e)
    if pattern is not None:
        es = es * _mosaic(pattern.prnu) + dark * _mosaic(pattern.dsnu)
    else:
        es = es + dark
    if rng is not None:
        es = rng.poisson(np.maximum(es, 0.0).astype(np.float64)).astype(np.float32)
        es += np.float32(model.read_noise_at(expo.analog_gain)) * rng.standard_normal(
            (h, w), dtype=np.float32
        )
        es += np.float32(model.row_noise_e) * rng.standard_normal((h, 1), dtype=np.float32)
    if pattern is not None:
        es += pattern.column[None, :, 0]
    np.minimum(es, np.float32(model.full_well_e), out=es)
    # Readout: analogue gain, ADC, digital gain on the integer code; black
    # subtracted but kept signed (the pedestal's purpose).
    dn = es * np.float32(expo.analog_gain / model.e_per_dn) + np.float32(model.black_level_dn)
    dn = np.clip(np.rint(dn), 0.0, model.adc_max) - np.float32(model.black_level_dn)
    sig = np.minimum(np.rint(dn * np.float32(expo.digital_gain)), np.float32(model.white_dn))
    raw = (sig + np.float32(_RAW_OFFSET)).astype(np.uint16)
    # OpenCV names Bayer patterns from the second row: our RGGB is its "BG".
    rgb = cv2.cvtColor(raw, cv2.COLOR_BayerBG2RGB).astype(np.float32)
    out: F32 = (rgb - np.float32(_RAW_OFFSET)) / np.float32(model.white_dn)
    return out


def sensor_blocks(
    e: F32,
    dark: np.float32,
    read_e: float,
    expo: Exposure,
    model: CameraModel,
    pattern: FixedPattern | None,
    rng: np.random.Generator | None,
    s: float,
) -> tuple[F32, F32, F32]:
    """Each channel of each pixel as the mean of the photosites the resize averages.

    Returns the linear RGB (1 = white), its noise-free value and the noise σ
    of one full-resolution demosaiced pixel (both linear, for the encoding).
    """
    h, w, _ = e.shape
    sd2, taps, sd1 = _noise_scales(s)
    mu_e = e + dark
    es = e * pattern.prnu + dark * pattern.dsnu if pattern is not None else mu_e.copy()
    if rng is not None:
        # Shot noise: Poisson of the electrons of n/κ photosites, as a mean per
        # photosite (its variance is that of the resized full frame).
        neff = 1.0 / sd2.astype(np.float64) ** 2
        lam = np.maximum(es, 0.0).astype(np.float64)
        dev = (rng.poisson(lam * neff) / neff - lam).astype(np.float32)
        dev += np.float32(read_e) * sd2 * rng.standard_normal((h, w, 3), dtype=np.float32)
        dev = _correlate(dev, taps)
        rows = _line_noise(rng.standard_normal((h, 2), dtype=np.float32), sd1, s)
        es += dev + np.float32(model.row_noise_e) * rows[:, None, :]
    if pattern is not None:
        es += pattern.column[None, :, :]
    np.minimum(es, np.float32(model.full_well_e), out=es)
    lo, hi = -model.black_level_dn, model.white_dn
    per_dn = np.float32(expo.analog_gain / model.e_per_dn)
    scale = np.float32(expo.digital_gain / model.white_dn)
    lin = np.clip(es * per_dn, lo, hi) * scale
    np.minimum(lin, np.float32(1.0), out=lin)
    mu = np.minimum(np.clip(mu_e * per_dn, lo, hi) * scale, np.float32(1.0))
    # Variance (e⁻²) of one full-resolution demosaiced pixel.
    var = (
        np.maximum(mu_e, 0.0)
        + np.float32(read_e**2 + model.row_noise_e**2 + model.column_fpn_e**2)
        + np.square(np.float32(model.prnu) * e)
        + np.float32((model.dsnu_fraction * float(dark)) ** 2)
    ) * DEMOSAIC_VAR.astype(np.float32)
    sigma = np.sqrt(var) * np.float32(expo.gain / model.full_well_e)
    return lin.astype(np.float32), mu.astype(np.float32), sigma.astype(np.float32)
