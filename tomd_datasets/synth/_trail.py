"""The trail: a winding centreline with its cross-section (width, worn depth) and arc length.

World frame: ENU metres (x east, y north, z up), origin at the GNSS datum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._noise import F64, FArr, rng_for

__all__ = ["Trail", "make_trail"]


@dataclass(frozen=True)
class Trail:
    """A winding single-track trail: a smooth curve with its cross-section.

    In trail coordinates ``(a, b)`` (``a`` along the mean heading, ``b`` to its
    left, metres) the centreline is ``b = f(a) = Σ A_k sin(k_k a + φ_k)``.

    Attributes:
        origin: world xy (m) of ``a = b = 0``.
        heading: mean heading of the trail, radians from east, counter-clockwise.
        amps, wavenumbers, phases: the centreline's sinusoids (m, rad/m, rad).
        half_width: mean half-width (m); the trail is ``2·half_width`` wide.
        depth: mean depth (m) the trail is worn below the surrounding ground.
        var_k, var_phase: along-track variation of width and depth.
        a_table, s_table: arc length ``s(a)`` (m) tabulated every 1 cm.
    """

    origin: F64
    heading: float
    amps: F64
    wavenumbers: F64
    phases: F64
    half_width: float
    depth: float
    var_k: F64
    var_phase: F64
    a_table: F64
    s_table: F64

    # -- centreline -----------------------------------------------------------
    def lateral(self, a: FArr) -> F64:
        a64 = np.asarray(a, np.float64)[..., None]
        return np.asarray(np.sum(self.amps * np.sin(self.wavenumbers * a64 + self.phases), axis=-1))

    def lateral_d1(self, a: FArr) -> F64:
        a64 = np.asarray(a, np.float64)[..., None]
        k = self.wavenumbers
        return np.asarray(np.sum(self.amps * k * np.cos(k * a64 + self.phases), axis=-1))

    @property
    def axes(self) -> tuple[F64, F64]:
        u = np.array([np.cos(self.heading), np.sin(self.heading)])
        n = np.array([-np.sin(self.heading), np.cos(self.heading)])
        return u, n

    def centre(self, a: FArr) -> F64:
        """World xy (…, 2) of the centreline at trail coordinate ``a``."""
        u, n = self.axes
        a64 = np.asarray(a, np.float64)
        f = self.lateral(a64)
        return self.origin + a64[..., None] * u + f[..., None] * n

    def to_trail(self, x: FArr, y: FArr) -> tuple[F64, F64]:
        """World (x, y) → trail (a, b)."""
        u, n = self.axes
        dx = np.asarray(x, np.float64) - self.origin[0]
        dy = np.asarray(y, np.float64) - self.origin[1]
        return dx * u[0] + dy * u[1], dx * n[0] + dy * n[1]

    def offset(self, x: FArr, y: FArr) -> tuple[F64, F64]:
        """Closest centreline coordinate ``a*`` and signed distance (m, left +).

        Three Gauss-Newton steps on the squared distance from the point to the
        curve, started at the point's own ``a``; exact to < 1 mm within a few
        metres of the trail, which is where the cross-section matters.
        """
        a, b = self.to_trail(x, y)
        s = a.copy()
        for _ in range(3):
            # Gauss-Newton (the curvature term dropped) cannot diverge: the
            # denominator is ≥ 1 and the step is bounded.
            f = self.lateral(s)
            f1 = self.lateral_d1(s)
            step = ((s - a) + (f - b) * f1) / (1.0 + f1 * f1)
            s = s - np.clip(step, -2.0, 2.0)
        f = self.lateral(s)
        f1 = self.lateral_d1(s)
        # Distance to the curve point itself (never below the true distance, so the
        # trail cannot appear where it is not), signed by the side of the tangent.
        side = np.where((b - f) - f1 * (a - s) >= 0.0, 1.0, -1.0)
        d = side * np.hypot(a - s, b - f)
        return s, d

    def half_width_at(self, a: FArr) -> F64:
        a64 = np.asarray(a, np.float64)
        return np.asarray(
            self.half_width * (1.0 + 0.14 * np.sin(self.var_k[0] * a64 + self.var_phase[0]))
        )

    def depth_at(self, a: FArr) -> F64:
        a64 = np.asarray(a, np.float64)
        return np.asarray(
            self.depth * (1.0 + 0.3 * np.sin(self.var_k[1] * a64 + self.var_phase[1]))
        )

    # -- arc length -----------------------------------------------------------
    def a_of_s(self, s: npt.ArrayLike) -> F64:
        return np.interp(np.asarray(s, np.float64), self.s_table, self.a_table)


def make_trail(seed: int, length_m: float, half_width: float, depth: float) -> Trail:
    """The world's trail, from ``seed``; arc length tabulated over ``[-20, length+20]`` m."""
    rng = rng_for(seed, "world/trail")
    heading = float(rng.uniform(-np.pi, np.pi))
    # Wavelengths (m) and amplitudes (m) of the winding: max heading deviation
    # ≈ 40°, tightest radius ≈ 3 m — a footpath, not a road.
    wl = np.array([rng.uniform(22, 34), rng.uniform(9, 13), rng.uniform(4.5, 6.0)])
    amps = np.array([rng.uniform(0.9, 1.4), rng.uniform(0.3, 0.45), rng.uniform(0.06, 0.12)])
    k = 2 * np.pi / wl
    phases = rng.uniform(0, 2 * np.pi, 3)
    var_k = 2 * np.pi / np.array([rng.uniform(6, 11), rng.uniform(4, 8)])
    var_phase = rng.uniform(0, 2 * np.pi, 2)
    a_table = np.arange(-20.0, length_m + 20.0 + 0.01, 0.01)
    trail = Trail(
        origin=np.zeros(2),
        heading=heading,
        amps=amps,
        wavenumbers=k,
        phases=phases,
        half_width=half_width,
        depth=depth,
        var_k=var_k,
        var_phase=var_phase,
        a_table=a_table,
        s_table=np.zeros(1),
    )
    f1 = trail.lateral_d1(a_table)
    ds = np.sqrt(1.0 + f1 * f1)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * 0.01)])
    s -= np.interp(0.0, a_table, s)
    # Shift the origin so that the centreline passes through the world origin at a = 0.
    _u, n = trail.axes
    origin = -trail.lateral(np.array(0.0)) * n
    return Trail(
        origin=np.asarray(origin, np.float64),
        heading=heading,
        amps=amps,
        wavenumbers=k,
        phases=phases,
        half_width=half_width,
        depth=depth,
        var_k=var_k,
        var_phase=var_phase,
        a_table=a_table,
        s_table=s,
    )
