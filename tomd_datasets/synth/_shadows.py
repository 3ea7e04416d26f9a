"""Canopy shadow maps: foliage transmission towards the sun and the sky, on ground grids.

The optical depth ``τ`` of foliage along the sun direction is accumulated on a
ground grid (Beer–Lambert: ``T = exp(−τ)``, with a gap texture so that crowns
let sun-flecks through); a point above ground looks the grid up where its own
sun ray meets the ground. Sky visibility is the same transmission averaged over
sky directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tomd_datasets.synth._noise import F32, F64, Grid, LatticeField, rng_for
from tomd_datasets.synth._objects import I64, Primitives, expand_rects
from tomd_datasets.synth._terrain import Terrain

__all__ = ["ShadowMaps", "chords", "shadow_maps", "sky_map"]


def chords(prims: Primitives, obj: I64, p: F64, s: F64) -> F64:
    """Length (m) of the sun ray ``p + t·s`` (t ≥ 0, unit s) inside each primitive."""
    c = prims.centre[obj]
    a = prims.axes[obj]
    o = p - c
    is_cyl = prims.cyl[obj]
    inv = 1.0 / a
    inv[:, 2] = np.where(is_cyl, 0.0, inv[:, 2])
    u = o * inv
    v = s[None, :] * inv
    qa = np.sum(v * v, axis=1)
    qb = np.sum(u * v, axis=1)
    qc = np.sum(u * u, axis=1) - 1.0
    disc = qb * qb - qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        t1 = (-qb - sq) / qa
        t2 = (-qb + sq) / qa
    # Cylinders: clip the wall interval to the trunk's height slab.
    if is_cyl.any():
        with np.errstate(invalid="ignore", divide="ignore"):
            za = (-a[:, 2] - o[:, 2]) / s[2]
            zb = (a[:, 2] - o[:, 2]) / s[2]
        zlo = np.minimum(za, zb)
        zhi = np.maximum(za, zb)
        t1 = np.where(is_cyl, np.maximum(t1, zlo), t1)
        t2 = np.where(is_cyl, np.minimum(t2, zhi), t2)
    t1 = np.maximum(t1, 0.0)
    out = np.where((disc > 0) & (qa > 0), np.maximum(t2 - t1, 0.0), 0.0)
    return np.nan_to_num(out, nan=0.0, posinf=0.0)


@dataclass(frozen=True)
class ShadowMaps:
    """Foliage transmission towards the sun and towards the sky, on ground grids.

    Attributes:
        sun: fine grid of ``exp(−τ_sun)`` at ground level near the route (1 = full sun).
        sun_far: the same, coarse, over the whole world.
        sky: grid of sky-visibility fraction at ground level (1 = open sky).
        sun_dir: (3,) unit vector towards the sun (z may be ≤ 0: no direct light).
    """

    sun: Grid
    sun_far: Grid
    sky: Grid
    sun_dir: F64

    def sun_at(self, p: F32, ground: F32) -> F32:
        """Sun transmission at points ``p`` (N, 3) whose ground height is ``ground``."""
        s = self.sun_dir
        if s[2] <= 0.02:
            return np.zeros(p.shape[0], np.float32)
        # Follow the sun ray down to the ground: it meets the same foliage above p.
        k = (p[:, 2] - ground) / np.float32(s[2])
        gx = p[:, 0] - k * np.float32(s[0])
        gy = p[:, 1] - k * np.float32(s[1])
        out = self.sun(gx, gy)
        inside = self.sun.inside(gx, gy)
        if not inside.all():
            o = np.flatnonzero(~inside)
            out[o] = self.sun_far(gx[o], gy[o])
        return out

    def sky_at(self, p: F32) -> F32:
        return self.sky(p[:, 0], p[:, 1])


def _optical_depth(
    prims: Primitives,
    terrain: Terrain,
    s: F64,
    bounds: tuple[float, float, float, float],
    res: float,
    gaps: LatticeField | None,
) -> tuple[F64, F64, F64]:
    """Optical depth τ along direction ``s`` for every node of a ground grid."""
    x0, y0, x1, y1 = bounds
    xs = np.arange(x0, x1 + res, res)
    ys = np.arange(y0, y1 + res, res)
    tau = np.zeros(xs.size * ys.size)
    if len(prims) and s[2] > 0.02:
        # Footprint of each primitive's bounding sphere along s, on the ground
        # (taken at the primitive's lowest point, so the box is conservative).
        c = prims.centre
        r = prims.radius
        lo_z = terrain.z_min
        k_lo = np.maximum(c[:, 2] - r - terrain.z_max, 0.0) / s[2]
        k_hi = (c[:, 2] + r - lo_z) / s[2]
        fx = np.stack([c[:, 0] - k_lo * s[0], c[:, 0] - k_hi * s[0]])
        fy = np.stack([c[:, 1] - k_lo * s[1], c[:, 1] - k_hi * s[1]])
        bx0 = np.floor((fx.min(axis=0) - r - x0) / res).astype(np.int64)
        bx1 = np.ceil((fx.max(axis=0) + r - x0) / res).astype(np.int64) + 1
        by0 = np.floor((fy.min(axis=0) - r - y0) / res).astype(np.int64)
        by1 = np.ceil((fy.max(axis=0) + r - y0) / res).astype(np.int64) + 1
        bx0 = np.clip(bx0, 0, xs.size)
        bx1 = np.clip(bx1, 0, xs.size)
        by0 = np.clip(by0, 0, ys.size)
        by1 = np.clip(by1, 0, ys.size)
        # In chunks of primitives to bound memory.
        order = np.arange(len(prims))
        for chunk in np.array_split(order, max(1, len(prims) // 64)):
            rect, cell = expand_rects(by0[chunk], by1[chunk], bx0[chunk], bx1[chunk], xs.size)
            if rect.size == 0:
                continue
            obj = chunk[rect]
            px = xs[cell % xs.size]
            py = ys[cell // xs.size]
            pz = terrain.height(px.astype(np.float32), py.astype(np.float32)).astype(np.float64)
            p = np.stack([px, py, pz], axis=1)
            ln = chords(prims, obj, p, s)
            dens = prims.sigma[obj] * ln
            tau += np.bincount(cell, weights=dens, minlength=tau.size)
    tau2 = tau.reshape(ys.size, xs.size)
    if gaps is not None:
        # Canopy gaps: the foliage is patchy, so sun-flecks come through.
        tau2 *= np.clip(1.0 + 0.55 * gaps.grid(xs, ys), 0.15, 2.0)
    return tau2, xs, ys


#: Sky directions for the sky-visibility map: (zenith angle °, azimuths,
#: weight). The weights integrate ``cos θ sin θ`` over each ring's band
#: (0–12.5°, 12.5–37.5°, 37.5–60°, 60–90°), so that the map is the fraction of
#: a uniform sky's horizontal illuminance that the foliage lets through.
_SKY_RINGS: tuple[tuple[float, int, float], ...] = (
    (0.0, 1, 0.0234),
    (25.0, 6, 0.1619),
    (50.0, 8, 0.1897),
    (70.0, 8, 0.1250),
)


def sky_map(
    prims: Primitives,
    terrain: Terrain,
    bounds: tuple[float, float, float, float],
    *,
    res: float = 0.4,
) -> Grid:
    """Sky visibility: foliage transmission averaged over the sky, weighted as a lux meter sees it.

    Rings of directions (:data:`_SKY_RINGS`) weighted by ``cos θ`` and solid
    angle: 1 in the open, a few per cent under a closed canopy.
    """
    acc: F64 | None = None
    total = 0.0
    xs = ys = np.zeros(1)
    for zen, n, weight in _SKY_RINGS:
        z = np.radians(zen)
        for k in range(n):
            az = np.pi / 4 + 2 * np.pi * k / n
            dvec = np.array([np.sin(z) * np.cos(az), np.sin(z) * np.sin(az), np.cos(z)])
            tau, xs, ys = _optical_depth(prims, terrain, dvec, bounds, res, None)
            e = np.exp(-np.minimum(tau, 30.0)) * (weight / n)
            acc = e if acc is None else acc + e
            total += weight / n
    assert acc is not None
    return Grid((acc / total).astype(np.float32), float(xs[0]), float(ys[0]), res)


def shadow_maps(
    seed: int,
    prims: Primitives,
    terrain: Terrain,
    sun_dir: F64,
    bounds: tuple[float, float, float, float],
    near_bounds: tuple[float, float, float, float],
    sky: Grid,
    *,
    sun_res: float = 0.1,
    far_res: float = 0.5,
) -> ShadowMaps:
    """Compute :class:`ShadowMaps` for the world and one sun direction.

    ``near_bounds`` (around the route) get the fine sun map, ``bounds`` (the
    world) the coarse one; ``sky`` is :func:`sky_map` (independent of the sun).
    """
    rng = rng_for(seed, "world/canopy-gaps")
    gaps = LatticeField(rng, bounds, 0.45)
    tau, xs, ys = _optical_depth(prims, terrain, sun_dir, near_bounds, sun_res, gaps)
    sun = Grid(np.exp(-tau).astype(np.float32), float(xs[0]), float(ys[0]), sun_res)
    tau, xs, ys = _optical_depth(prims, terrain, sun_dir, bounds, far_res, gaps)
    sun_far = Grid(np.exp(-tau).astype(np.float32), float(xs[0]), float(ys[0]), far_res)
    return ShadowMaps(sun=sun, sun_far=sun_far, sky=sky, sun_dir=np.asarray(sun_dir, np.float64))
