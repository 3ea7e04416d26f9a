"""The geometry a seed's sequences share: trail, terrain, objects, their shadow maps.

Built once per seed and route (cached), since every sequence of a set drives
the same route; the shadow maps depend on the sun's direction as well.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from tomd_datasets.synth._noise import Grid
from tomd_datasets.synth._objects import Primitives, scatter
from tomd_datasets.synth._render import Scene
from tomd_datasets.synth._shadows import ShadowMaps, shadow_maps, sky_map
from tomd_datasets.synth._terrain import Terrain
from tomd_datasets.synth._trail import Trail, make_trail

__all__ = ["Geometry", "sun_shadows", "world_geometry"]

_ROUTE_START_M = 1.0  # arc length (m) where forward runs start


@dataclass(frozen=True, eq=False)
class Geometry:
    """A seed's world: trail, terrain, objects and their scene, and where the route lies.

    Attributes:
        s_start, s_end: arc lengths (m) of the route's ends along the trail.
        near_bounds: world xy box (x0, y0, x1, y1) of the fine terrain grid.
        sky: the sky-visibility map (:func:`~._shadows.sky_map`).
    """

    trail: Trail
    terrain: Terrain
    prims: Primitives
    scene: Scene
    s_start: float
    s_end: float
    near_bounds: tuple[float, float, float, float]
    sky: Grid


@functools.lru_cache(maxsize=2)
def world_geometry(
    seed: int, route_m: float, width: float, depth: float, res: float, margin: float
) -> Geometry:
    """Trail, terrain and objects of a seed (shared by all its sequences)."""
    trail = make_trail(seed, route_m + 2 * _ROUTE_START_M + 6.0, 0.5 * width, depth)
    s_start = _ROUTE_START_M
    s_end = _ROUTE_START_M + route_m
    # The route with margin for the speed variation (±10 %) and the robot's size.
    slack = 0.12 * route_m + 1.5
    a_lo = float(trail.a_of_s(s_start - slack))
    a_hi = float(trail.a_of_s(s_end + slack))
    pts = trail.centre(np.linspace(a_lo, a_hi, 200))
    rb = (
        float(pts[:, 0].min()),
        float(pts[:, 1].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].max()),
    )
    terrain = Terrain(seed, trail, rb, res=res, world_margin=margin)
    prims = scatter(seed, trail, terrain, (a_lo, a_hi))
    scene = Scene(seed, terrain, prims, terrain.edge)
    f = terrain.fine
    near = (f.x0, f.y0, f.x1, f.y1)
    sky = sky_map(prims, terrain, terrain.bounds)
    return Geometry(trail, terrain, prims, scene, s_start, s_end, near, sky)


@functools.lru_cache(maxsize=4)
def sun_shadows(geo: Geometry, seed: int, sun: tuple[float, float, float]) -> ShadowMaps:
    """The shadow maps of ``geo`` for a sun in direction ``sun`` (cached per direction)."""
    return shadow_maps(
        seed, geo.prims, geo.terrain, np.array(sun), geo.terrain.bounds, geo.near_bounds, geo.sky
    )
