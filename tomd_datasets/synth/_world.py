"""The world of one sequence (:class:`TrailWorld`): the seed's shared geometry, this run's
drive and light, and the sensors that observe them (cameras, LiDAR, lux meter, IMU, GNSS).

All sensors ray-cast one geometry (:mod:`._geometry`), so LiDAR points projected with
the paper's ``(u, v) = round(K p'/z') − (1, 1)`` land on pixels whose rendered depth
matches. Illumination drives both the lux meter and the camera's exposure; the LiDAR
is blind to it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import ConfigError
from tomd_datasets.rig import Calibration, default_calibration
from tomd_datasets.synth._camera import (
    CameraModel,
    Exposure,
    auto_exposure,
    develop,
    fixed_pattern,
    motion_kernel,
    veiling_glare,
)
from tomd_datasets.synth._config import SynthConfig
from tomd_datasets.synth._geometry import sun_shadows, world_geometry
from tomd_datasets.synth._light import Lighting, day_of_year, lighting_for
from tomd_datasets.synth._motion import Pose, Trajectory
from tomd_datasets.synth._noise import F32, F64, rng_for
from tomd_datasets.synth._objects import Primitives
from tomd_datasets.synth._render import (
    TRAIL,
    Camera,
    Hits,
    Lidar,
    SceneLight,
    lidar_fields,
)
from tomd_datasets.synth._trail import Trail

__all__ = ["ZED_X", "RenderResult", "TrailWorld", "sequence_world"]

_CAMERAS = ("left", "right")
_LUX_MAX = 83_000.0  # the Yoctopuce Light V4's ceiling (lux)

#: The rig's camera (one ZED X eye), as the synthetic world renders it.
ZED_X = CameraModel()


class RenderResult(NamedTuple):
    """One rendered camera frame.

    Attributes:
        rgb: (H, W, 3) uint8 sRGB image.
        depth: (H, W) float32 z-depth (m) in this camera's frame; 0 = sky / no hit.
        mask: (H, W) bool, True where the first surface hit is the trail's tread.
        exposure: linear value per unit radiance the auto-exposure chose.
        gain: analogue gain (1 = base; higher means noisier).
    """

    rgb: npt.NDArray[np.uint8]
    depth: F32
    mask: npt.NDArray[np.bool_]
    exposure: float
    gain: float


class TrailWorld:
    """The world of one sequence: shared geometry, this run's drive and lighting.

    Args:
        cfg: the set's configuration.
        index: sequence index (0-based).
        lighting: override the sequence's lighting (same geometry and drive),
            e.g. to compare sensors under different light.
        camera: the camera model (default :data:`ZED_X`).

    Attributes:
        calibration: the default rig scaled to ``cfg.image_size``.
        lighting: this sequence's :class:`Lighting`.
        reverse: whether this run drives the route backwards.
    """

    def __init__(
        self,
        cfg: SynthConfig,
        index: int,
        *,
        lighting: Lighting | None = None,
        camera: CameraModel | None = None,
    ) -> None:
        cfg = cfg.validated()
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool) or index < 0:
            raise ConfigError(f"sequence index must be a non-negative integer, got {index!r}")
        self.cfg = cfg
        self.index = int(index)
        route = cfg.speed_mps * cfg.duration_s
        self._geo = world_geometry(
            cfg.seed,
            round(route, 6),
            cfg.trail_width_m,
            cfg.trail_depth_m,
            cfg.terrain_resolution_m,
            cfg.world_margin_m,
        )
        self.reverse = bool(cfg.reverse_odd and self.index % 2 == 1)
        self.trajectory = Trajectory(
            cfg.seed,
            self.index,
            self._geo.trail,
            self._geo.terrain,
            duration=cfg.duration_s,
            speed=cfg.speed_mps,
            reverse=self.reverse,
            s_start=self._geo.s_start,
            route_length=self._geo.s_end,
        )
        self.lighting = (
            lighting
            if lighting is not None
            else lighting_for(
                cfg.seed, self.index, latitude_deg=cfg.datum[0], day=day_of_year(cfg.start_time_ns)
            )
        )
        self.camera = camera if camera is not None else ZED_X
        sd = self.lighting.sun_dir
        self._shadow = sun_shadows(self._geo, cfg.seed, (float(sd[0]), float(sd[1]), float(sd[2])))
        self.calibration: Calibration = default_calibration().scaled(*cfg.image_size)
        self._cams = {name: Camera(self.calibration, name) for name in _CAMERAS}
        self._lidar = Lidar(cfg.lidar_beams, cfg.lidar_columns, cfg.lidar_vfov_deg)

    def with_lighting(self, lighting: Lighting) -> TrailWorld:
        """The same world and drive under other light."""
        return TrailWorld(self.cfg, self.index, lighting=lighting, camera=self.camera)

    def at_lux(self, t_ns: int, lux: float) -> TrailWorld:
        """This world under its light scaled so the lux meter reads ``lux`` at ``t_ns``."""
        now = self.lux_at(t_ns)
        if not lux > 0 or now <= 0:
            raise ConfigError(f"cannot scale the light to {lux!r} lx (the meter reads {now} lx)")
        f = lux / now
        lit = dataclasses.replace(
            self.lighting,
            direct_lux=self.lighting.direct_lux * f,
            diffuse_lux=self.lighting.diffuse_lux * f,
        )
        return self.with_lighting(lit)

    # -- time and pose ----------------------------------------------------------
    def _tau(self, t_ns: int) -> float:
        return (int(t_ns) - self.cfg.start_time_ns) * 1e-9

    def pose_at(self, t_ns: int) -> Pose:
        """Pose of the LiDAR (body) frame at ``t_ns`` (clamped 2 s beyond the sequence)."""
        return self.trajectory.pose(self._tau(t_ns))

    def camera_pose(self, t_ns: int, camera: str = "left") -> tuple[F64, F64]:
        """``(R_world_from_camera (3, 3), centre (3,))`` of a camera at ``t_ns``."""
        cam = self._camera(camera)
        pose = self.pose_at(t_ns)
        return pose.rotation @ cam.R.T, pose.to_world(cam.centre_body[None, :])[0]

    @property
    def route_span(self) -> tuple[float, float]:
        """Arc lengths (m) of the route's ends along the trail (forward runs start at the first)."""
        return self._geo.s_start, self._geo.s_end

    @property
    def trail(self) -> Trail:
        return self._geo.trail

    @property
    def primitives(self) -> Primitives:
        return self._geo.prims

    def height_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> F32:
        """Terrain height (m, world z) at world points (x, y)."""
        return self._geo.terrain.height(np.asarray(x, np.float32), np.asarray(y, np.float32))

    def trail_edge_distance(self, x: npt.ArrayLike, y: npt.ArrayLike) -> F32:
        """Signed distance (m) from world points to the trail's edge (< 0 on the tread)."""
        return self._geo.terrain.edge(np.asarray(x, np.float32), np.asarray(y, np.float32))

    # -- cameras ------------------------------------------------------------------
    def _camera(self, camera: str) -> Camera:
        if camera not in self._cams:
            raise ConfigError(f"unknown camera {camera!r}; expected 'left' or 'right'")
        return self._cams[camera]

    def _camera_jobs(
        self, t_ns: int, cameras: tuple[str, ...]
    ) -> list[tuple[Camera, F64, F32, tuple[F64, F32, float, Any]]]:
        pose = self.pose_at(t_ns)
        out = []
        for name in cameras:
            cam = self._camera(name)
            origin, dirs = cam.world_rays(pose)
            out.append((cam, origin, dirs, (origin, dirs, 1.0e4, cam.rects(pose, self._geo.prims))))
        return out

    def _cast_cameras(
        self, t_ns: int, cameras: tuple[str, ...]
    ) -> list[tuple[Camera, F64, F32, Hits]]:
        jobs = self._camera_jobs(t_ns, cameras)
        hits = self._geo.scene.cast_many([j for _, _, _, j in jobs])
        return [(c, o, d, h) for (c, o, d, _), h in zip(jobs, hits, strict=True)]

    def camera_depth(self, t_ns: int, camera: str = "left") -> F32:
        """True z-depth (m) of every pixel in ``camera``'s frame, (H, W) float32; 0 = sky."""
        hits = self._cast_cameras(t_ns, (camera,))[0][3]
        return np.where(np.isfinite(hits.t), hits.t, 0.0).astype(np.float32)

    def render(self, t_ns: int, camera: str = "left") -> RenderResult:
        """Render ``camera`` at ``t_ns``: image, true depth, trail mask, exposure."""
        return self._develop(t_ns, *self._cast_cameras(t_ns, (camera,))[0])

    def render_pair(self, t_ns: int) -> tuple[RenderResult, RenderResult]:
        """Render the left and right cameras at ``t_ns`` (faster than two :meth:`render` calls)."""
        left, right = self._cast_cameras(t_ns, _CAMERAS)
        return self._develop(t_ns, *left), self._develop(t_ns, *right)

    def _develop(self, t_ns: int, cam: Camera, origin: F64, dirs: F32, hits: Hits) -> RenderResult:
        scene = self._geo.scene
        hgt, wid = hits.t.shape
        light = self.lighting.at(self._tau(t_ns))
        flat_d = dirs.reshape(-1, 3)
        t = hits.t.reshape(-1)
        hit = np.flatnonzero(np.isfinite(t))
        rad = np.empty((hgt * wid, 3), np.float32)
        if hit.size:
            p = (origin.astype(np.float32) + t[hit, None] * flat_d[hit]).astype(np.float32)
            kind = hits.kind.reshape(-1)[hit]
            obj = hits.obj.reshape(-1)[hit]
            nrm = scene.normals(p, kind, obj, hits.gx.reshape(-1)[hit], hits.gy.reshape(-1)[hit])
            albedo, _ = scene.materials(p, kind, obj)
            rad[hit] = scene.shade(p, nrm, flat_d[hit], kind, obj, albedo, light, self._shadow)
        miss = np.flatnonzero(~np.isfinite(t))
        if miss.size:
            rad[miss] = scene.sky(flat_d[miss], light)
        rad = rad.reshape(hgt, wid, 3)
        model = self.camera
        # Meter on the lower two thirds, as the ZED's auto-exposure region does.
        lum = rad[hgt // 3 :: 2, ::2] @ np.array([0.2126, 0.7152, 0.0722], np.float32)
        expo: Exposure = auto_exposure(lum, model)
        noisy = self.cfg.camera_noise
        rgb = develop(
            rad,
            expo,
            model,
            vignette=cam.vignette,
            pattern=fixed_pattern(self.cfg.seed, cam.which, (wid, hgt), model) if noisy else None,
            rng=(
                rng_for(self.cfg.seed, f"seq/noise/{cam.which}", self.index, int(t_ns))
                if noisy
                else None
            ),
            veil_cd_m2=self._veil(t_ns, cam, origin, light, float(lum.mean())),
            blur=self._motion_blur(t_ns, cam, expo.time_s) if model.vibration_blur else None,
        )
        depth = np.where(np.isfinite(hits.t), hits.t, 0.0).astype(np.float32)
        return RenderResult(
            rgb=rgb, depth=depth, mask=hits.kind == TRAIL, exposure=expo.time_s, gain=expo.gain
        )

    def _optical_axis(self, t_ns: int, cam: Camera) -> F64:
        """The camera's viewing direction (world, unit) at ``t_ns``."""
        axis: F64 = self.pose_at(t_ns).rotation @ (cam.R.T @ np.array([0.0, 0.0, 1.0]))
        return axis

    def _veil(
        self, t_ns: int, cam: Camera, origin: F64, light: SceneLight, mean_lum: float
    ) -> float:
        """Veiling glare (cd/m²): lens flare of the view plus the sun's veil."""
        sun_lux = 0.0
        angle = 90.0
        if light.direct_lux > 0:
            s = np.asarray(light.sun_dir, np.float64)
            cos_a = float(self._optical_axis(t_ns, cam) @ s)
            if cos_a > 0:
                p = origin.astype(np.float32)[None, :]
                ground = self.height_at(p[:, 0], p[:, 1])
                t_sun = float(self._shadow.sun_at(p, ground)[0])
                sun_lux = light.direct_lux * t_sun * cos_a
                angle = math.degrees(math.acos(min(cos_a, 1.0)))
        return veiling_glare(mean_lum, sun_lux, angle, self.camera)

    def _motion_blur(self, t_ns: int, cam: Camera, exposure_s: float) -> F32 | None:
        """The line kernel of the image's motion during the exposure (global shutter).

        A point 3 m ahead on the optical axis at mid-exposure, projected at the
        exposure's start and end: rotation (turns, pitching and vibration over
        the grass) dominates; the forward drive barely moves the centre.
        """
        half = round(exposure_s * 0.5e9)
        p0, p1 = self.pose_at(t_ns - half), self.pose_at(t_ns + half)
        mid = self.pose_at(t_ns)
        centre = mid.to_world(cam.centre_body[None, :])[0]
        target = centre + 3.0 * self._optical_axis(t_ns, cam)
        k = self.calibration.K
        uv = []
        for pose in (p0, p1):
            pc = cam.R @ pose.to_body(target[None, :])[0] + cam.t
            uv.append((k[0, 0] * pc[0] / pc[2], k[1, 1] * pc[1] / pc[2]))
        return motion_kernel(uv[1][0] - uv[0][0], uv[1][1] - uv[0][1])

    # -- LiDAR ------------------------------------------------------------------------
    def lidar_scan(self, t_ns: int) -> npt.NDArray[np.void]:
        """The LiDAR sweep at ``t_ns``: OUSTER_DTYPE (beams, columns), zeros for no return."""
        return self.lidar_scan_at(self.pose_at(t_ns), t_ns)

    def lidar_scan_at(self, pose: Pose, t_ns: int) -> npt.NDArray[np.void]:
        """The LiDAR sweep from an explicit ``pose``; range noise is seeded by ``t_ns``."""
        job = self._lidar_job(pose)
        return self._lidar_finish(job, self._geo.scene.cast_many([job])[0], t_ns)

    def frame(
        self, t_lidar: int, t_camera: int
    ) -> tuple[npt.NDArray[np.void], RenderResult, RenderResult]:
        """LiDAR sweep at ``t_lidar`` and both camera frames at ``t_camera``, cast together.

        Identical to :meth:`lidar_scan` and :meth:`render_pair` (every ray is
        marched on its own), but the three sensors share one marching loop.
        """
        lid_job = self._lidar_job(self.pose_at(t_lidar))
        cams = self._camera_jobs(t_camera, _CAMERAS)
        hits = self._geo.scene.cast_many([lid_job] + [j for _, _, _, j in cams])
        scan = self._lidar_finish(lid_job, hits[0], t_lidar)
        (lc, lo, ld, _), (rc, ro, rd, _) = cams
        left = self._develop(t_camera, lc, lo, ld, hits[1])
        right = self._develop(t_camera, rc, ro, rd, hits[2])
        return scan, left, right

    def _lidar_job(self, pose: Pose) -> tuple[F64, F32, float, Any]:
        dirs = (self._lidar.dirs_body @ pose.rotation.T).astype(np.float32)
        rects = self._lidar.rects(pose, self._geo.prims, self.cfg.lidar_max_range_m)
        return (pose.position, dirs, self.cfg.lidar_max_range_m * 1.05, rects)

    def _lidar_finish(
        self, job: tuple[F64, F32, float, Any], hits: Hits, t_ns: int
    ) -> npt.NDArray[np.void]:
        lid = self._lidar
        cfg = self.cfg
        scene = self._geo.scene
        origin, dirs = job[0], job[1]
        t = hits.t.reshape(-1)
        n = t.size
        nir = np.zeros(n, np.float32)
        cos_inc = np.zeros(n, np.float32)
        hit = np.flatnonzero(np.isfinite(t))
        flat_d = dirs.reshape(-1, 3)
        if hit.size:
            p = (origin.astype(np.float32) + t[hit, None] * flat_d[hit]).astype(np.float32)
            kind = hits.kind.reshape(-1)[hit]
            obj = hits.obj.reshape(-1)[hit]
            nrm = scene.normals(p, kind, obj, hits.gx.reshape(-1)[hit], hits.gy.reshape(-1)[hit])
            _, nir_h = scene.materials(p, kind, obj, rgb=False)
            nir[hit] = nir_h
            cos_inc[hit] = np.abs(np.sum(nrm * flat_d[hit], axis=1))
        rng = rng_for(cfg.seed, "seq/lidar", self.index, int(t_ns))
        draws = rng.standard_normal((lid.beams, lid.columns), dtype=np.float32)
        period = round(1e9 / cfg.lidar_hz)
        return lidar_fields(
            lid,
            hits,
            draws,
            nir.reshape(lid.beams, lid.columns),
            cos_inc.reshape(lid.beams, lid.columns),
            period_ns=period,
            min_range=cfg.lidar_min_range_m,
            max_range=cfg.lidar_max_range_m,
            noise_sigma=cfg.lidar_range_noise_m,
        )

    # -- illumination ---------------------------------------------------------------
    #: The lux meter sits on top of the payload, facing up (body frame, m).
    LUX_SENSOR = (-0.05, 0.0, 0.22)

    def lux_at(self, t_ns: int) -> float:
        """Illuminance (lux) at the robot's lux meter at ``t_ns``, 0.01 lx resolution.

        ``(direct·T_sun·cos θ + diffuse·V_sky)`` × clouds × dusk fading, where
        T_sun is the canopy transmission towards the sun and V_sky the visible
        sky fraction at the sensor; ±0.5 % sensor noise; clipped at 83 klx.
        """
        tau = self._tau(t_ns)
        pose = self.pose_at(t_ns)
        light = self.lighting.at(tau)
        p = pose.to_world(np.array([self.LUX_SENSOR]))[0].astype(np.float32)
        ground = self.height_at(p[:1], p[1:2])
        t_sun = float(self._shadow.sun_at(p[None, :], ground)[0])
        v_sky = float(self._shadow.sky_at(p[None, :])[0])
        up = pose.rotation[:, 2]
        cos_t = max(0.0, float(up @ light.sun_dir))
        lux = light.direct_lux * t_sun * cos_t + light.diffuse_lux * v_sky
        noise = rng_for(self.cfg.seed, "seq/lux", self.index, int(t_ns)).standard_normal()
        lux *= 1.0 + 0.005 * float(noise)
        return round(min(max(lux, 0.0), _LUX_MAX), 2)

    # -- IMU, GNSS, commands (vectorised, noise-free) ----------------------------------
    def imu_truth(self, t_ns: npt.ArrayLike) -> tuple[F64, F64, F64]:
        """Noise-free IMU at times ``t_ns`` (see :meth:`Trajectory.imu_truth`)."""
        tau = (np.asarray(t_ns, np.int64) - self.cfg.start_time_ns) * 1e-9
        return self.trajectory.imu_truth(tau)

    #: GNSS antenna on the payload mast (body frame, m).
    GNSS_ANTENNA = (-0.1, 0.0, 0.25)

    def gnss_truth(self, t_ns: npt.ArrayLike) -> F64:
        """Noise-free antenna positions (N, 3) in world ENU at times ``t_ns``."""
        tau = (np.asarray(t_ns, np.int64) - self.cfg.start_time_ns) * 1e-9
        pos, rot, _, _ = self.trajectory.state(np.atleast_1d(tau))
        out: F64 = pos + rot @ np.array(self.GNSS_ANTENNA)
        return out


def sequence_world(cfg: SynthConfig, index: int) -> TrailWorld:
    """The :class:`TrailWorld` of sequence ``index`` of the set ``cfg``."""
    cfg = cfg.validated()
    if (
        not isinstance(index, (int, np.integer))
        or isinstance(index, bool)
        or not 0 <= index < cfg.sequences
    ):
        raise ConfigError(f"sequence index {index!r} is outside 0..{cfg.sequences - 1}")
    return TrailWorld(cfg, int(index))
