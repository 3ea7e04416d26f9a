"""The camera's ISP after the demosaic: white balance, noise reduction and the sRGB
encoding (see :mod:`._camera`)."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._camera_model import CameraModel
from tomd_datasets.synth._noise import F32

__all__ = ["denoise", "encode", "encode_noisy", "planckian_rgb", "white_balance_gains"]

_SRGB_MATRIX = np.array(
    [[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]]
)


def planckian_rgb(temperature_k: float) -> npt.NDArray[np.float64]:
    """Linear-sRGB colour (green = 1) of a blackbody at ``temperature_k`` (1667–25 000 K).

    Chromaticity from Kim et al.'s cubic fit of the Planckian locus (US
    patent 7,024,034, 2006), XYZ → linear sRGB by IEC 61966-2-1.
    """
    t = float(np.clip(temperature_k, 1667.0, 25_000.0))
    if t <= 4000.0:
        x = -0.2661239e9 / t**3 - 0.2343589e6 / t**2 + 0.8776956e3 / t + 0.179910
    else:
        x = -3.0258469e9 / t**3 + 2.1070379e6 / t**2 + 0.2226347e3 / t + 0.240390
    if t <= 2222.0:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif t <= 4000.0:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    rgb = _SRGB_MATRIX @ np.array([x / y, 1.0, (1.0 - x - y) / y])
    out: npt.NDArray[np.float64] = rgb / rgb[1]
    return out


def _illuminant_gains(temperature_k: float, model: CameraModel) -> npt.NDArray[np.float64]:
    """White-balance gains (green = 1) that make a grey lit by a blackbody neutral."""
    raw = np.asarray(model.cfa_balance) * planckian_rgb(temperature_k)
    out: npt.NDArray[np.float64] = raw[1] / raw
    return out


def white_balance_gains(
    channel_means: npt.ArrayLike, model: CameraModel
) -> npt.NDArray[np.float64]:
    """The ISP's white-balance gains (R, G, B; green = 1) for raw ``channel_means``.

    Grey world (the raw means made equal), each gain clamped to the range the
    gains of the ``awb_range_k`` illuminants span; with auto white balance off,
    the gains of ``whitebalance_temperature_k``.
    """
    if not model.auto_white_balance:
        return _illuminant_gains(model.whitebalance_temperature_k, model)
    m = np.maximum(np.asarray(channel_means, np.float64), 1e-12)
    grey = m[1] / m
    lo_k, hi_k = model.awb_range_k
    # The locus's ends, and D65 (the renderer's white, a daylight a little off
    # the Planckian locus), bound what the AWB accepts.
    ends = np.stack(
        [
            _illuminant_gains(lo_k, model),
            _illuminant_gains(hi_k, model),
            1.0 / np.asarray(model.cfa_balance) * model.cfa_balance[1],
        ]
    )
    out: npt.NDArray[np.float64] = np.clip(grey, ends.min(axis=0), ends.max(axis=0))
    return out


def denoise(rgb: F32, sigma_n: float, model: CameraModel, s: float) -> F32:
    """The ISP's noise reduction on linear RGB (1 = white).

    Edge-preserving (bilateral) on luma and chroma, with a range σ of
    ``denoise_range_sigmas · level/50`` times the expected noise σ of a
    full-resolution pixel (``sigma_n``): texture whose contrast is below a
    couple of noise σ is smoothed, edges are kept. The spatial σ is given in
    full-resolution photosites and divided by ``s``, so a small image gets
    the full-size denoise followed by the resize: its pixels already average
    s×s photosites, and the range σ stays that of the full-resolution noise,
    so the same texture contrast is wiped.
    """
    rng_sigma = model.denoise_range_sigmas * model.denoising / 50.0 * sigma_n
    ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    for c, scale in ((0, 1.0), (1, model.chroma_denoise_scale), (2, model.chroma_denoise_scale)):
        sp = model.denoise_sigma_px * scale / s
        if sp < 0.3:  # under a third of a pixel: the resize has averaged it already
            continue
        d = 2 * math.ceil(2.0 * sp) + 1
        ycc[..., c] = cv2.bilateralFilter(np.ascontiguousarray(ycc[..., c]), d, rng_sigma, sp)
    out: F32 = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB).astype(np.float32)
    return out


_LUT_N = 1 << 14


@functools.cache
def _srgb_lut() -> npt.NDArray[np.uint8]:
    """Linear [0, 1] (14-bit) → 8-bit sRGB."""
    v = np.linspace(0.0, 1.0, _LUT_N)
    return np.round(_srgb8(v)).astype(np.uint8)


def _srgb8(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Linear → sRGB on a 0–255 scale (clipped to [0, 1] first)."""
    v = np.clip(v, 0.0, 1.0)
    out: npt.NDArray[np.float64] = 255.0 * np.where(
        v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055
    )
    return out


_ENC_MU_STEP = 512  # LUT steps per unit of linear value, over [0, 2]
_ENC_MU_N = 2 * _ENC_MU_STEP + 1
_ENC_SIG_N = 48
_ENC_SIG_MAX = 1.0


@functools.cache
def _encode_lut() -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Mean M and slope S = sd/σ of sRGB(x) for x ~ N(μ, σ²), on a (σ, μ) grid.

    σ_j = σ_max (j / (N − 1))²; μ in steps of 1/512 over [0, 2].
    """
    mu = np.arange(_ENC_MU_N) / _ENC_MU_STEP
    z = np.linspace(-5.0, 5.0, 121)
    wz = np.exp(-0.5 * z * z)
    wz /= wz.sum()
    m = np.empty((_ENC_SIG_N, _ENC_MU_N))
    sl = np.empty((_ENC_SIG_N, _ENC_MU_N))
    f0 = _srgb8(mu)
    m[0] = f0
    sl[0] = np.gradient(f0, 1.0 / _ENC_MU_STEP)
    for j in range(1, _ENC_SIG_N):
        sig = _ENC_SIG_MAX * (j / (_ENC_SIG_N - 1)) ** 2
        f = _srgb8(mu[:, None] + sig * z[None, :])
        mean = f @ wz
        m[j] = mean
        sl[j] = np.sqrt(np.maximum(np.square(f) @ wz - mean * mean, 0.0)) / sig
    return m, sl


def encode_noisy(lin: F32, mu: F32, sigma: F32) -> npt.NDArray[np.uint8]:
    """8-bit sRGB of an image whose pixels average full-resolution pixels of noise σ.

    Each pixel takes the mean the full-resolution pixels have after the sRGB
    curve, ``M(μ, σ)``, and its own deviation from μ scaled by the curve's
    effective slope over that noise, ``S(μ, σ)``: the resized full frame's mean
    and noise, where the curve's bend over the noise (and the clip at black)
    would otherwise lift or lower dark noisy areas.
    """
    m_tab, s_tab = _encode_lut()
    j = np.minimum(
        np.rint(np.sqrt(sigma / np.float32(_ENC_SIG_MAX)) * np.float32(_ENC_SIG_N - 1)),
        _ENC_SIG_N - 1,
    ).astype(np.intp)
    u = np.clip(mu, 0.0, 1.999) * np.float32(_ENC_MU_STEP)
    i = u.astype(np.intp)
    t = u - i
    flat = j * _ENC_MU_N + i
    m0 = np.take(m_tab, flat)
    m = m0 + (np.take(m_tab, flat + 1) - m0) * t
    val = m + np.take(s_tab, flat) * (lin - mu)
    out: npt.NDArray[np.uint8] = np.clip(np.rint(val), 0, 255).astype(np.uint8)
    return out


def encode(lin: F32) -> npt.NDArray[np.uint8]:
    """8-bit sRGB of linear RGB (1 = white); clips ``lin`` to [0, 1] in place."""
    np.clip(lin, 0.0, 1.0, out=lin)
    idx = (lin * np.float32(_LUT_N - 1) + np.float32(0.5)).astype(np.intp)
    out: npt.NDArray[np.uint8] = np.take(_srgb_lut(), idx)
    return out
