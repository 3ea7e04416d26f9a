"""Ray-cast sensors of the synthetic world: stereo cameras and the Ouster-like LiDAR.

Both sensors cast rays into one :class:`Scene` (terrain + primitives) through
:meth:`Scene.cast`, so the camera's depth and the LiDAR's ranges are the same
geometry. Cameras then shade (sun with canopy shadows, sky light, a little
specular sheen) into radiance (cd/m²), which :mod:`._camera` exposes, blurs,
samples, amplifies and develops as the ZED X would; the LiDAR ignores illumination.

Pixel convention: the calibration's K is one-based, so the ray through the
0-based pixel (u, v) is ``K⁻¹ [u+1, v+1, 1]``; projecting its hit point with
``round(K p/z) − (1, 1)`` gives (u, v) back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tomd_datasets.rig import PIXEL_ORIGIN, Calibration
from tomd_datasets.sources.records import OUSTER_DTYPE
from tomd_datasets.synth._motion import Pose
from tomd_datasets.synth._noise import F32, F64, Grid, Tile, make_tile, rng_for
from tomd_datasets.synth._objects import (
    BUSH,
    Primitives,
    expand_rects,
    intersect,
    normals,
)
from tomd_datasets.synth._shadows import ShadowMaps
from tomd_datasets.synth._terrain import Terrain

__all__ = ["GRASS", "SKY", "TRAIL", "Camera", "Hits", "Lidar", "Scene", "SceneLight"]

SKY, GRASS, TRAIL = 0, 1, 2
I64 = npt.NDArray[np.int64]
_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


@dataclass(frozen=True)
class SceneLight:
    """Illumination at one instant.

    Attributes:
        sun_dir: (3,) unit vector towards the sun.
        direct_lux: direct-normal sun illuminance in the open (lux).
        diffuse_lux: horizontal sky illuminance in the open (lux).
        sun_rgb, sky_rgb, horizon_rgb: (3,) colours, unit luminance.
    """

    sun_dir: F64
    direct_lux: float
    diffuse_lux: float
    sun_rgb: F64
    sky_rgb: F64
    horizon_rgb: F64


@dataclass
class Hits:
    """First hits of a ray grid (all arrays (H, W) unless noted).

    ``t`` is the ray parameter (inf = nothing); ``kind`` is SKY, GRASS, TRAIL
    or a primitive material; ``obj`` the primitive index (−1 for terrain);
    ``gx, gy`` the terrain gradient at terrain hits.
    """

    t: F32
    kind: npt.NDArray[np.int8]
    obj: I64
    gx: F32
    gy: F32


class Scene:
    """Terrain, primitives, shadow maps and surface textures of one world."""

    def __init__(self, seed: int, terrain: Terrain, prims: Primitives, edge: Grid) -> None:
        self.terrain = terrain
        self.prims = prims
        #: Signed distance (m) to the trail's edge, negative on the tread (fine grid).
        self.edge = edge
        rng = rng_for(seed, "world/textures")
        self.tex_low: Tile = make_tile(rng, 256, 0.25, (3.2, 1.6))
        self.tex_mid = [make_tile(rng, 512, 0.05, (0.8, 0.32)) for _ in range(3)]
        self.tex_hi = [make_tile(rng, 512, 0.01, (0.04, 0.02)) for _ in range(2)]

    # -- geometry -------------------------------------------------------------
    def cast(
        self,
        origin: F64,
        dirs: F32,
        t_far: float,
        rects: tuple[I64, I64, I64, I64, I64],
    ) -> Hits:
        """First hits of the ray grid ``dirs`` (H, W, 3) from ``origin``.

        ``rects`` = (prim index, r0, r1, c0, c1): the sub-rectangles of the grid
        each primitive's bounding sphere may touch (from the sensor's culling).
        """
        return self.cast_many([(origin, dirs, t_far, rects)])[0]

    def cast_many(
        self, jobs: list[tuple[F64, F32, float, tuple[I64, I64, I64, I64, I64]]]
    ) -> list[Hits]:
        """:meth:`cast` for several ray grids (sensors) at once.

        The terrain is marched for all their rays in one loop, which costs
        about as much as marching the largest alone.
        """
        flats: list[F32] = []
        t_objs: list[F32] = []
        objs: list[I64] = []
        fars: list[F32] = []
        origins: list[F64] = []
        for origin, dirs, t_far, rects in jobs:
            wid = dirs.shape[1]
            flat = dirs.reshape(-1, 3)
            n = flat.shape[0]
            t_obj = np.full(n, np.inf, np.float32)
            obj = np.full(n, -1, np.int64)
            pid, r0, r1, c0, c1 = rects
            if pid.size:
                rect, cell = expand_rects(r0, r1, c0, c1, wid)
                if cell.size:
                    po = pid[rect]
                    tp = intersect(
                        self.prims, po, origin, flat[cell, 0], flat[cell, 1], flat[cell, 2], 0.05
                    )
                    hit = np.isfinite(tp)
                    cell, po, tp = cell[hit], po[hit], tp[hit]
                    np.minimum.at(t_obj, cell, tp)
                    win = tp == t_obj[cell]
                    obj[cell[win]] = po[win]
            flats.append(flat)
            t_objs.append(t_obj)
            objs.append(obj)
            fars.append(np.minimum(t_obj, np.float32(t_far)))
            origins.append(np.broadcast_to(np.asarray(origin, np.float64), (n, 3)))
        t_all, gx_all, gy_all = self.terrain.cast(
            np.concatenate(origins), np.concatenate(flats), np.concatenate(fars)
        )
        out: list[Hits] = []
        start = 0
        for (origin, dirs, t_far, _), flat, t_obj, obj in zip(
            jobs, flats, t_objs, objs, strict=True
        ):
            hgt, wid = dirs.shape[:2]
            n = flat.shape[0]
            t_ter = t_all[start : start + n]
            gx = gx_all[start : start + n]
            gy = gy_all[start : start + n]
            start += n
            kind = np.zeros(n, np.int8)
            is_ter = np.isfinite(t_ter) & (t_ter < t_obj)
            is_obj = np.isfinite(t_obj) & ~is_ter & (t_obj <= t_far)
            kind[is_obj] = self.prims.material[obj[is_obj]]
            t = np.where(is_ter, t_ter, np.where(is_obj, t_obj, np.float32(np.inf))).astype(
                np.float32
            )
            obj[~is_obj] = -1
            if is_ter.any():
                ti = np.flatnonzero(is_ter)
                px = np.float32(origin[0]) + t[ti] * flat[ti, 0]
                py = np.float32(origin[1]) + t[ti] * flat[ti, 1]
                kind[ti] = np.where(self.edge(px, py) < 0, TRAIL, GRASS).astype(np.int8)
            out.append(
                Hits(
                    t=t.reshape(hgt, wid),
                    kind=kind.reshape(hgt, wid),
                    obj=obj.reshape(hgt, wid),
                    gx=gx.reshape(hgt, wid),
                    gy=gy.reshape(hgt, wid),
                )
            )
        return out

    def normals(self, p: F32, kind: npt.NDArray[np.int8], obj: I64, gx: F32, gy: F32) -> F32:
        """Unit normals (N, 3) at hit points ``p`` (N, 3)."""
        nrm = np.empty_like(p)
        nrm[:, 0] = -gx
        nrm[:, 1] = -gy
        nrm[:, 2] = 1.0
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        o = np.flatnonzero(kind >= BUSH)
        if o.size:
            nrm[o] = normals(self.prims, obj[o], p[o])
        return nrm

    # -- materials ------------------------------------------------------------
    def materials(
        self, p: F32, kind: npt.NDArray[np.int8], obj: I64, *, rgb: bool = True
    ) -> tuple[F32, F32]:
        """Linear-RGB albedo (N, 3) and 865 nm reflectivity (N,) at hit points.

        With ``rgb=False`` (the LiDAR) only the reflectivity is computed and the
        albedo is left zero.

        Colour alone is deliberately ambiguous: grass has dry, straw-coloured
        patches, the tread has moss and leaf litter, and both carry fine
        brightness texture, so trail and grass colour distributions overlap.

        The albedos sit in the broadband ranges of the field-spectra compilations
        (Bowker et al., *Spectral reflectances of natural targets for use in remote
        sensing studies*, NASA RP-1139, 1985; the USGS spectral library, Kokaly et
        al. 2017): green grass about 3-6 % in red and blue, 8-12 % in green and
        40-55 % near 865 nm; dry grass and straw 10-20 %, rising towards red, about
        35 % near infrared; bare loam 7-20 %, rising towards red, 25-35 % near
        infrared, about half that when wet (mud); leaf litter like dry soil. The
        ranges are quoted from those compilations as commonly cited; the spectra
        themselves could not be re-read offline. Never tuned to a model's score.
        """
        n = p.shape[0]
        alb = np.zeros((n, 3), np.float32)
        nir = np.zeros(n, np.float32)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        ter = np.flatnonzero((kind == GRASS) | (kind == TRAIL))
        if ter.size:
            tx, ty = x[ter], y[ter]
            hi0 = self.tex_hi[0](tx, ty)
            low = self.tex_low(tx, ty)
            m0 = self.tex_mid[0](tx, ty)
            m1 = self.tex_mid[1](tx, ty)
            m2 = self.tex_mid[2](tx, ty)
            edge = self.edge(tx, ty)
            on_trail = kind[ter] == TRAIL
            # Grass: lush green with dry, straw-coloured patches (a little drier
            # along the trampled border).
            dry = _smooth(0.45 * low + 0.35 * m0 + 0.02) + 0.12 * np.exp(-np.abs(edge) / 0.4)
            np.clip(dry, 0.0, 1.0, out=dry)
            # Tread: soil with moss, mud and leaf-litter patches.
            w_moss = _smooth(0.9 * m1 + 0.3)
            w_mud = _smooth(0.9 * m2 - 0.3) * (1 - w_moss)
            w_lit = _smooth(0.8 * low - 0.6 * m1 - 0.2) * (1 - w_moss) * (1 - w_mud)
            nir_g = 0.48 - 0.12 * dry
            nir_t = 0.27 + 0.13 * w_moss - 0.09 * w_mud + 0.06 * w_lit
            nir[ter] = np.where(on_trail, nir_t, nir_g) * (1.0 + 0.1 * hi0)
            if rgb:
                hi1 = self.tex_hi[1](tx, ty)
                lush = np.array([0.050, 0.095, 0.026], np.float32)
                straw = np.array([0.17, 0.15, 0.095], np.float32)
                grass = lush + dry[:, None] * (straw - lush)
                grass *= (1.0 + 0.35 * hi0)[:, None]
                grass[:, 0] *= 1.0 + 0.12 * hi1
                soil = np.array([0.15, 0.115, 0.068], np.float32)
                mud = np.array([0.075, 0.058, 0.042], np.float32)
                moss = np.array([0.055, 0.088, 0.030], np.float32)
                litter = np.array([0.16, 0.10, 0.05], np.float32)
                tread = soil[None, :] + w_moss[:, None] * (moss - soil)
                tread += w_mud[:, None] * (mud - soil) + w_lit[:, None] * (litter - soil)
                tread *= (1.0 + 0.25 * hi0)[:, None]
                # Grass creeps over the last ~12 cm of the tread, in tufts.
                creep = np.clip(1.0 + edge / 0.12, 0.0, 1.0) * 0.5 * (hi1 > -0.2)
                alb[ter] = np.where(
                    on_trail[:, None], tread + creep[:, None] * (grass - tread), grass
                )
        o = np.flatnonzero(kind >= BUSH)
        if o.size:
            po = obj[o]
            # Texture on objects: sample the tiles on a slanted plane so that
            # vertical surfaces (trunks) are not streaked.
            u = x[o] + 0.7 * z[o]
            v = y[o] - 0.5 * z[o]
            tex = 1.0 + 0.35 * self.tex_hi[0](u * 0.5, v * 0.5) + 0.2 * self.tex_mid[0](u, v)
            if rgb:
                alb[o] = self.prims.albedo[po].astype(np.float32) * tex[:, None]
            nir[o] = self.prims.nir[po].astype(np.float32) * (1.0 + 0.1 * (tex - 1.0))
        np.clip(alb, 0.005, 0.9, out=alb)
        np.clip(nir, 0.02, 1.0, out=nir)
        return alb, nir

    # -- light ----------------------------------------------------------------
    def shade(
        self,
        p: F32,
        nrm: F32,
        view: F32,
        kind: npt.NDArray[np.int8],
        obj: I64,
        albedo: F32,
        light: SceneLight,
        shadows: ShadowMaps,
    ) -> F32:
        """Outgoing radiance (N, 3), in lux/π units, at hit points seen along ``view``."""
        s = np.asarray(light.sun_dir, np.float32)
        o = np.flatnonzero(kind >= BUSH)
        # Terrain hits are on the ground; objects need the ground below them.
        ground = p[:, 2].copy()
        if o.size:
            ground[o] = self.terrain.height(p[o, 0], p[o, 1])
        t_sun = shadows.sun_at(p, ground)
        ndl = np.maximum(nrm @ s, 0.0)
        if o.size and s[2] > 0.02:
            # The ground map counts this object's own foliage below a sunlit
            # point; take it back out (Beer–Lambert factors multiply). The
            # point is on the surface, so the chord back along −s has the
            # closed form t = −2 u·v / v·v in the primitive's unit frame.
            po = obj[o]
            inv = (1.0 / self.prims.axes[po]).astype(np.float32)
            u = (p[o] - self.prims.centre[po].astype(np.float32)) * inv
            v = -s[None, :] * inv
            own = np.maximum(-2.0 * np.sum(u * v, axis=1) / np.sum(v * v, axis=1), 0.0)
            lit = ndl[o] > 0
            boost = np.exp(np.minimum(self.prims.sigma[po].astype(np.float32) * own, 30.0))
            t_sun[o] = np.where(lit, np.minimum(1.0, t_sun[o] * boost), t_sun[o])
        v_sky = shadows.sky_at(p)
        e_sun = np.float32(light.direct_lux) * t_sun * ndl
        e_sky = np.float32(light.diffuse_lux) * v_sky * (0.55 + 0.45 * nrm[:, 2])
        rad = albedo * (
            e_sun[:, None] * light.sun_rgb.astype(np.float32)
            + e_sky[:, None] * light.sky_rgb.astype(np.float32)
        )
        rad *= np.float32(1.0 / np.pi)
        # Sheen: worn soil and grass blades glint towards the sun (glare).
        if light.direct_lux > 0:
            vv = -view / np.sqrt(np.sum(view * view, axis=1, keepdims=True))
            hv = vv + s
            ndh = np.maximum(np.sum(nrm * hv, axis=1), 0.0) / np.maximum(
                np.sqrt(np.sum(hv * hv, axis=1)), np.float32(1e-6)
            )
            k_s = np.where(kind == TRAIL, 0.06, np.where(kind == GRASS, 0.03, 0.015)).astype(
                np.float32
            )
            lobe = ndh * ndh
            lobe *= lobe
            lobe *= lobe  # ndh¹⁶: a broad glint
            spec = k_s * lobe * e_sun / np.float32(np.pi)
            rad += spec[:, None] * light.sun_rgb.astype(np.float32)
        out: F32 = rad.astype(np.float32, copy=False)
        return out

    def sky(self, view: F32, light: SceneLight) -> F32:
        """Sky radiance (N, 3) along directions ``view`` (world, any length)."""
        v = view / np.linalg.norm(view, axis=1, keepdims=True)
        el = np.clip(v[:, 2], -1.0, 1.0)
        # Brighter, hazier towards the horizon; the mean over the hemisphere is ~1.
        grad = (0.55 + 0.95 * np.exp(-np.maximum(el, 0.0) / 0.22)).astype(np.float32)
        w_h = np.exp(-np.maximum(el, 0.0) / 0.3).astype(np.float32)[:, None]
        col = (
            light.sky_rgb.astype(np.float32) * (1 - w_h)
            + light.horizon_rgb.astype(np.float32) * w_h
        )
        rad = col * (grad * np.float32(light.diffuse_lux / np.pi))[:, None]
        if light.direct_lux > 0 and light.sun_dir[2] > -0.05:
            cosang = np.clip(v @ light.sun_dir.astype(np.float32), -1.0, 1.0)
            ang = np.arccos(cosang)
            glow = 0.04 * np.exp(-((ang / 0.12) ** 2)) + 0.6 * np.exp(-((ang / 0.012) ** 2))
            rad += (glow * light.direct_lux / np.pi)[:, None].astype(
                np.float32
            ) * light.sun_rgb.astype(np.float32)
        # Below the horizon (past the world edge): distant ground in haze.
        below = el < 0
        if below.any():
            rad[below] *= 0.35
        out: F32 = rad.astype(np.float32, copy=False)
        return out


def _smooth(x: npt.NDArray[np.floating]) -> F32:
    c = np.clip(x, 0.0, 1.0)
    out: F32 = (c * c * (3.0 - 2.0 * c)).astype(np.float32)
    return out


# -- cameras -------------------------------------------------------------------
class Camera:
    """One rectified pinhole camera of the stereo pair.

    ``p_cam = R p_body + t`` with (R, t) from the calibration; the right camera
    sits ``baseline`` metres along the left camera's +x, so its
    ``t_right = t − (baseline, 0, 0)``. Both use the calibration's K.
    """

    def __init__(self, calib: Calibration, which: str) -> None:
        self.calib = calib
        self.which = which
        w, h = calib.image_size
        self.size = (w, h)
        self.R = calib.R.copy()
        self.t = calib.t.copy()
        if which == "right":
            self.t = self.t - np.array([calib.baseline, 0.0, 0.0])
        #: Camera centre in the body (LiDAR) frame.
        self.centre_body = -self.R.T @ self.t
        k_inv = np.linalg.inv(calib.K)
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.stack([u + PIXEL_ORIGIN, v + PIXEL_ORIGIN, np.ones_like(u)], axis=-1)
        rays = pix @ k_inv.T
        rays /= rays[..., 2:3]  # z = 1: the ray parameter is the z-depth
        self.rays_cam = rays
        self.rays_body = rays @ self.R  # Rᵀ d for each ray
        r = np.hypot(rays[..., 0], rays[..., 1])
        r_max = float(r.max())
        self.vignette = (1.0 - 0.28 * (r / r_max) ** 2).astype(np.float32)

    def world_rays(self, pose: Pose) -> tuple[F64, F32]:
        """Origin (3,) and ray directions (H, W, 3) in the world for ``pose``."""
        origin = pose.to_world(self.centre_body[None, :])[0]
        dirs = (self.rays_body @ pose.rotation.T).astype(np.float32)
        return origin, dirs

    def rects(self, pose: Pose, prims: Primitives) -> tuple[I64, I64, I64, I64, I64]:
        """Pixel rectangles each primitive's bounding sphere can cover."""
        if len(prims) == 0:
            z = np.zeros(0, np.int64)
            return z, z, z, z, z
        c = (pose.to_body(prims.centre) @ self.R.T) + self.t  # camera frame
        r = prims.radius
        k = self.calib.K
        w, h = self.size
        cu0, cu1 = _tangent_range(c[:, 0], c[:, 2], r, k[0, 0], k[0, 2] - PIXEL_ORIGIN, w)
        cv0, cv1 = _tangent_range(c[:, 1], c[:, 2], r, k[1, 1], k[1, 2] - PIXEL_ORIGIN, h)
        ok = (cu1 > cu0) & (cv1 > cv0)
        pid = np.flatnonzero(ok).astype(np.int64)
        return pid, cv0[ok], cv1[ok], cu0[ok], cu1[ok]


def _tangent_range(x: F64, z: F64, r: F64, f: float, c0: float, n: int) -> tuple[I64, I64]:
    """Pixel index range [lo, hi) that rays can hit a sphere through, along one axis.

    In the plane of this axis and the optical axis the sphere is a disc of
    radius r at (x, z); the pixel rays that meet it lie between its two tangents.
    """
    rho = np.hypot(x, z)
    inside = rho <= r
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.arctan2(x, z)
        half = np.arcsin(np.clip(r / rho, 0.0, 1.0))
    lo_a = phi - half
    hi_a = phi + half
    visible = (hi_a > -np.pi / 2) & (lo_a < np.pi / 2)
    lo_a = np.clip(lo_a, -np.pi / 2 + 1e-6, np.pi / 2 - 1e-6)
    hi_a = np.clip(hi_a, -np.pi / 2 + 1e-6, np.pi / 2 - 1e-6)
    lo = np.floor(f * np.tan(lo_a) + c0) - 1
    hi = np.ceil(f * np.tan(hi_a) + c0) + 2
    lo = np.where(inside, 0, np.clip(lo, 0, n))
    hi = np.where(inside, n, np.clip(hi, 0, n))
    hi = np.where(visible | inside, hi, lo)
    return lo.astype(np.int64), hi.astype(np.int64)


# -- LiDAR -----------------------------------------------------------------------
class Lidar:
    """An Ouster-like spinning LiDAR with all channels fired at once.

    Beams are evenly spaced over ``vfov`` (row 0 = top beam, +vfov/2). Column
    ``c`` points at azimuth ``π − 2πc/C`` in the body frame: column 0 looks
    backwards and the sweep turns clockwise seen from above (as the OS1 does),
    so the forward direction is the middle column.
    """

    def __init__(self, beams: int, columns: int, vfov_deg: float = 45.0) -> None:
        self.beams = beams
        self.columns = columns
        half = np.radians(vfov_deg) / 2
        self.elevation = half - np.arange(beams) * (2 * half / (beams - 1))
        self.azimuth = np.pi - 2 * np.pi * np.arange(columns) / columns
        ce, se = np.cos(self.elevation)[:, None], np.sin(self.elevation)[:, None]
        ca, sa = np.cos(self.azimuth)[None, :], np.sin(self.azimuth)[None, :]
        self.dirs_body = np.stack(
            [ce * ca, ce * sa, np.broadcast_to(se, (beams, columns))], axis=-1
        )
        self.half = half

    def rects(
        self, pose: Pose, prims: Primitives, max_range: float
    ) -> tuple[I64, I64, I64, I64, I64]:
        """Beam × column rectangles each primitive's bounding sphere can cover."""
        z = np.zeros(0, np.int64)
        if len(prims) == 0:
            return z, z, z, z, z
        c = pose.to_body(prims.centre)
        r = prims.radius
        dist = np.linalg.norm(c, axis=1)
        near = dist - r < max_range
        rho = np.hypot(c[:, 0], c[:, 1])
        step_el = 2 * self.half / (self.beams - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            el = np.arctan2(c[:, 2], rho)
            d_el = np.arcsin(np.clip(r / dist, 0, 1))
            az = np.arctan2(c[:, 1], c[:, 0])
            d_az = np.arcsin(np.clip(r / rho, 0, 1))
        inside = dist <= r
        row0 = np.floor((self.half - (el + d_el)) / step_el)
        row1 = np.ceil((self.half - (el - d_el)) / step_el) + 1
        row0 = np.where(inside, 0, np.clip(row0, 0, self.beams)).astype(np.int64)
        row1 = np.where(inside, self.beams, np.clip(row1, 0, self.beams)).astype(np.int64)
        ncol = self.columns
        col_step = 2 * np.pi / ncol
        full = inside | (rho <= r)
        c_lo = np.floor((np.pi - (az + d_az)) / col_step)
        c_hi = np.ceil((np.pi - (az - d_az)) / col_step) + 1
        c_lo = np.where(full, 0, c_lo)
        c_hi = np.where(full, ncol, c_hi)
        shift = np.floor(c_lo / ncol) * ncol
        c_lo = c_lo - shift
        c_hi = c_hi - shift
        c_hi = np.minimum(c_hi, c_lo + ncol)
        ok = near & (row1 > row0)
        pid = np.flatnonzero(ok)
        lo, hi = c_lo[ok].astype(np.int64), c_hi[ok].astype(np.int64)
        rr0, rr1 = row0[ok], row1[ok]
        # Split rectangles that wrap past the last column.
        wrap = hi > ncol
        p_all = np.concatenate([pid, pid[wrap]]).astype(np.int64)
        r0_all = np.concatenate([rr0, rr0[wrap]])
        r1_all = np.concatenate([rr1, rr1[wrap]])
        c0_all = np.concatenate([lo, np.zeros(int(wrap.sum()), np.int64)])
        c1_all = np.concatenate([np.minimum(hi, ncol), hi[wrap] - ncol])
        return p_all, r0_all, r1_all, c0_all, c1_all


def lidar_fields(
    lidar: Lidar,
    hits: Hits,
    rng_range: F32,
    albedo_nir: F32,
    cos_inc: F32,
    *,
    period_ns: int,
    min_range: float,
    max_range: float,
    noise_sigma: float,
) -> npt.NDArray[np.void]:
    """Fill an organised OUSTER_DTYPE cloud (beams, columns) from ray hits.

    Args:
        hits: the ray-grid hits (``t`` is the range, directions being unit).
        rng_range: (B, C) standard normal draws for the range noise.
        albedo_nir: (B, C) 865 nm reflectivity at the hits.
        cos_inc: (B, C) |cos| of the incidence angle.
    """
    b, c = lidar.beams, lidar.columns
    out = np.zeros((b, c), OUSTER_DTYPE)
    rng_m = hits.t + np.float32(noise_sigma) * rng_range
    ok = np.isfinite(hits.t) & (rng_m >= min_range) & (rng_m <= max_range)
    d = lidar.dirs_body.astype(np.float32)
    r_ok = np.where(ok, rng_m, 0.0).astype(np.float32)
    out["x"] = d[..., 0] * r_ok
    out["y"] = d[..., 1] * r_ok
    out["z"] = d[..., 2] * r_ok
    # Signal photons: Lambertian return falling with range², with Poisson-like spread.
    rr = np.maximum(r_ok, 0.5)
    signal = 9000.0 * albedo_nir * np.maximum(cos_inc, 0.05) / (rr * rr)
    signal = np.clip(signal * (1.0 + 0.05 * rng_range[::-1, ::-1]), 1.0, 65535.0)
    out["intensity"] = np.where(ok, signal, 0.0).astype(np.float32)
    col_t = (np.arange(c, dtype=np.int64) * period_ns) // c
    out["t"] = np.where(ok, col_t[None, :], 0).astype(np.uint32)
    out["reflectivity"] = np.where(ok, np.clip(np.round(albedo_nir * 100.0), 1, 255), 0).astype(
        np.uint16
    )
    out["ring"] = np.where(ok, np.arange(b, dtype=np.uint16)[:, None], 0).astype(np.uint16)
    # Ambient: the NIR background under a fixed nominal sky (the LiDAR's output
    # does not depend on the scene's lux; see the module docstring).
    out["ambient"] = np.where(ok, np.clip(np.round(40.0 + 160.0 * albedo_nir), 0, 65535), 0).astype(
        np.uint16
    )
    out["range"] = np.where(ok, np.round(r_ok * 1000.0), 0).astype(np.uint32)
    return out
