"""Settings of a synthetic TOMD set (:class:`SynthConfig`) and its checks."""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass

import numpy as np

from tomd_datasets.errors import ConfigError

__all__ = ["STREAMS", "SynthConfig", "sequence_name"]

#: Stream names of :class:`~tomd_datasets.synth.world.Event`, in the order events of equal
#: timestamp come.
STREAMS: tuple[str, ...] = ("lidar", "left", "right", "mask", "imu", "gnss", "lux", "cmd_vel")

_DEFAULT_START_NS = 1_718_359_200_000_000_000  # 2024-06-14T10:00:00Z
_RATES = ("camera_hz", "imu_hz", "gnss_hz", "lux_hz", "cmd_vel_hz", "lidar_hz")


@dataclass(frozen=True)
class SynthConfig:
    """Settings of a synthetic TOMD set.

    Attributes:
        seed: world seed (non-negative); same seed → same terrain, trail, objects.
        sequences: number of sequences in the set.
        duration_s: length of each sequence (s).
        image_size: (width, height) of the rectified images (px); the real
            rig's is 1920×1080. K is the published K scaled to this size.
        lidar_beams: LiDAR channels (128 on the OS1-128).
        lidar_columns: LiDAR columns per sweep (2048 on the real sensor).
        camera_hz, imu_hz, gnss_hz, lux_hz, cmd_vel_hz, lidar_hz: stream rates (Hz).
        annotate_every: a traversability mask for every Nth LiDAR frame (the real
            data annotates every 10th frame of most sequences).
        speed_mps: mean driving speed (m/s); 0 keeps the robot still.
        start_time_ns: first LiDAR frame time, ns since the Unix epoch (UTC).
        lidar_range_noise_m: standard deviation of the LiDAR range noise (m).
        lidar_min_range_m, lidar_max_range_m: ranges outside give no return (m).
        lidar_vfov_deg: vertical field of view, beams spread evenly over it (deg).
        camera_offset_ms: the camera frames' deterministic offset from the LiDAR
            clock is drawn within ±this (ms, at most 10).
        camera_noise: simulate the camera's noise, fixed patterns and ISP
            denoising (:mod:`._camera`); off only for tests.
        trail_width_m: mean trail width (m).
        trail_depth_m: mean depth the trail is worn below the grass (m).
        terrain_resolution_m: spacing of the fine terrain grid (m).
        world_margin_m: terrain extent beyond the route (m); past it is the
            world edge (sky / no return).
        reverse_odd: odd-numbered sequences drive the route end → start (the
            real set has 5 forward and 4 reversed runs).
        imu_gyro_noise: gyroscope white noise per sample (rad/s).
        imu_accel_noise: accelerometer white noise per sample (m/s²).
        gnss_sigma_m: (horizontal, vertical) RTK position noise (m, 1σ).
        datum: (latitude °, longitude °, ellipsoidal height m) of the world
            origin; defaults to the hill behind Durham's MCS building.
    """

    seed: int = 0
    sequences: int = 3
    duration_s: float = 10.0
    image_size: tuple[int, int] = (320, 180)
    lidar_beams: int = 32
    lidar_columns: int = 512
    camera_hz: float = 10.0
    imu_hz: float = 400.0
    gnss_hz: float = 10.0
    lux_hz: float = 10.0
    cmd_vel_hz: float = 10.0
    lidar_hz: float = 10.0
    annotate_every: int = 1
    speed_mps: float = 0.2
    start_time_ns: int = _DEFAULT_START_NS
    lidar_range_noise_m: float = 0.02
    lidar_min_range_m: float = 0.3
    lidar_max_range_m: float = 100.0
    lidar_vfov_deg: float = 45.0
    camera_offset_ms: float = 6.0
    camera_noise: bool = True
    trail_width_m: float = 1.0
    trail_depth_m: float = 0.05
    terrain_resolution_m: float = 0.05
    world_margin_m: float = 80.0
    reverse_odd: bool = True
    imu_gyro_noise: float = 0.002
    imu_accel_noise: float = 0.02
    gnss_sigma_m: tuple[float, float] = (0.01, 0.02)
    datum: tuple[float, float, float] = (54.7675, -1.5715, 115.0)

    def validated(self) -> SynthConfig:
        """Return ``self`` if every setting makes sense, else raise :class:`ConfigError`."""
        _check_counts(self)
        _check_timing(self)
        _check_sensors(self)
        _check_world(self)
        return self

    def count(self, stream: str) -> int:
        """Messages of ``stream`` in one sequence (samples at k/rate < duration)."""
        hz = self.rate(stream)
        return max(1, math.ceil(self.duration_s * hz - 1e-9))

    def rate(self, stream: str) -> float:
        """Nominal rate (Hz) of a stream; the mask follows the LiDAR."""
        rates = {
            "lidar": self.lidar_hz,
            "left": self.camera_hz,
            "right": self.camera_hz,
            "mask": self.lidar_hz / self.annotate_every,
            "imu": self.imu_hz,
            "gnss": self.gnss_hz,
            "lux": self.lux_hz,
            "cmd_vel": self.cmd_vel_hz,
        }
        if stream not in rates:
            raise ConfigError(f"unknown stream {stream!r}; expected one of {', '.join(STREAMS)}")
        return float(rates[stream])


def _bad(cfg: SynthConfig, name: str, why: str) -> ConfigError:
    return ConfigError(f"SynthConfig.{name} = {getattr(cfg, name)!r}: {why}")


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _finite(v: object) -> bool:
    return (
        isinstance(v, (int, float, np.number))
        and not isinstance(v, bool)
        and math.isfinite(float(v))
    )  # type: ignore[arg-type]


def _check_counts(cfg: SynthConfig) -> None:
    """Seed, start time, counts and sizes: integers in range."""
    for name in ("seed", "start_time_ns"):
        if not _is_int(getattr(cfg, name)) or getattr(cfg, name) < 0:
            raise _bad(cfg, name, "must be a non-negative integer")
    for name in ("sequences", "lidar_columns", "annotate_every"):
        if not _is_int(getattr(cfg, name)) or getattr(cfg, name) < 1:
            raise _bad(cfg, name, "must be a positive integer")
    if not _is_int(cfg.lidar_beams) or cfg.lidar_beams < 2:
        raise _bad(cfg, "lidar_beams", "must be an integer ≥ 2")
    if cfg.lidar_columns < 8:
        raise _bad(cfg, "lidar_columns", "must be at least 8")
    size = cfg.image_size
    if (
        not isinstance(size, tuple)
        or len(size) != 2
        or not all(_is_int(v) for v in size)
        or min(size) < 8
        or max(size) > 16384
    ):
        raise _bad(cfg, "image_size", "must be (width, height), integers from 8 to 16384")


def _check_timing(cfg: SynthConfig) -> None:
    """Duration and stream rates: positive, finite, within what the rig does."""
    for name in ("duration_s", *_RATES):
        v = getattr(cfg, name)
        if not _finite(v) or v <= 0:
            raise _bad(cfg, name, "must be a positive finite number")
    for name in _RATES:
        if getattr(cfg, name) > 10_000:
            raise _bad(cfg, name, "is above 10 kHz, which no sensor of the rig reaches")
    if cfg.duration_s > 24 * 3600:
        raise _bad(cfg, "duration_s", "is over a day")


def _check_sensors(cfg: SynthConfig) -> None:
    """Speed, sensor noise, LiDAR ranges and field of view, camera clock offset."""
    if not _finite(cfg.speed_mps) or not 0 <= cfg.speed_mps <= 2.5:
        raise _bad(cfg, "speed_mps", "must be within 0–2.5 m/s (the Rover Pro's top speed)")
    for name in ("lidar_range_noise_m", "imu_gyro_noise", "imu_accel_noise"):
        v = getattr(cfg, name)
        if not _finite(v) or v < 0:
            raise _bad(cfg, name, "must be a non-negative finite number")
    if not (_finite(cfg.lidar_min_range_m) and _finite(cfg.lidar_max_range_m)) or not (
        0 < cfg.lidar_min_range_m < cfg.lidar_max_range_m
    ):
        raise _bad(cfg, "lidar_max_range_m", "needs 0 < lidar_min_range_m < lidar_max_range_m")
    if not _finite(cfg.lidar_vfov_deg) or not 1 <= cfg.lidar_vfov_deg <= 120:
        raise _bad(cfg, "lidar_vfov_deg", "must be within 1–120°")
    if not _finite(cfg.camera_offset_ms) or not 0 <= cfg.camera_offset_ms <= 10:
        raise _bad(cfg, "camera_offset_ms", "must be within 0–10 ms")
    if cfg.camera_offset_ms * 1e-3 >= 0.5 / cfg.camera_hz:
        raise _bad(cfg, "camera_offset_ms", "must be under half the camera period")


def _check_world(cfg: SynthConfig) -> None:
    """Trail and terrain sizes, GNSS noise, datum, flags, and the terrain grid's size."""
    if not _finite(cfg.trail_width_m) or not 0.3 <= cfg.trail_width_m <= 4:
        raise _bad(cfg, "trail_width_m", "must be within 0.3–4 m")
    if not _finite(cfg.trail_depth_m) or not 0 <= cfg.trail_depth_m <= 0.3:
        raise _bad(cfg, "trail_depth_m", "must be within 0–0.3 m")
    if not _finite(cfg.terrain_resolution_m) or not 0.01 <= cfg.terrain_resolution_m <= 0.2:
        raise _bad(cfg, "terrain_resolution_m", "must be within 0.01–0.2 m")
    if not _finite(cfg.world_margin_m) or not 20 <= cfg.world_margin_m <= 500:
        raise _bad(cfg, "world_margin_m", "must be within 20–500 m")
    g = cfg.gnss_sigma_m
    if not isinstance(g, tuple) or len(g) != 2 or not all(_finite(v) and v >= 0 for v in g):
        raise _bad(cfg, "gnss_sigma_m", "must be (horizontal, vertical) non-negative metres")
    dt = cfg.datum
    if (
        not isinstance(dt, tuple)
        or len(dt) != 3
        or not all(_finite(v) for v in dt)
        or not -85 <= dt[0] <= 85
        or not -180 <= dt[1] <= 180
    ):
        raise _bad(cfg, "datum", "must be (lat within ±85°, lon within ±180°, height m)")
    if not isinstance(cfg.camera_noise, bool) or not isinstance(cfg.reverse_odd, bool):
        raise ConfigError("SynthConfig.camera_noise and reverse_odd must be booleans")
    # Refuse worlds too large to hold: the fine grid grows with the route.
    route = cfg.speed_mps * cfg.duration_s
    cells = ((route + 40.0) / cfg.terrain_resolution_m) ** 2
    if cells > 6e7:
        raise _bad(cfg, "duration_s", f"drives {route:.0f} m: the terrain grid would be too large")


def sequence_name(cfg: SynthConfig, index: int) -> str:
    """The release-style folder name: ``TOMD_mm_dd_yy_part{index+1}`` (date of start_time, UTC)."""
    if not isinstance(index, (int, np.integer)) or index < 0:
        raise ConfigError(f"sequence index must be a non-negative integer, got {index!r}")
    when = _dt.datetime.fromtimestamp(cfg.start_time_ns // 1_000_000_000, tz=_dt.UTC)
    return f"TOMD_{when:%m_%d_%y}_part{int(index) + 1}"
