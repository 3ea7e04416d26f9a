"""Bushes and trees as analytic primitives and their ray tests.

Primitives are axis-aligned ellipsoids (bushes, crown lobes) and vertical
finite cylinders (trunks). Ray tests are vectorised over (ray, primitive)
*pairs*: each primitive's bounding sphere is culled to the rectangle of the
ray grid it can touch (pixels for a camera, beams × columns for the LiDAR), so
the cost follows the covered area, not rays × primitives.

The shadows they cast are in :mod:`._shadows`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._noise import F32, F64, LatticeField, rng_for
from tomd_datasets.synth._terrain import Terrain
from tomd_datasets.synth._trail import Trail

__all__ = [
    "BUSH",
    "CLEARING_M",
    "CROWN",
    "TRUNK",
    "WOOD_BAND_M",
    "Primitives",
    "canopy_stretches",
    "expand_rects",
    "intersect",
    "normals",
    "scatter",
]

BUSH, CROWN, TRUNK = 3, 4, 5  # material codes, continuing the terrain's 1 = grass, 2 = trail

I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Primitives:
    """Analytic scene objects (all arrays of length n).

    Attributes:
        cyl: True for a vertical cylinder (trunk), False for an ellipsoid.
        centre: (n, 3) world centre (m).
        axes: (n, 3) semi-axes (m); a cylinder uses (r, r, half-height).
        material: BUSH, CROWN or TRUNK.
        albedo: (n, 3) linear RGB albedo.
        nir: (n,) reflectivity at the LiDAR's 865 nm.
        sigma: (n,) foliage optical density (1/m) for shadows.
        radius: (n,) bounding-sphere radius (m) around ``centre``.
    """

    cyl: npt.NDArray[np.bool_]
    centre: F64
    axes: F64
    material: npt.NDArray[np.int8]
    albedo: F64
    nir: F64
    sigma: F64
    radius: F64

    def __len__(self) -> int:
        return int(self.cyl.size)


#: A clearing keeps every tree this far (m) from the trail's centreline.
CLEARING_M = 7.0
#: A woodland stretch is wooded this far (m) either side of the centreline, so
#: that oblique sky is blocked as well as the zenith.
WOOD_BAND_M = 15.0


def canopy_stretches(seed: int, s_lo: float, s_hi: float) -> F64:
    """Woodland stretches ``[s_begin, s_end)`` (k, 2) of trail arc length within ``[s_lo, s_hi]``.

    The route (forward runs start at arc length 1 m) begins in a clearing and
    enters woodland 0.8–1.6 m in, so that even a 2 m route passes under a
    canopy edge; then woodland of 8–20 m and clearings of 6–15 m alternate, a
    layout of the kind TOMD's route crosses (grassland, bushes, trees). These
    lengths are the world's layout, not measured values.
    """
    rng = rng_for(seed, "world/canopy-stretches")
    out: list[tuple[float, float]] = []
    s = 1.0 + float(rng.uniform(0.8, 1.6))
    while s < s_hi:
        end = s + float(rng.uniform(8.0, 20.0))
        if end > s_lo:
            out.append((max(s, s_lo), min(end, s_hi)))
        s = end + float(rng.uniform(6.0, 15.0))
    return np.array(out, np.float64).reshape(-1, 2)


def _inside(stretches: F64, s: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Whether arc lengths ``s`` fall in one of ``stretches``."""
    v = np.asarray(s, np.float64)
    hit = np.zeros(v.shape, bool)
    for b, e in stretches:
        hit |= (v >= b) & (v < e)
    return hit


class _Placed:
    """The primitives placed so far, field by field (see :class:`Primitives`)."""

    def __init__(self) -> None:
        self.cyl: list[bool] = []
        self.centre: list[tuple[float, float, float]] = []
        self.axes: list[tuple[float, float, float]] = []
        self.mat: list[int] = []
        self.albedo: list[tuple[float, float, float]] = []
        self.nir: list[float] = []
        self.sigma: list[float] = []

    def add(
        self,
        cyl: bool,
        centre: tuple[float, float, float],
        axes: tuple[float, float, float],
        mat: int,
        albedo: tuple[float, float, float],
        nir: float,
        sigma: float,
    ) -> None:
        self.cyl.append(cyl)
        self.centre.append(centre)
        self.axes.append(axes)
        self.mat.append(mat)
        self.albedo.append(albedo)
        self.nir.append(nir)
        self.sigma.append(sigma)

    def primitives(self) -> Primitives:
        c = np.array(self.centre, np.float64).reshape(-1, 3)
        ax_arr = np.array(self.axes, np.float64).reshape(-1, 3)
        cyl_arr = np.array(self.cyl, bool)
        radius = np.where(
            cyl_arr,
            np.sqrt(ax_arr[:, 0] ** 2 + ax_arr[:, 2] ** 2),
            np.max(ax_arr, axis=1),
        )
        return Primitives(
            cyl=cyl_arr,
            centre=c,
            axes=ax_arr,
            material=np.array(self.mat, np.int8),
            albedo=np.array(self.albedo, np.float64).reshape(-1, 3),
            nir=np.array(self.nir, np.float64),
            sigma=np.array(self.sigma, np.float64),
            radius=radius,
        )


def _ground(terrain: Terrain, x: float, y: float) -> float:
    return float(terrain.height(np.array([x], np.float32), np.array([y], np.float32))[0])


def _left_of(trail: Trail, a: F64) -> F64:
    """Unit vectors (n, 2) to the left of the centreline's tangent at trail coordinates ``a``."""
    u, nrm = trail.axes
    f1 = trail.lateral_d1(a)
    tang = u[None, :] + f1[:, None] * nrm[None, :]
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    out: F64 = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    return out


def scatter(seed: int, trail: Trail, terrain: Terrain, route_a: tuple[float, float]) -> Primitives:
    """Place bushes along the trail borders and trees in woodland.

    Trunks keep ≥ 1.3 m from the centreline and crowns start ≥ 1.9 m above
    the ground, so the robot passes under them; bushes keep clear of the tread.
    Along the route the trail alternates between woodland stretches, where
    crowns close over it, and clearings with no tree within
    :data:`CLEARING_M` of it (:func:`canopy_stretches`); away from the route
    trees are denser where a low-frequency "woodland" field is high.
    """
    rng = rng_for(seed, "world/objects")
    wood = LatticeField(rng, terrain.bounds, 14.0)
    placed = _Placed()
    cand, accept, wooded = _tree_sites(rng, seed, trail, terrain, route_a, wood)
    # Crowns of a closed woodland interlock; elsewhere trees keep more apart.
    _place_trees(rng, terrain, cand, accept, np.where(wooded, 0.5, 0.8), placed)
    _place_bushes(rng, trail, terrain, route_a, placed)
    return placed.primitives()


def _tree_sites(
    rng: np.random.Generator,
    seed: int,
    trail: Trail,
    terrain: Terrain,
    route_a: tuple[float, float],
    wood: LatticeField,
) -> tuple[F64, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Candidate tree sites (n, 2), whether each is taken, and whether it is closed woodland."""
    x0, y0, x1, y1 = terrain.bounds
    inner = 6.0  # keep primitives off the world edge
    a0, a1 = route_a

    def s_of(a: npt.ArrayLike) -> F64:
        return np.asarray(np.interp(np.asarray(a, np.float64), trail.a_table, trail.s_table))

    stretches = canopy_stretches(seed, float(s_of(a0)) - 15.0, float(s_of(a1)) + 15.0)
    # Candidates: a band along the route (where shade matters) plus the wider world.
    # Woodland stretches get dense candidates close to the tread, whose crowns
    # (1.4–3 m radius) close over it.
    n_near = int((a1 - a0 + 30.0) * 0.9)
    near_a = rng.uniform(a0 - 15.0, a1 + 15.0, n_near)
    near_d = rng.choice([-1.0, 1.0], n_near) * rng.uniform(1.6, 9.0, n_near)
    n_close = int((a1 - a0 + 30.0) * 2.0 * WOOD_BAND_M / 1.25)
    close_a = rng.uniform(a0 - 15.0, a1 + 15.0, n_close)
    in_wood = _inside(stretches, s_of(close_a))
    close_a = close_a[in_wood]
    close_d = rng.choice([-1.0, 1.0], close_a.size) * rng.uniform(1.4, WOOD_BAND_M, close_a.size)
    near_a = np.concatenate([close_a, near_a])
    near_d = np.concatenate([close_d, near_d])
    # Offset along the local normal of the curve.
    near_xy = trail.centre(near_a) + near_d[:, None] * _left_of(trail, near_a)
    n_far = int((x1 - x0) * (y1 - y0) / 90.0)
    far_xy = np.stack(
        [rng.uniform(x0 + inner, x1 - inner, n_far), rng.uniform(y0 + inner, y1 - inner, n_far)], 1
    )
    cand = np.concatenate([near_xy, far_xy])
    keep_p = wood.points(cand[:, 0], cand[:, 1])
    # Woodland where the field is high; a few lone trees elsewhere.
    prob = np.clip(0.5 + 0.45 * keep_p, 0.03, 0.95) ** 2
    a_c, dist = trail.offset(cand[:, 0], cand[:, 1])
    # Along the route the stretches decide: woodland is closed, clearings are open.
    near_route = (a_c > a0 - 15.0) & (a_c < a1 + 15.0) & (np.abs(dist) < WOOD_BAND_M)
    wooded = near_route & _inside(stretches, s_of(a_c))
    prob = np.where(wooded, 0.95, prob)
    prob = np.where(near_route & ~wooded & (np.abs(dist) < CLEARING_M), 0.0, prob)
    accept = rng.random(len(cand)) < prob
    accept &= np.abs(dist) > 1.3
    return cand, accept, wooded


def _place_trees(
    rng: np.random.Generator,
    terrain: Terrain,
    cand: F64,
    accept: npt.NDArray[np.bool_],
    spacing: F64,
    placed: _Placed,
) -> None:
    """A tree at each accepted site whose crown keeps ``spacing`` × the radii from the others."""
    crowns: list[tuple[float, float, float]] = []
    for (x, y), ok, sp in zip(cand, accept, spacing, strict=True):
        if not ok:
            continue
        # Woodland trees are mature, their crowns wide enough to touch (2.5–4 m).
        crown_r = float(rng.uniform(2.5, 4.0) if sp < 0.8 else rng.uniform(1.4, 3.0))
        if any((x - px) ** 2 + (y - py) ** 2 < (sp * (crown_r + pr)) ** 2 for px, py, pr in crowns):
            continue
        crowns.append((x, y, crown_r))
        _add_tree(rng, placed, x, y, _ground(terrain, x, y), crown_r)


def _add_tree(
    rng: np.random.Generator, placed: _Placed, x: float, y: float, z: float, crown_r: float
) -> None:
    """A trunk at ``(x, y)`` on ground ``z`` and a crown of three lobes, ``crown_r`` wide."""
    trunk_r = float(rng.uniform(0.09, 0.22))
    base = float(rng.uniform(1.9, 3.2))  # crown bottom above ground
    crown_h = float(rng.uniform(1.3, 2.4))  # crown vertical semi-axis
    bark = rng.uniform(0.8, 1.2)
    placed.add(
        True,
        (x, y, z + 0.5 * (base + crown_h) - 0.2),
        (trunk_r, trunk_r, 0.5 * (base + crown_h) + 0.2),
        TRUNK,
        (0.085 * bark, 0.07 * bark, 0.055 * bark),
        0.32,
        40.0,
    )
    # Crown: a main lobe and two offset lobes for a lumpy outline.
    for k in range(3):
        if k == 0:
            cx, cy, cz, ax, ay, az = x, y, z + base + crown_h, crown_r, crown_r, crown_h
        else:
            ang = rng.uniform(0, 2 * np.pi)
            off = crown_r * rng.uniform(0.35, 0.6)
            sc = rng.uniform(0.55, 0.75)
            cx = x + off * np.cos(ang)
            cy = y + off * np.sin(ang)
            cz = z + base + crown_h * rng.uniform(0.9, 1.5)
            ax = ay = crown_r * sc
            az = crown_h * sc
            # Keep the lobe's bottom above the crown base.
            cz = max(cz, z + base + az)
        leaf = rng.uniform(0.8, 1.25)
        placed.add(
            False,
            (cx, cy, cz),
            (ax, ay, az),
            CROWN,
            (0.035 * leaf, 0.075 * leaf, 0.026 * leaf),
            0.5,
            1.1,
        )


def _place_bushes(
    rng: np.random.Generator,
    trail: Trail,
    terrain: Terrain,
    route_a: tuple[float, float],
    placed: _Placed,
) -> None:
    """Bushes along both borders of the trail, clear of the tread."""
    a0, a1 = route_a
    n_bush = int((a1 - a0 + 30.0) * 1.6)
    ba = rng.uniform(a0 - 15.0, a1 + 15.0, n_bush)
    side = rng.choice([-1.0, 1.0], n_bush)
    bleft = _left_of(trail, ba)
    for i in range(n_bush):
        rx = float(rng.uniform(0.3, 0.9))
        ry = float(rx * rng.uniform(0.7, 1.3))
        rz = float(rng.uniform(0.25, 0.7))
        dlat = float(
            side[i]
            * (trail.half_width_at(np.array(ba[i])) + 0.35 + max(rx, ry) + rng.uniform(0.0, 3.0))
        )
        x, y = (trail.centre(np.array(ba[i])) + dlat * bleft[i]).tolist()
        _, dd = trail.offset(np.array([x]), np.array([y]))
        if abs(float(dd[0])) < trail.half_width + 0.3 + 0.8 * max(rx, ry):
            continue
        z = _ground(terrain, x, y)
        centre = (x, y, z + rz * rng.uniform(0.35, 0.6))
        tone = rng.uniform(0.75, 1.3)
        dry = rng.random() < 0.2  # some bushes brown (dead bracken / bramble)
        albedo = (
            (0.07 * tone, 0.065 * tone, 0.03 * tone)
            if dry
            else (0.03 * tone, 0.065 * tone, 0.022 * tone)
        )
        placed.add(False, centre, (rx, ry, rz), BUSH, albedo, 0.38 if dry else 0.52, 6.0)


def intersect(
    prims: Primitives,
    obj: I64,
    origin: F64,
    dx: F32,
    dy: F32,
    dz: F32,
    t_min: float,
) -> F32:
    """Ray parameter of the first hit of each (ray, primitive) pair (``inf`` if none).

    Args:
        obj: (P,) primitive index of each pair.
        origin: (3,) shared ray origin (world, m).
        dx, dy, dz: (P,) ray directions of the pairs (any length).
        t_min: hits nearer than this are ignored (the sensor is never inside).
    """
    # Per primitive (once per call): the origin in the primitive's unit frame.
    inv = 1.0 / prims.axes
    inv[:, 2] = np.where(prims.cyl, 0.0, inv[:, 2])  # cylinders: circle in xy only
    rel = (np.asarray(origin, np.float64)[None, :] - prims.centre) * inv
    qc_p = np.sum(rel * rel, axis=1) - 1.0
    inv32 = inv.astype(np.float32)
    rel32 = rel.astype(np.float32)
    iv = inv32[obj]
    u = rel32[obj]
    vx = dx * iv[:, 0]
    vy = dy * iv[:, 1]
    vz = dz * iv[:, 2]
    qa = vx * vx + vy * vy + vz * vz
    qb = u[:, 0] * vx + u[:, 1] * vy + u[:, 2] * vz
    qc = qc_p.astype(np.float32)[obj]
    disc = qb * qb - qa * qc
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        t1 = (-qb - sq) / qa
        t2 = (-qb + sq) / qa
    t = np.where(t1 >= t_min, t1, t2)
    ok = (disc >= 0) & (qa > 0) & (t >= t_min)
    is_cyl = prims.cyl[obj]
    if is_cyl.any():
        # The side wall must lie within the trunk's height; caps are never seen
        # (the bottom is underground, the top inside the crown).
        zc = np.float32(origin[2]) - prims.centre[obj, 2].astype(np.float32) + t * dz
        ok &= ~is_cyl | (np.abs(zc) <= prims.axes[obj, 2].astype(np.float32))
    return np.where(ok, t, np.float32(np.inf)).astype(np.float32)


def normals(prims: Primitives, obj: I64, p: F32) -> F32:
    """Outward unit normals (N, 3) at surface points ``p`` (N, 3) of primitives ``obj``."""
    c = prims.centre[obj].astype(np.float32)
    a = prims.axes[obj].astype(np.float32)
    q = (p - c) / (a * a)
    q[:, 2] = np.where(prims.cyl[obj], 0.0, q[:, 2])
    out: F32 = (q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-9)).astype(np.float32)
    return out


def expand_rects(r0: I64, r1: I64, c0: I64, c1: I64, width: int) -> tuple[I64, I64]:
    """Flatten rectangles ``[r0, r1) × [c0, c1)`` of a grid ``width`` wide into pairs.

    Returns ``(rect_index, flat_cell_index)`` for every cell of every rectangle.
    """
    h = np.maximum(r1 - r0, 0)
    w = np.maximum(c1 - c0, 0)
    area = h * w
    total = int(area.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rect = np.repeat(np.arange(area.size, dtype=np.int64), area)
    start = np.cumsum(area) - area
    q = np.arange(total, dtype=np.int64) - start[rect]
    wr = w[rect]
    row = r0[rect] + q // wr
    col = c0[rect] + q % wr
    return rect, row * width + col
