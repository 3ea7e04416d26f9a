"""The camera model's parameters (:class:`CameraModel`, the ZED X's, each with its source)
and the auto-exposure that picks a frame's :class:`Exposure`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["PHOTONS_PER_LUX_S_M2", "CameraModel", "Exposure", "auto_exposure"]

#: Photons per second per m² per lux of daylight (D65 over 400–700 nm). From the
#: photometric definition: D65's luminous efficacy over the visible band is
#: ≈ 245 lm/W and a mean photon of ≈ 550 nm carries 3.6·10⁻¹⁹ J, so one lux is
#: ≈ 1/245 W/m² ≈ 1.1·10¹⁶ photons/(s·m²).
PHOTONS_PER_LUX_S_M2 = 1.1e16


def _db(db: float) -> float:
    return float(10.0 ** (db / 20.0))


@dataclass(frozen=True)
class CameraModel:
    """The ZED X camera, one eye. Units in the names; sources here.

    ``zedx.yaml`` and ``common_stereo.yaml`` are Stereolabs'
    ``zed-ros2-wrapper`` files ``zed_wrapper/config/zedx.yaml`` and
    ``zed_wrapper/config/common_stereo.yaml`` (the ZED X's defaults).

    Attributes:
        f_number: lens aperture. ZED X datasheet: f/1.8 (2.2 mm lens).
        lens_transmission: fraction of light through the lens. *Typical* of a
            multi-coated 6-element glass lens (0.85–0.95).
        sensor_size_px: (width, height) of the sensor. ZED X datasheet: 1/2.6"
            2.3 MP (1920×1200) global-shutter CMOS (onsemi AR0234CS).
        reference_width_px: photosites across the full-resolution image an
            image's noise refers to: TOMD stores 1920×1080 (``zedx.yaml``
            ``general.grab_resolution`` HD1200/HD1080), 1920 across.
        pixel_pitch_um: ZED X datasheet / AR0234CS: 3.0 µm.
        quantum_efficiency: mean QE over the visible band. *Typical* of a
            front-side-illuminated 3 µm global-shutter pixel (AR0234-class
            sensors are quoted around 0.5–0.65 at the green peak).
        cfa_fraction: fraction of the visible band the green Bayer filter
            passes (three roughly equal bands, ~0.85 peak transmission): 0.3.
        cfa_balance: raw response of the red, green, blue photosites to a
            neutral (D65) scene, relative to green. *Typical* of silicon Bayer
            sensors, whose daylight white-balance gains are ~1.5–2 on red and
            blue (narrower red band, lower blue QE): (0.55, 1, 0.65).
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
        dsnu_fraction: dark-signal non-uniformity as a fraction of the dark
            signal, *typical* 0.3.
        prnu: photo-response non-uniformity (rms fraction), *typical* 0.01 (1 %).
        adc_bits: AR0234CS outputs 10-bit RAW.
        black_level_dn: black pedestal added before the ADC (10-bit DN), so
            negative noise is not clipped before the ISP. *Typical*: onsemi's
            AR-series sensors default to a 42-code (10-bit) data pedestal.
        frame_rate_hz: capture rate, which bounds the exposure time.
            ``zedx.yaml`` ``general.grab_frame_rate``: 30 (HD1200/HD1080 offer
            60, 30, 15).
        exposure_min_s: ``zedx.yaml`` ``video.auto_exposure_time_range_min``: 28 µs.
        exposure_range_max_s: ``zedx.yaml``
            ``video.auto_exposure_time_range_max``: 30 000 µs (the frame
            period bounds it too: :attr:`exposure_max_s`).
        exposure_compensation_ev: shift of the AE target (stops).
            ``zedx.yaml`` ``video.exposure_compensation``: 50 = no
            compensation (the SDK's mapping of its 0–100 scale to stops is not
            published, so this field is in stops): 0.
        analog_gain_min, analog_gain_max: ``zedx.yaml``
            ``video.auto_analog_gain_range_min`` / ``_max``: 1000 / 16000 mdB,
            i.e. 10^(1/20) = 1.12× and 10^(16/20) = 6.31×.
        digital_gain_min, digital_gain_max: ``zedx.yaml``
            ``video.auto_digital_gain_range_min`` / ``_max``: 1 and 256 (ISP
            gain, a factor).
        ae_key: auto-exposure target: the metered log-mean luminance maps to
            this fraction of full scale. The SDK's target is not published:
            *typical* mid-grey, 0.18 (the 18 % card exposure meters are
            calibrated to, ISO 2720).
        auto_white_balance: ``common_stereo.yaml`` ``video.auto_whitebalance``:
            true. Off, the ISP applies the gains of a
            ``whitebalance_temperature`` illuminant.
        whitebalance_temperature_k: ``common_stereo.yaml``
            ``video.whitebalance_temperature``: 42 (×100 K) = 4200 K, used only
            with auto white balance off.
        awb_range_k: illuminant colour temperatures the white balance can
            correct: ``common_stereo.yaml`` gives the white-balance range as
            [28, 65] ×100 K. Grey-world gains are clamped to those of
            Planckian illuminants in this range and of D65 (an ISP's AWB
            keeps to the illuminant locus, so a uniformly red scene is not
            turned grey).
        denoising: ``zedx.yaml`` ``video.denoising``: 50 (range 0–100).
        denoise_range_sigmas: the denoiser's range σ in units of the noise σ
            at ``denoising = 50`` (scaled linearly with the level; 0 = off).
            The ZED's denoiser is not published; an edge-preserving
            (bilateral) denoiser at its mean-square-error optimum has a range
            σ ≈ 2 noise σ (Zhang & Gunturk, IEEE TIP 17(12), 2008): *typical* 2.
        denoise_sigma_px: spatial σ of the denoiser (full-resolution
            photosites). Same source: the optimum lies at 1.5–2.1 px
            whatever the noise: *typical* 1.8.
        chroma_denoise_scale: the chroma denoiser's spatial σ relative to the
            luma's. ISPs smooth chroma over larger areas than luma (the eye
            resolves colour ~2–3× coarser than luminance): *typical* 2.
        flare: veiling glare as a fraction of the image's mean illuminance
            (ISO 9358 veiling-glare index of wide-angle lenses: 1–5 %), *typical* 0.03.
        sun_glare_k: coefficient of the sun's Stiles–Holladay veil
            ``L = k · E_sun / θ²`` (θ in degrees) through the lens. The CIE
            eye value is 10; a small uncoated-dome lens is *typically* of that
            order: 10.
        vibration_blur: include motion blur from the drive (rotation, vibration).
    """

    f_number: float = 1.8
    lens_transmission: float = 0.9
    sensor_size_px: tuple[int, int] = (1920, 1200)
    reference_width_px: int = 1920
    pixel_pitch_um: float = 3.0
    quantum_efficiency: float = 0.55
    cfa_fraction: float = 0.3
    cfa_balance: tuple[float, float, float] = (0.55, 1.0, 0.65)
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
    frame_rate_hz: float = 30.0
    exposure_min_s: float = 28e-6
    exposure_range_max_s: float = 30e-3
    exposure_compensation_ev: float = 0.0
    analog_gain_min: float = _db(1.0)
    analog_gain_max: float = _db(16.0)
    digital_gain_min: float = 1.0
    digital_gain_max: float = 256.0
    ae_key: float = 0.18
    auto_white_balance: bool = True
    whitebalance_temperature_k: float = 4200.0
    awb_range_k: tuple[float, float] = (2800.0, 6500.0)
    denoising: int = 50
    denoise_range_sigmas: float = 2.0
    denoise_sigma_px: float = 1.8
    chroma_denoise_scale: float = 2.0
    flare: float = 0.03
    sun_glare_k: float = 10.0
    vibration_blur: bool = True

    @property
    def exposure_max_s(self) -> float:
        """The longest exposure: the AE's range, within one frame period."""
        return min(self.exposure_range_max_s, 1.0 / self.frame_rate_hz)

    @property
    def adc_max(self) -> float:
        return float((1 << self.adc_bits) - 1)

    @property
    def white_dn(self) -> float:
        """Codes from black to the ADC's top."""
        return self.adc_max - self.black_level_dn

    @property
    def e_per_dn(self) -> float:
        """Electrons per ADC code at unity gain: the full well fills the ADC."""
        return self.full_well_e / self.white_dn

    @property
    def electrons_per_cd_m2_s(self) -> float:
        """Electrons per second per green photosite from 1 cd/m² of scene."""
        sensor_lux = math.pi * self.lens_transmission / (4.0 * self.f_number**2)
        area = (self.pixel_pitch_um * 1e-6) ** 2
        return (
            sensor_lux * PHOTONS_PER_LUX_S_M2 * area * self.quantum_efficiency * self.cfa_fraction
        )

    def read_noise_at(self, analog_gain: float) -> float:
        """Input-referred read noise (e⁻) at ``analog_gain``: falls from base to high gain."""
        lo, hi = math.log(self.analog_gain_min), math.log(self.analog_gain_max)
        frac = (math.log(max(analog_gain, self.analog_gain_min)) - lo) / max(hi - lo, 1e-9)
        return self.read_noise_e + (self.read_noise_high_gain_e - self.read_noise_e) * min(
            frac, 1.0
        )

    def photosites_per_pixel(self, width_px: int) -> float:
        """Full-resolution photosites per image pixel along a side (``s``)."""
        return self.reference_width_px / width_px


@dataclass(frozen=True)
class Exposure:
    """One frame's exposure.

    Attributes:
        time_s: exposure time (s).
        analog_gain, digital_gain: the gains (factors).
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

    The metered log-mean goes to ``ae_key`` of full scale (shifted by the
    exposure compensation): time first (28 µs to 30 ms), then analogue gain,
    then digital gain, each to its limit.
    """
    lum = np.asarray(luminance, np.float64)
    la = float(np.exp(np.mean(np.log(np.maximum(lum, 1e-4)))))
    want = model.ae_key * 2.0**model.exposure_compensation_ev / max(la, 1e-6)
    # Full-scale fraction per cd/m² per (second × gain), green photosite.
    k = model.electrons_per_cd_m2_s / model.full_well_e
    need = want / k  # seconds × gain
    g0 = model.analog_gain_min * model.digital_gain_min
    t = float(np.clip(need / g0, model.exposure_min_s, model.exposure_max_s))
    ag = float(
        np.clip(need / (t * model.digital_gain_min), model.analog_gain_min, model.analog_gain_max)
    )
    dg = float(np.clip(need / (t * ag), model.digital_gain_min, model.digital_gain_max))
    return Exposure(
        time_s=t,
        analog_gain=ag,
        digital_gain=dg,
        scene_luminance=la,
        underexposed=t * ag * dg < need * 0.999,
    )
