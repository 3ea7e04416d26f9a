"""Terrain heightfield, carved by the trail (:mod:`._trail`), and ray–terrain intersection.

World frame: ENU metres (x east, y north, z up), origin at the GNSS datum.

The terrain is ``h(x, y) = S(x, y) + A(x, y)·μ(x, y)``:

- ``S``: a bilinear grid holding the gentle slope, low-frequency hills, the
  trail worn a few centimetres into the ground, the taller grass ridge along
  its borders and grass tussocks. Near the route it is fine (``res`` ≈ 5 cm);
  farther out a coarse grid holds the macro terrain alone (tussock-scale relief
  is sub-pixel there).
- ``μ``: unit-variance grass relief at 2–6 cm scale (a periodic tile), with
  amplitude ``A`` ≈ 6 mm on grass and ≈ 1.5 mm on the trail (smoother, worn).

Rays are sphere-traced against ``S`` with a Lipschitz bound (a step can never
pass through the surface unless over-relaxed, and a crossing is then bracketed
and solved by a secant step), then polished by Newton steps on the full ``h``.
Camera and LiDAR use this one routine, which is what makes their depths agree.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._noise import F32, F64, FArr, Grid, LatticeField, Tile, make_tile, rng_for
from tomd_datasets.synth._trail import Trail

__all__ = ["Terrain"]

#: The most a Newton step may exceed the safe (Lipschitz) step.
_OMEGA = 4.0
_MAX_ITER = 400
_EPS = np.float32(1e-6)


class _Xyz(NamedTuple):
    """Per-ray coordinates (N,) of origins or directions."""

    x: F32
    y: F32
    z: F32


@dataclass(frozen=True)
class _Marching:
    """The rays a cast still marches and the loop's per-ray constants (indexed alike)."""

    idx: npt.NDArray[np.intp]  # each ray's index among the cast's rays
    ox: F32
    oy: F32
    oz: F32
    dx: F32
    dy: F32
    dz: F32
    hxy: F32  # horizontal length of the direction
    t_end: F32  # where the ray leaves the world or reaches t_far
    tol_b: F32  # hit tolerance per unit t
    den_f: F32  # safe-step denominators: fine grid, coarse grid
    den_c: F32
    climb_c: npt.NDArray[np.bool_]  # climbs faster than the coarse grid's slope bound
    reach: FArr  # t within which the local slope bound holds

    def take(self, k: npt.NDArray[np.intp]) -> _Marching:
        """The rays ``k`` of these."""
        return _Marching(*(getattr(self, f.name)[k] for f in fields(self)))


def _smoothstep(x: F64) -> F64:
    c = np.clip(x, 0.0, 1.0)
    return np.asarray(c * c * (3.0 - 2.0 * c), np.float64)


class Terrain:
    """The heightfield (grids + grass tile) and its ray caster.

    Args:
        seed: world seed (the terrain is shared by all sequences of a seed).
        trail: the trail the terrain is carved by.
        route_bounds: world xy box (x0, y0, x1, y1) of the driven route.
        res: fine grid spacing (m).
        fine_margin: fine grid extent beyond the route box (m).
        world_margin: terrain extent beyond the route box (m); past it is the
            world edge (sky for cameras, no return for the LiDAR).
    """

    def __init__(
        self,
        seed: int,
        trail: Trail,
        route_bounds: tuple[float, float, float, float],
        *,
        res: float = 0.05,
        fine_margin: float = 16.0,
        world_margin: float = 80.0,
        coarse_res: float = 0.5,
    ) -> None:
        self.trail = trail
        rx0, ry0, rx1, ry1 = route_bounds
        wb = (rx0 - world_margin, ry0 - world_margin, rx1 + world_margin, ry1 + world_margin)
        rng = rng_for(seed, "world/terrain")
        # Macro terrain: a gentle slope (2–6 % grade) plus hills and bumps.
        grade = rng.uniform(0.02, 0.06)
        gdir = rng.uniform(-np.pi, np.pi)
        self._slope = (grade * np.cos(gdir), grade * np.sin(gdir))
        self._hills = [
            (LatticeField(rng, wb, 30.0), 0.55),
            (LatticeField(rng, wb, 11.0), 0.12),
            (LatticeField(rng, wb, 3.5), 0.03),
        ]
        fb = (rx0 - fine_margin, ry0 - fine_margin, rx1 + fine_margin, ry1 + fine_margin)
        self._tussock = LatticeField(rng, fb, 0.35)
        self._ridge_noise = LatticeField(rng, fb, 1.6)
        self._ridge_lump = LatticeField(rng, fb, 0.45)
        self.micro: Tile = make_tile(rng, 512, 0.015, (0.06, 0.03))

        # Zero height at the world origin (the route start) keeps altitudes readable.
        self._z0 = 0.0
        self._z0 = float(self._macro(np.array([0.0]), np.array([0.0]))[0, 0])

        cx = np.arange(wb[0], wb[2] + coarse_res, coarse_res)
        cy = np.arange(wb[1], wb[3] + coarse_res, coarse_res)
        self.coarse = Grid(
            self._macro(cx, cy).astype(np.float32), float(cx[0]), float(cy[0]), coarse_res
        )

        fx = np.arange(fb[0], fb[2] + res, res)
        fy = np.arange(fb[1], fb[3] + res, res)
        s_vals, a_vals, e_vals = self._fine(fx, fy, fine_margin)
        self.fine = Grid(s_vals.astype(np.float32), float(fx[0]), float(fy[0]), res)
        self.amp = Grid(a_vals.astype(np.float32), float(fx[0]), float(fy[0]), res)
        #: Signed distance (m) to the trail's edge: negative on the tread.
        self.edge = Grid(e_vals.astype(np.float32), float(fx[0]), float(fy[0]), res)
        self._build_lipmap()
        self.lip_fine = self.fine.lipschitz() * 1.02 + 1e-3
        self.lip_coarse = self.coarse.lipschitz() * 1.02 + 1e-3
        # Bounds for the sky test: slope of the macro terrain (with margin for the
        # fine grid's exact macro vs the coarse bilinear) and how far the fine
        # detail rises above the coarse surface.
        self.lip_macro = self.lip_coarse * 1.1 + 0.005
        cfx = np.arange(self.fine.nx) * res + self.fine.x0
        cfy = np.arange(self.fine.ny) * res + self.fine.y0
        cgx, cgy = np.meshgrid(cfx.astype(np.float32), cfy.astype(np.float32))
        self.detail_max = float(np.max(self.fine.values - self.coarse(cgx, cgy))) + 0.03
        self.z_max = float(max(self.fine.values.max(), self.coarse.values.max())) + 0.05
        self.z_min = float(min(self.fine.values.min(), self.coarse.values.min())) - 0.05
        self.bounds = (self.coarse.x0, self.coarse.y0, self.coarse.x1, self.coarse.y1)

    # -- construction ---------------------------------------------------------
    def _macro(self, xs: F64, ys: F64) -> F64:
        out: F64 = np.asarray(
            self._slope[0] * xs[None, :] + self._slope[1] * ys[:, None] - self._z0, np.float64
        )
        for field, amp in self._hills:
            out = out + amp * field.grid(xs, ys)
        return out

    def _fine(self, xs: F64, ys: F64, margin: float) -> tuple[F64, F64, F64]:
        """Fine heights S, grass-relief amplitudes A and trail-edge distance on ``ys × xs``."""
        tr = self.trail
        macro = self._macro(xs, ys)
        X, Y = np.meshgrid(xs, ys)
        a, d = tr.offset(X, Y)
        w = tr.half_width_at(a)
        ad = np.abs(d)
        edge = 0.07  # half-width (m) of the worn edge's transition
        p = _smoothstep((w + edge - ad) / (2.0 * edge))  # 1 on the trail, 0 on grass
        # Worn tread: dished a little towards the middle.
        carve = -tr.depth_at(a) * p * (1.0 - 0.25 * np.clip(ad / w, 0.0, 1.0) ** 2)
        # Taller grass bordering the trail: a lumpy ridge peaking ~0.3 m outside the edge,
        # 3–10 cm high, different on the two sides.
        side = np.where(d >= 0, 1.0, -1.0)
        rn = self._ridge_noise.grid(xs, ys)
        lump = self._ridge_lump.grid(xs, ys)
        ridge_h = np.clip(0.065 + 0.025 * rn * side + 0.02 * lump, 0.02, 0.11)
        ridge = ridge_h * np.exp(-(((ad - w - 0.3) / 0.26) ** 2))
        grass = 1.0 - p
        tussock = 0.014 * self._tussock.grid(xs, ys) * (grass + 0.12 * p)
        detail = carve + ridge + tussock
        amp = 0.006 * grass + 0.0015 * p
        # Fade the detail out over the last 3 m of the fine grid so that it meets
        # the coarse grid without a step.
        dist = np.minimum.reduce(
            [
                (xs - xs[0])[None, :] + 0 * ys[:, None],
                (xs[-1] - xs)[None, :] + 0 * ys[:, None],
                (ys - ys[0])[:, None] + 0 * xs[None, :],
                (ys[-1] - ys)[:, None] + 0 * xs[None, :],
            ]
        )
        fade = _smoothstep((dist - 0.5) / 3.0)
        coarse_here = self.coarse(X.astype(np.float32), Y.astype(np.float32)).astype(np.float64)
        s = fade * (macro + detail) + (1.0 - fade) * coarse_here
        # Where the carve has faded out the tread ends too (so the material and
        # the mask never claim a trail the geometry does not have).
        edge_d = np.where(fade > 0.5, ad - w, 10.0)
        return s, amp * fade, edge_d

    _LIP_BLOCK = 8  # fine cells per Lipschitz-map block
    _LIP_DILATE = 2  # blocks of dilation: a local bound holds this many blocks away

    def _build_lipmap(self) -> None:
        """Per-block slope bounds of the fine grid, dilated so each holds within reach.

        The steep places (trail edges, the border ridge) are a narrow band; away
        from them a bound of ~0.3 lets rays take steps 3× longer than the global
        bound would, which is most of the ray caster's speed.
        """
        v = self.fine.values.astype(np.float64)
        res = self.fine.res
        gx = np.abs(np.diff(v, axis=1)) / res
        gy = np.abs(np.diff(v, axis=0)) / res
        mx = np.maximum(gx[:-1, :], gx[1:, :])
        my = np.maximum(gy[:, :-1], gy[:, 1:])
        cell = np.sqrt(mx * mx + my * my)  # (ny-1, nx-1)
        b = self._LIP_BLOCK
        nby = -(-cell.shape[0] // b)
        nbx = -(-cell.shape[1] // b)
        pad = np.zeros((nby * b, nbx * b))
        pad[: cell.shape[0], : cell.shape[1]] = cell
        blk = pad.reshape(nby, b, nbx, b).max(axis=(1, 3))
        r = self._LIP_DILATE
        padded = np.pad(blk, r, mode="edge")
        dil = np.zeros_like(blk)
        for j in range(2 * r + 1):
            for i in range(2 * r + 1):
                dil = np.maximum(dil, padded[j : j + nby, i : i + nbx])
        self._lipmap = (dil * 1.02 + 1e-3).astype(np.float32).reshape(-1)
        self._lip_nbx = nbx
        self._lip_reach = r * b * res

    def _smooth_lip(self, x: F32, y: F32) -> tuple[F32, F32, F32, F32, npt.NDArray[np.bool_]]:
        """``S`` and its gradient at points, the local slope bound there, the fine mask."""
        g = self.fine
        inv = np.float32(1.0 / g.res)
        fx = (x - np.float32(g.x0)) * inv
        fy = (y - np.float32(g.y0)) * inv
        inside = (fx >= 0) & (fx < g.nx - 1) & (fy >= 0) & (fy < g.ny - 1)
        all_in = bool(inside.all())
        if not all_in:
            fx = np.clip(fx, 0.0, g.nx - 1.001)
            fy = np.clip(fy, 0.0, g.ny - 1.001)
        flx = np.minimum(np.floor(fx), np.float32(g.nx - 2))
        fly = np.minimum(np.floor(fy), np.float32(g.ny - 2))
        tx = fx - flx
        ty = fy - fly
        ix = flx.astype(np.intp)
        iy = fly.astype(np.intp)
        i = iy * g.nx + ix
        flat = g.values.reshape(-1)
        a = np.take(flat, i)
        b = np.take(flat, i + 1)
        c = np.take(flat, i + g.nx)
        d = np.take(flat, i + g.nx + 1)
        ab = a + tx * (b - a)
        cd = c + tx * (d - c)
        h = ab + ty * (cd - ab)
        ba = b - a
        gx = (ba + ty * ((d - c) - ba)) * inv
        gy = (cd - ab) * inv
        sh = self._LIP_BLOCK.bit_length() - 1
        lip = np.take(self._lipmap, (iy >> sh) * self._lip_nbx + (ix >> sh))
        if not all_in:
            out = np.flatnonzero(~inside)
            h[out], gx[out], gy[out] = self.coarse.with_grad(x[out], y[out])
            lip[out] = np.float32(self.lip_coarse)
        return h, gx, gy, lip, inside

    # -- queries --------------------------------------------------------------
    def surface(self, x: FArr, y: FArr) -> tuple[F32, F32, F32]:
        """Full height ``h`` (with grass relief) and its gradient at points (x, y)."""
        x32 = np.asarray(x, np.float32)
        y32 = np.asarray(y, np.float32)
        h, gx, gy = self.fine.with_grad(x32, y32)
        inside = self.fine.inside(x32, y32)
        amp = self.amp(x32, y32)
        m, mx, my = self.micro.with_grad(x32, y32)
        h = h + amp * m
        gx = gx + amp * mx
        gy = gy + amp * my
        if not inside.all():
            out = np.flatnonzero(~inside.ravel())
            hc, gxc, gyc = self.coarse.with_grad(x32.reshape(-1)[out], y32.reshape(-1)[out])
            h.reshape(-1)[out] = hc
            gx.reshape(-1)[out] = gxc
            gy.reshape(-1)[out] = gyc
        return h, gx, gy

    def height(self, x: FArr, y: FArr) -> F32:
        """Full terrain height (m) at world points (x, y)."""
        return self.surface(x, y)[0]

    # -- ray casting ----------------------------------------------------------
    def cast(
        self,
        origin: F64,
        dirs: F32,
        t_far: F32,
        *,
        t_start: F32 | float = 0.05,
        t_near: float = 0.05,
    ) -> tuple[F32, F32, F32]:
        """First intersection of rays ``origin + t·dirs`` with the terrain.

        Args:
            origin: (3,) world position shared by all rays, or (N, 3) one per
                ray (several sensors cast in one call share the loop's cost).
            dirs: (N, 3) float32 directions (any length; ``t`` is in their units).
            t_far: (N,) float32 upper bound of ``t`` (max range, or a nearer object).
            t_start: where marching starts, scalar or (N,); a ray found already
                under ground there restarts from ``t_near`` (so a guess from
                neighbouring rays can speed things up but never hide a hit).
            t_near: smallest ``t`` considered.

        Returns:
            ``(t, gx, gy)``: (N,) float32 ray parameter of the hit (``inf`` where
            the ray leaves the world or passes ``t_far`` first) and the surface
            gradient at the hit (for normals; 0 where no hit).
        """
        n = dirs.shape[0]
        orig = np.broadcast_to(np.asarray(origin, np.float64), (n, 3))
        o = _Xyz(*(np.ascontiguousarray(orig[:, c], np.float32) for c in range(3)))
        d = _Xyz(*(np.ascontiguousarray(dirs[:, c], np.float32) for c in range(3)))
        hxy = np.sqrt(d.x * d.x + d.y * d.y)
        t_end = np.minimum(np.asarray(t_far, np.float32), self._exit(o.x, o.y, d.x, d.y))
        dlen = np.sqrt(hxy * hxy + d.z * d.z)
        t_out = np.full(n, np.inf, np.float32)

        # The ground within horizontal distance r of the origin lies below
        # M(o) + δ + L_c·r (macro slope bound L_c, fine detail within δ of the
        # macro), so a ray climbing faster than L_c from above M(o) + δ is sky.
        m_o = self.coarse(o.x, o.y)
        cone_ok = o.z > m_o + np.float32(self.detail_max)
        alive = (t_end > t_near) & ~(cone_ok & (d.z >= self.lip_macro * hxy))
        alive &= d.z < self.lip_fine * hxy
        rays = self._marching(np.flatnonzero(alive), o, d, hxy, t_end, dlen)
        t0 = np.broadcast_to(np.asarray(t_start, np.float32), (n,))[rays.idx]
        t0 = np.maximum(t0, np.float32(t_near))
        if rays.idx.size:
            # A start guess already under ground falls back to the origin.
            h0 = self._smooth_lip(rays.ox + t0 * rays.dx, rays.oy + t0 * rays.dy)[0]
            under = (rays.oz + t0 * rays.dz) - h0 <= 0
            t0[under] = np.float32(t_near)
        self._march(rays, t0, t_out)
        gx_out, gy_out = self._polish(t_out, o, d, dlen)
        return t_out, gx_out, gy_out

    def _marching(
        self, idx: npt.NDArray[np.intp], o: _Xyz, d: _Xyz, hxy: F32, t_end: F32, dlen: F32
    ) -> _Marching:
        """The rays ``idx`` of a cast, with the per-ray constants of the marching loop."""
        hxya, dza = hxy[idx], d.z[idx]
        den_c = np.float32(self.lip_coarse) * hxya - dza
        return _Marching(
            idx=idx,
            ox=o.x[idx],
            oy=o.y[idx],
            oz=o.z[idx],
            dx=d.x[idx],
            dy=d.y[idx],
            dz=dza,
            hxy=hxya,
            t_end=t_end[idx],
            tol_b=np.float32(0.0006) * dlen[idx],
            den_f=np.maximum(np.float32(self.lip_fine) * hxya - dza, _EPS),
            den_c=np.maximum(den_c, _EPS),
            climb_c=den_c <= 0,
            reach=np.float32(self._lip_reach) / np.maximum(hxya, _EPS),
        )

    def _march(self, m: _Marching, t0: F32, t_out: F32) -> None:
        """March rays ``m`` from ``t0`` on ``S``; write each hit into ``t_out`` (by ``m.idx``)."""
        ta = t0
        tp = ta.copy()
        gp = np.full(m.idx.size, np.inf, np.float32)
        live = np.ones(m.idx.size, bool)
        omega = np.float32(_OMEGA)
        tol_a = np.float32(0.002)
        for _ in range(_MAX_ITER):
            if m.idx.size == 0:
                break
            h, gx, gy, lip, inside = self._smooth_lip(m.ox + ta * m.dx, m.oy + ta * m.dy)
            g = (m.oz + ta * m.dz) - h
            done = g < tol_a + m.tol_b * ta
            if done.any():
                c = np.flatnonzero(done & live)
                gc = g[c]
                # Below ground: secant between the last point above and this one.
                frac = gp[c] / np.maximum(gp[c] - gc, np.float32(1e-9))
                frac = np.where(np.isfinite(frac), frac, np.float32(0.0))
                ts = np.where(gc < 0, tp[c] + frac * (ta[c] - tp[c]), ta[c])
                ok = ts <= m.t_end[c]
                t_out[m.idx[c[ok]]] = ts[ok]
                live &= ~done
            # Safe step: the local slope bound (valid within `reach` horizontally),
            # or the global one, whichever goes farther.
            s_loc = np.minimum(g / np.maximum(lip * m.hxy - m.dz, _EPS), m.reach)
            if inside.all():
                s_safe = np.maximum(s_loc, g / m.den_f)
                live &= ta <= m.t_end
            else:
                s_safe = np.maximum(s_loc, g / np.where(inside, m.den_f, m.den_c))
                live &= (ta <= m.t_end) & ~(m.climb_c & ~inside)
            # Newton step on the local tangent plane, trusted up to `omega` safe
            # steps: it converges in one or two steps on smooth ground, and an
            # overshoot is caught below ground and solved by the secant above.
            closing = gx * m.dx + gy * m.dy - m.dz
            s_newton = np.float32(0.97) * g / np.maximum(closing, _EPS)
            step = np.maximum(s_safe, np.minimum(s_newton, omega * s_safe))
            if np.count_nonzero(live) < 0.7 * live.size:
                k = np.flatnonzero(live)
                m = m.take(k)
                ta, g, step = ta[k], g[k], step[k]
                live = np.ones(k.size, bool)
            tp = ta
            gp = g
            ta = ta + step

    def _polish(self, t_out: F32, o: _Xyz, d: _Xyz, dlen: F32) -> tuple[F32, F32]:
        """Refine the hits of ``t_out`` on the full surface; its gradient there (0: no hit).

        One Newton step on the full surface adds the grass relief (the marching
        stopped within a few mm of S, and the relief is a few mm); the gradient
        found there is the surface normal's.
        """
        n = t_out.size
        hit = np.flatnonzero(np.isfinite(t_out))
        gx_out = np.zeros(n, np.float32)
        gy_out = np.zeros(n, np.float32)
        if hit.size:
            th = t_out[hit]
            hdx, hdy, hdz = d.x[hit], d.y[hit], d.z[hit]
            ox, oy, oz = o.x[hit], o.y[hit], o.z[hit]
            lim = np.float32(0.05) / np.maximum(dlen[hit], _EPS)
            h, gxs, gys = self.surface(ox + th * hdx, oy + th * hdy)
            f = (oz + th * hdz) - h
            fp = hdz - gxs * hdx - gys * hdy
            ok = fp < -1e-3 * dlen[hit]
            dt = np.where(ok, -f / np.where(ok, fp, np.float32(-1.0)), np.float32(0.0))
            t_out[hit] = th + np.clip(dt, -lim, lim)
            gx_out[hit] = gxs
            gy_out[hit] = gys
        return gx_out, gy_out

    def _exit(self, ox: F32, oy: F32, dx: F32, dy: F32) -> F32:
        """Ray parameter where each ray leaves the terrain's xy box."""
        x0, y0, x1, y1 = self.bounds
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(dx > 0, (x1 - ox) / dx, np.where(dx < 0, (x0 - ox) / dx, np.inf))
            ty = np.where(dy > 0, (y1 - oy) / dy, np.where(dy < 0, (y0 - oy) / dy, np.inf))
        return np.minimum(tx, ty).astype(np.float32)
