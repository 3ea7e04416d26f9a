"""A sequence's events in time order (:func:`generate_sequence`): the streams' clocks,
which camera frames get masks, and the IMU, GNSS and command messages."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from tomd_datasets.sources.records import GnssFix, ImuReading, Twist
from tomd_datasets.synth._config import STREAMS, SynthConfig
from tomd_datasets.synth._motion import enu_to_geodetic
from tomd_datasets.synth._noise import rng_for
from tomd_datasets.synth._world import RenderResult, TrailWorld, sequence_world

__all__ = ["Event", "generate_sequence", "mask_stamps"]

I64 = npt.NDArray[np.int64]


class Event(NamedTuple):
    """One message of a synthetic sequence.

    ``value`` by stream: ``lidar`` → OUSTER_DTYPE array (beams, columns),
    row 0 the top beam; ``left``/``right`` → H×W×3 uint8 RGB; ``mask`` → H×W
    bool traversable mask of the left image with the same timestamp;
    ``imu`` → :class:`ImuReading`; ``gnss`` → :class:`GnssFix`; ``lux`` →
    float; ``cmd_vel`` → :class:`Twist`.
    """

    timestamp_ns: int
    stream: str
    value: Any


def _times(cfg: SynthConfig, stream: str) -> I64:
    n = cfg.count(stream)
    hz = cfg.rate(stream)
    k = np.arange(n, dtype=np.float64)
    return cfg.start_time_ns + np.round(k * (1e9 / hz)).astype(np.int64)


def _camera_times(cfg: SynthConfig, index: int) -> I64:
    """Camera frame times: the nominal grid plus a per-frame offset within ±camera_offset_ms.

    The first frame's offset is taken non-negative so that no camera frame
    precedes the first LiDAR frame (the sequence's start).
    """
    base = _times(cfg, "left")
    rng = rng_for(cfg.seed, "seq/camera-offsets", index)
    off = np.round(rng.uniform(-1.0, 1.0, base.size) * cfg.camera_offset_ms * 1e6).astype(np.int64)
    off[0] = abs(int(off[0]))
    return base + off


def _nearest_frame(t_cam: I64, t: I64) -> npt.NDArray[np.integer[Any]]:
    """Index of the camera frame nearest each time of ``t`` (the earlier one on a tie)."""
    j = np.clip(np.searchsorted(t_cam, t), 1, max(1, t_cam.size - 1))
    if t_cam.size > 1:
        j = np.where(np.abs(t_cam[j - 1] - t) <= np.abs(t_cam[j] - t), j - 1, j)
    else:
        j = np.zeros_like(t)
    return j


def _mask_frames(cfg: SynthConfig, t_lidar: I64, t_cam: I64) -> npt.NDArray[np.intp]:
    """Indices of the camera frames that get a mask: the nearest to each annotated LiDAR frame."""
    j = _nearest_frame(t_cam, t_lidar[:: cfg.annotate_every])
    out: npt.NDArray[np.intp] = np.unique(j).astype(np.intp)
    return out


def mask_stamps(cfg: SynthConfig, index: int) -> I64:
    """The stamps (ns) of sequence ``index``'s masks, as :func:`generate_sequence` writes them."""
    cfg = cfg.validated()
    t_cam = _camera_times(cfg, index)
    out: I64 = t_cam[_mask_frames(cfg, _times(cfg, "lidar"), t_cam)]
    return out


class _Frames:
    """The sequence's LiDAR sweeps and camera pairs, rendered lazily and shared.

    Each LiDAR frame is cast together with its nearest camera frame (one
    marching loop for three sensors) unless that frame was already rendered.
    """

    def __init__(self, world: TrailWorld, t_lidar: I64, t_cam: I64) -> None:
        self.world = world
        self.t_lidar = t_lidar
        self.t_cam = t_cam
        self.jl = _nearest_frame(t_cam, t_lidar)
        self.pairs: dict[int, tuple[RenderResult, RenderResult]] = {}
        self.scans: dict[int, npt.NDArray[np.void]] = {}
        # The first LiDAR frame paired with each camera frame.
        self.lidar_of = {int(j): k for k, j in reversed(list(enumerate(self.jl.tolist())))}

    def pair(self, k: int) -> tuple[RenderResult, RenderResult]:
        """Both camera images of camera frame ``k``."""
        pairs, scans = self.pairs, self.scans
        if k not in pairs:
            kl = self.lidar_of.get(k)
            if kl is not None and kl not in scans:
                scans[kl], left, right = self.world.frame(int(self.t_lidar[kl]), int(self.t_cam[k]))
                pairs[k] = (left, right)
            else:
                pairs[k] = self.world.render_pair(int(self.t_cam[k]))
        return pairs[k]

    def scan(self, k: int) -> npt.NDArray[np.void]:
        """LiDAR sweep ``k`` (each is asked for once)."""
        if k in self.scans:
            return self.scans.pop(k)
        j = int(self.jl[k])
        if j in self.pairs:
            return self.world.lidar_scan(int(self.t_lidar[k]))
        lid, left, right = self.world.frame(int(self.t_lidar[k]), int(self.t_cam[j]))
        self.pairs[j] = (left, right)
        return lid

    def drop_before(self, k: int) -> None:
        """Keep memory flat: camera frames before ``k - 1`` are done with."""
        for old in [j for j in self.pairs if j < k - 1]:
            del self.pairs[old]


def _merged_order(streams: dict[str, I64]) -> tuple[I64, I64, I64, npt.NDArray[np.intp]]:
    """Every stream's times, stream numbers and per-stream indices, and their time order.

    Ties keep :data:`STREAMS` order.
    """
    order_t = np.concatenate([streams[s] for s in STREAMS])
    order_s = np.concatenate([np.full(streams[s].size, i, np.int64) for i, s in enumerate(STREAMS)])
    order_k = np.concatenate([np.arange(streams[s].size, dtype=np.int64) for s in STREAMS])
    return order_t, order_s, order_k, np.lexsort((order_s, order_t))


def generate_sequence(cfg: SynthConfig, index: int) -> Iterator[Event]:
    """Every event of sequence ``index``, in non-decreasing timestamp order.

    Deterministic from ``(cfg, index)``. Events of equal timestamp come in
    :data:`STREAMS` order (so a mask follows its left image). Images are
    rendered lazily as the iterator reaches them.
    """
    world = sequence_world(cfg, index)
    cfg = world.cfg
    t_lidar = _times(cfg, "lidar")
    t_cam = _camera_times(cfg, index)
    mask_frames = _mask_frames(cfg, t_lidar, t_cam)
    streams: dict[str, I64] = {
        "lidar": t_lidar,
        "left": t_cam,
        "right": t_cam,
        "mask": t_cam[mask_frames],
        "imu": _times(cfg, "imu"),
        "gnss": _times(cfg, "gnss"),
        "lux": _times(cfg, "lux"),
        "cmd_vel": _times(cfg, "cmd_vel"),
    }
    order_t, order_s, order_k, order = _merged_order(streams)
    imu = _imu_readings(world, streams["imu"])
    gnss = _gnss_fixes(world, streams["gnss"])
    cmd = _commands(world, streams["cmd_vel"])
    frames = _Frames(world, t_lidar, t_cam)
    for i in order:
        s = STREAMS[int(order_s[i])]
        k = int(order_k[i])
        ts = int(order_t[i])
        if s == "lidar":
            yield Event(ts, s, frames.scan(k))
        elif s == "left":
            frames.drop_before(k)
            yield Event(ts, s, frames.pair(k)[0].rgb)
        elif s == "right":
            yield Event(ts, s, frames.pair(k)[1].rgb)
        elif s == "mask":
            yield Event(ts, s, frames.pair(int(mask_frames[k]))[0].mask)
        elif s == "imu":
            yield Event(ts, s, imu[k])
        elif s == "gnss":
            yield Event(ts, s, gnss[k])
        elif s == "lux":
            yield Event(ts, s, world.lux_at(ts))
        else:
            yield Event(ts, s, cmd[k])


def _imu_readings(world: TrailWorld, times: npt.NDArray[np.int64]) -> list[ImuReading]:
    """IMU messages: truth + constant bias + white noise (+ motor vibration when moving)."""
    cfg = world.cfg
    q, w, f = world.imu_truth(times)
    rng = rng_for(cfg.seed, "seq/imu", world.index)
    gyro_bias = rng.normal(0.0, 0.3 * cfg.imu_gyro_noise, 3)
    acc_bias = rng.normal(0.0, 0.5 * cfg.imu_accel_noise, 3)
    vib = 0.04 * min(1.0, cfg.speed_mps / 0.2)
    w = w + gyro_bias + rng.normal(0.0, 1.0, w.shape) * cfg.imu_gyro_noise
    f = f + acc_bias + rng.normal(0.0, 1.0, f.shape) * math.hypot(cfg.imu_accel_noise, vib)
    return [
        ImuReading(
            orientation=(float(a[0]), float(a[1]), float(a[2]), float(a[3])),
            angular_velocity=(float(b[0]), float(b[1]), float(b[2])),
            linear_acceleration=(float(c[0]), float(c[1]), float(c[2])),
        )
        for a, b, c in zip(q, w, f, strict=True)
    ]


def _gnss_fixes(world: TrailWorld, times: npt.NDArray[np.int64]) -> list[GnssFix]:
    """RTK fixes of the antenna: cm-level white noise, diagonal covariance."""
    cfg = world.cfg
    p = world.gnss_truth(times)
    sh, sv = cfg.gnss_sigma_m
    rng = rng_for(cfg.seed, "seq/gnss", world.index)
    noise = rng.normal(0.0, 1.0, p.shape) * np.array([sh, sh, sv])
    e, n, u = (p + noise).T
    lat, lon, alt = enu_to_geodetic(e, n, u, cfg.datum)
    cov = (sh * sh, 0.0, 0.0, 0.0, sh * sh, 0.0, 0.0, 0.0, sv * sv)
    return [
        GnssFix(
            latitude=float(a),
            longitude=float(b),
            altitude=float(c),
            status=2,
            covariance=cov,
            covariance_type=2,
        )
        for a, b, c in zip(lat, lon, alt, strict=True)
    ]


def _commands(world: TrailWorld, times: npt.NDArray[np.int64]) -> list[Twist]:
    """Tele-operation commands: forward speed and yaw rate (leading the motion slightly)."""
    tau = (times - world.cfg.start_time_ns) * 1e-9
    v, yaw_rate = world.trajectory.command(tau)
    return [
        Twist(linear=(float(a), 0.0, 0.0), angular=(0.0, 0.0, float(b)))
        for a, b in zip(v, yaw_rate, strict=True)
    ]
