"""A physically based model of the TOMD rig's camera (ZED X) and its image pipeline.

The renderer gives scene radiance in cd/m² per colour channel. This module
turns it into the 8-bit sRGB image the rig would have recorded:

1. **optics**: sensor-plane illuminance ``E = π T L / (4 N²)`` (lux), the
   lens's fall-off (the camera's vignette), veiling glare (a fraction of the
   image's mean, plus the Stiles–Holladay veil of the sun when it is near the
   view);
2. **motion blur**: a line kernel as long as the image moves during the
   exposure (the robot's rotation and vibration, from the synthesised drive);
3. **sensor**: a Bayer (RGGB) mosaic; electrons = E · t · responsivity, with
   photo-response non-uniformity, dark current with its non-uniformity,
   Poisson shot noise, read noise, temporal row noise and column fixed-pattern
   noise; the full well clips;
4. **readout**: analogue gain, a 10-bit ADC with a black pedestal, then
   digital gain on the quantised code (so high digital gain leaves missing
   codes and banding);
5. **ISP**: black level, demosaic (bilinear), a noise-dependent edge-preserving
   luma denoiser and a chroma denoiser whose strength follows the gain (they
   wipe out fine texture and colour at high gain, as the Jetson ISP the ZED X
   runs through does), chroma suppression at high gain, the sRGB curve.

Auto-exposure meters the lower two thirds of the frame and sets exposure time
first (up to the frame period), then analogue gain, then digital gain, each to
its maximum; below that the picture is simply underexposed.

Every parameter of :class:`CameraModel` says where its value comes from. Where
no public figure exists for the ZED X the value is a typical one for its sensor
class and is marked *typical*; those marked *calibrated* were tuned so that,
in ``benchmarks/study_low_lux.py``, the RGB-only model would lose what it loses on
TOMD from medium to low light (paper Table IV: −11.6 IoU) — and nothing else.
The calibration did not reach that drop: the defaults are the most degrading of
the settings tried (see ``benchmarks/results/study_low_lux.json`` and the README).

Synthetic images are usually far smaller than the sensor (320×180 for
1920×1080). Each image pixel then stands for a block of sensor pixels: signal
and noise are computed per sensor pixel and averaged over the block (what
resizing a full-size frame does), and the ISP's kernels shrink with the image.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._noise import F32, rng_for

__all__ = [
    "CameraModel",
    "Exposure",
    "FixedPattern",
    "auto_exposure",
    "develop",
    "fixed_pattern",
    "flat_patch_snr",
    "motion_kernel",
    "veiling_glare",
]

_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)

#: Photons per second per m² per lux of daylight (D65 over 400–700 nm). From the
#: photometric definition: D65's luminous efficacy over the visible band is
#: ≈ 245 lm/W and a mean photon of ≈ 550 nm carries 3.6·10⁻¹⁹ J, so one lux is
#: ≈ 1/245 W/m² ≈ 1.1·10¹⁶ photons/(s·m²).
PHOTONS_PER_LUX_S_M2 = 1.1e16


@dataclass(frozen=True)
class CameraModel:
    """The ZED X camera, one eye. Units in the names; sources in the comments.

    Attributes:
        f_number: lens aperture. ZED X datasheet: f/1.8 (2.2 mm lens).
        lens_transmission: fraction of light through the lens. *Typical* of a
            multi-coated 6-element glass lens (0.85–0.95).
        sensor_size_px: (width, height) of the sensor. ZED X datasheet: 1/2.6"
            2.3 MP (1920×1200) global-shutter CMOS (onsemi AR0234CS); TOMD
            stores 1920×1080.
        pixel_pitch_um: ZED X datasheet / AR0234CS: 3.0 µm.
        quantum_efficiency: mean QE over the visible band. *Typical* of a
            front-side-illuminated 3 µm global-shutter pixel (AR0234-class
            sensors are quoted around 0.5–0.65 at the green peak).
        cfa_fraction: fraction of the visible band each Bayer filter passes
            (three roughly equal bands, ~0.85 peak transmission): 0.3.
        full_well_e: electrons at saturation. *Typical* of 3 µm global-shutter
            pixels (8–12 ke⁻; AR0234CS class).
        read_noise_e: temporal read noise at base gain (e⁻ rms). *Typical* of
            the class (3–6 e⁻ for global-shutter storage-node pixels).
        read_noise_high_gain_e: read noise referred to the input at maximum
            analogue gain (it falls with gain): *typical* 2 e⁻.
        row_noise_e: temporal row noise (e⁻ rms), *typical* 0.2× read noise.
        column_fpn_e: column fixed-pattern offset (e⁻ rms), *typical* 0.15× read noise.
        dark_current_e_s: dark current (e⁻/s/pixel) at the ~45 °C of a sealed
            camera in summer; *typical* 30–100 e⁻/s for the class, doubling every ~6 °C.
        dsnu_fraction: dark-signal non-uniformity as a fraction of the dark signal, *typical* 0.3.
        prnu: photo-response non-uniformity (rms fraction), *typical* 0.01 (1 %).
        adc_bits: AR0234CS outputs 10-bit RAW.
        black_level_dn: black pedestal added before the ADC (10-bit DN), so
            negative noise is not clipped before the ISP; AR0234-class default 42.
        frame_rate_hz: capture rate, which bounds the exposure time (the ZED SDK's
            exposure setting is a percentage of the frame period). The paper
            gives the ZED X's 1920×1200 mode as 60 fps (TOMD stores 10 Hz); the
            ZED ROS wrapper's default is 30. *Calibrated* between the two.
        exposure_min_s: shortest exposure (one row time of the AR0234 at full rate ≈ 20 µs).
        analog_gain_max: the ZED SDK (4.x, ``VIDEO_SETTINGS.ANALOG_GAIN``) drives
            the ZED X's analogue gain over 1–16 dB by default: 16 dB = 6.31×.
        digital_gain_max: ISP digital gain ceiling. The ZED SDK's
            ``DIGITAL_GAIN`` range is 1–256; where auto-exposure stops in it is
            not published: *calibrated*.
        ae_key: auto-exposure target: the metered log-mean maps to this fraction of full scale.
        ae_gamma: the auto-exposure compensates only this power of a change in
            light, as real AE loops do (bright scenes come out brighter, dark
            darker): *calibrated*.
        ae_reference_cd_m2: the scene luminance the AE maps exactly to ``ae_key``.
        flare: veiling glare as a fraction of the image's mean illuminance
            (ISO 9358 veiling-glare index of wide-angle lenses: 1–5 %), *typical* 0.03.
        sun_glare_k: coefficient of the sun's Stiles–Holladay veil
            ``L = k · E_sun / θ²`` (θ in degrees) through the lens. The CIE
            eye value is 10; a small uncoated-dome lens is *typically* of that
            order: 10.
        denoise_strength: ISP spatial-denoise strength per unit of noise (the
            bilateral's colour σ over the noise σ); *calibrated*.
        chroma_denoise_px: chroma blur radius (sensor px) per doubling of gain
            above 4×, *typical* of ISP chroma NR (it grows with gain).
        chroma_suppress_gain: total gain above which the ISP lowers saturation
            (halved at 4× this gain), as ISPs do at high gain: *calibrated*.
        vibration_blur: include motion blur from the drive (rotation, vibration).
        noise_block_px: sensor pixels per image pixel (along a side) over which
            noise is averaged when the image is smaller than the sensor. ``None``:
            the true ratio (the image is the full frame resized). A number
            below it keeps more of a full frame's noise: the image then stands
            for the frame resized to the resolution the paper trained at (not
            published): *calibrated*.
    """

    f_number: float = 1.8
    lens_transmission: float = 0.9
    sensor_size_px: tuple[int, int] = (1920, 1200)
    pixel_pitch_um: float = 3.0
    quantum_efficiency: float = 0.55
    cfa_fraction: float = 0.3
    full_well_e: float = 10_000.0
    read_noise_e: float = 4.0
    read_noise_high_gain_e: float = 2.0
    row_noise_e: float = 0.8
    column_fpn_e: float = 0.6
    dark_current_e_s: float = 60.0
    dsnu_fraction: float = 0.3
    prnu: float = 0.01
    adc_bits: int = 10
    black_level_dn: float = 42.0
    frame_rate_hz: float = 60.0
    exposure_min_s: float = 20e-6
    analog_gain_max: float = 6.31
    digital_gain_max: float = 1.0
    ae_key: float = 0.18
    ae_gamma: float = 0.6
    ae_reference_cd_m2: float = 150.0
    flare: float = 0.03
    sun_glare_k: float = 10.0
    denoise_strength: float = 4.0
    chroma_denoise_px: float = 1.5
    chroma_suppress_gain: float = 4.0
    vibration_blur: bool = True
    noise_block_px: float | None = 1.0

    @property
    def exposure_max_s(self) -> float:
        """The longest exposure: one frame period."""
        return 1.0 / self.frame_rate_hz

    @property
    def adc_max(self) -> float:
        return float((1 << self.adc_bits) - 1)

    @property
    def e_per_dn(self) -> float:
        """Electrons per ADC code at unity gain: the full well fills the ADC."""
        return self.full_well_e / (self.adc_max - self.black_level_dn)

    @property
    def electrons_per_cd_m2_s(self) -> float:
        """Electrons per second per sensor pixel and colour channel from 1 cd/m² of scene."""
        sensor_lux = math.pi * self.lens_transmission / (4.0 * self.f_number**2)
        area = (self.pixel_pitch_um * 1e-6) ** 2
        return (
            sensor_lux * PHOTONS_PER_LUX_S_M2 * area * self.quantum_efficiency * self.cfa_fraction
        )

    def read_noise_at(self, analog_gain: float) -> float:
        """Input-referred read noise (e⁻) at ``analog_gain``: falls from base to high gain."""
        frac = math.log(max(analog_gain, 1.0)) / math.log(self.analog_gain_max)
        return self.read_noise_e + (self.read_noise_high_gain_e - self.read_noise_e) * min(
            frac, 1.0
        )


@dataclass(frozen=True)
class Exposure:
    """One frame's exposure.

    Attributes:
        time_s: exposure time (s).
        analog_gain, digital_gain: the gains (1 = base).
        scene_luminance: the log-mean luminance the AE metered (cd/m²).
        underexposed: True when the AE ran out of time and gain.
    """

    time_s: float
    analog_gain: float
    digital_gain: float
    scene_luminance: float
    underexposed: bool

    @property
    def gain(self) -> float:
        return self.analog_gain * self.digital_gain


def auto_exposure(luminance: npt.ArrayLike, model: CameraModel) -> Exposure:
    """The exposure the AE picks for a metered region of scene ``luminance`` (cd/m²).

    Time first (to the frame period), then analogue gain, then digital gain.
    """
    lum = np.asarray(luminance, np.float64)
    la = float(np.exp(np.mean(np.log(np.maximum(lum, 1e-4)))))
    # Fraction of full scale wanted per cd/m², compensating only ae_gamma of the change.
    ref = model.ae_key / model.ae_reference_cd_m2
    want = ref * ((model.ae_key / max(la, 1e-6)) / ref) ** model.ae_gamma
    # Full-scale fraction per cd/m² per (second × gain).
    k = model.electrons_per_cd_m2_s / model.full_well_e
    need = want / k  # seconds × gain
    t = float(np.clip(need, model.exposure_min_s, model.exposure_max_s))
    ag = float(np.clip(need / t, 1.0, model.analog_gain_max))
    dg = float(np.clip(need / (t * ag), 1.0, model.digital_gain_max))
    return Exposure(
        time_s=t,
        analog_gain=ag,
        digital_gain=dg,
        scene_luminance=la,
        underexposed=t * ag * dg < need * 0.999,
    )


@dataclass(frozen=True)
class FixedPattern:
    """A sensor's fixed patterns at one image size: PRNU gain, dark-signal map, column offsets."""

    prnu: F32  # (H, W) multiplicative
    dsnu: F32  # (H, W) multiplicative on the dark signal
    column: F32  # (W,) offsets in e⁻ (per sensor pixel)


@functools.lru_cache(maxsize=8)
def fixed_pattern(seed: int, which: str, size: tuple[int, int], model: CameraModel) -> FixedPattern:
    """Fixed patterns of camera ``which`` of world ``seed`` at ``size`` (W, H), block-averaged."""
    w, h = size
    n = _block(model, size)
    rng = rng_for(seed, f"camera/fpn/{which}", w, h)
    prnu = 1.0 + (model.prnu / math.sqrt(n)) * rng.standard_normal((h, w), dtype=np.float32)
    dsnu = 1.0 + (model.dsnu_fraction / math.sqrt(n)) * rng.standard_normal(
        (h, w), dtype=np.float32
    )
    bx = math.sqrt(n)
    col = (model.column_fpn_e / math.sqrt(bx)) * rng.standard_normal(w, dtype=np.float32)
    return FixedPattern(prnu=prnu.astype(np.float32), dsnu=dsnu.astype(np.float32), column=col)


def _block(model: CameraModel, size: tuple[int, int]) -> float:
    """Sensor pixels per image pixel (≥ 1) over which noise averages."""
    side = max(model.sensor_size_px[0] / size[0], 1.0)
    if model.noise_block_px is not None:
        side = min(side, max(model.noise_block_px, 1.0))
    return side * side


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
_BAYER = np.array([[0, 1], [1, 2]], np.intp)


def _mosaic(rgb: F32) -> F32:
    h, w, _ = rgb.shape
    ch = np.tile(_BAYER, (h // 2 + 1, w // 2 + 1))[:h, :w]
    out: F32 = np.take_along_axis(rgb, ch[..., None], axis=2)[..., 0]
    return out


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

    ``rng=None`` (and ``pattern=None``) develops without noise, for tests;
    ``isp_denoise=False`` skips the ISP's noise reduction (to measure raw noise).
    """
    h, w, _ = radiance.shape
    n = _block(model, (w, h))
    scale_px = math.sqrt(n)  # sensor pixels per image pixel along a side
    # Optics: veil, then lens fall-off.
    lum: F32 = (radiance + np.float32(veil_cd_m2)) * vignette[..., None]
    if blur is not None:
        lum = cv2.filter2D(lum, -1, blur, borderType=cv2.BORDER_REFLECT).astype(np.float32)
    # Sensor: mean electrons per sensor pixel of each site.
    k = np.float32(model.electrons_per_cd_m2_s * expo.time_s)
    e = _mosaic(lum) * k
    dark = np.float32(model.dark_current_e_s * expo.time_s)
    e = e * pattern.prnu + dark * pattern.dsnu if pattern is not None else e + dark
    if rng is not None:
        # Shot noise of a block of n pixels, as a mean per pixel: Poisson(n·e)/n.
        counts = rng.poisson(np.maximum(e, 0.0).astype(np.float64) * n)
        e = counts.astype(np.float32) / np.float32(n)
        read = model.read_noise_at(expo.analog_gain)
        e += (read / scale_px) * rng.standard_normal((h, w), dtype=np.float32)
        e += (model.row_noise_e / math.sqrt(scale_px)) * rng.standard_normal(
            (h, 1), dtype=np.float32
        )
    if pattern is not None:
        e += pattern.column[None, :]
    np.minimum(e, np.float32(model.full_well_e), out=e)
    # Readout: analogue gain, ADC, digital gain on the integer code.
    dn = e * np.float32(expo.analog_gain / model.e_per_dn) + np.float32(model.black_level_dn)
    dn = np.clip(np.round(dn), 0.0, model.adc_max)
    dn = np.clip(np.round((dn - model.black_level_dn) * expo.digital_gain), 0.0, None)
    white = model.adc_max - model.black_level_dn
    raw = np.minimum(dn, white).astype(np.uint16)
    # ISP: demosaic, denoise by gain, chroma suppression, sRGB.
    # OpenCV names Bayer patterns from the second row: our RGGB is its "BG".
    rgb = cv2.cvtColor(raw, cv2.COLOR_BayerBG2RGB).astype(np.float32) / np.float32(white)
    if rng is not None and isp_denoise:
        rgb = _denoise(rgb, expo, model, scale_px, float(k), n)
    np.clip(rgb, 0.0, 1.0, out=rgb)
    idx = (rgb * np.float32(_LUT_N - 1) + np.float32(0.5)).astype(np.intp)
    out: npt.NDArray[np.uint8] = np.take(_srgb_lut(), idx)
    return out


def _denoise(
    rgb: F32, expo: Exposure, model: CameraModel, scale_px: float, e_per_cd: float, n: float
) -> F32:
    """The ISP's gain-dependent noise reduction (values are linear, full scale = 1)."""
    gain = expo.gain
    # Noise σ (full-scale units) of a mid-dark tone at this gain, per image pixel.
    per_e = gain / model.full_well_e
    e_mid = 0.05 / per_e
    sigma = math.sqrt(e_mid + model.read_noise_at(expo.analog_gain) ** 2) * per_e / scale_px
    ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    y = ycc[..., 0]
    # Luma: an edge-preserving filter whose range σ follows the noise: at high gain
    # it flattens texture whose contrast is below a few noise σ.
    d = max(3, round(5 * max(1.0, 4.0 / scale_px))) | 1
    sp = max(0.5, 2.0 / scale_px * math.log2(max(gain, 1.0)) + 0.5)
    y_f = cv2.bilateralFilter(y, d, float(model.denoise_strength * sigma), sp)
    ycc[..., 0] = y_f
    # Chroma: blurred harder as gain rises; saturation lowered at high gain.
    extra = max(0.0, math.log2(max(gain, 1.0) / 4.0))
    radius = model.chroma_denoise_px * extra / scale_px
    if radius > 0.3:
        for c in (1, 2):
            ycc[..., c] = cv2.GaussianBlur(ycc[..., c], (0, 0), radius)
    if gain > model.chroma_suppress_gain:
        sat = 1.0 / (1.0 + math.log2(gain / model.chroma_suppress_gain) / 2.0)
        ycc[..., 1:] = 0.5 + (ycc[..., 1:] - 0.5) * np.float32(sat)
    out: F32 = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB).astype(np.float32)
    return out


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
    sensor's. Returns (SNR, exposure).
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


_LUT_N = 1 << 14


@functools.cache
def _srgb_lut() -> npt.NDArray[np.uint8]:
    """Linear [0, 1] (14-bit) → 8-bit sRGB."""
    v = np.linspace(0.0, 1.0, _LUT_N)
    srgb = np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)
    return np.round(srgb * 255.0).astype(np.uint8)
