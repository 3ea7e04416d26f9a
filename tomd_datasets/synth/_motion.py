"""The robot's motion along the trail, its pose, IMU truth and GNSS geodesy.

Frames: world = ENU (x east, y north, z up) with its origin at the GNSS datum;
body = the LiDAR/sensor frame (x forward, y left, z up), rigidly mounted
``mount_height`` above the ground contact plane of the robot. The robot's
attitude follows the ground under its four wheels, low-passed by the tyres and
suspension, so the IMU sees real (small) pitch and roll motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tomd_datasets.synth._noise import F64, rng_for
from tomd_datasets.synth._terrain import Terrain
from tomd_datasets.synth._trail import Trail

__all__ = [
    "GRAVITY",
    "Pose",
    "Trajectory",
    "enu_to_geodetic",
    "geodetic_to_enu",
    "quat_from_matrix",
    "rot_zyx",
]

#: Standard gravity (m/s²) used for the IMU's specific force.
GRAVITY = 9.80665

_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)


def rot_zyx(yaw: F64, pitch: F64, roll: F64) -> F64:
    """Rotation matrices ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (body → world), shape (..., 3, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    r = np.empty((*np.shape(yaw), 3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def quat_from_matrix(r: F64) -> F64:
    """Unit quaternions (..., 4) as (x, y, z, w), w ≥ 0, from rotation matrices (..., 3, 3)."""
    m = np.asarray(r, np.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = np.stack(
        [
            np.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                    1 + tr,
                ],
                -1,
            ),
            np.stack(
                [
                    1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + m[..., 1, 1] - m[..., 0, 0] - m[..., 2, 2],
                    m[..., 1, 2] + m[..., 2, 1],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + m[..., 2, 2] - m[..., 0, 0] - m[..., 1, 1],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    # Use the numerically largest of the four standard forms.
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.asarray(np.where(q[..., 3:4] < 0, -q, q), np.float64)


def enu_to_geodetic(
    east: F64, north: F64, up: F64, datum: tuple[float, float, float]
) -> tuple[F64, F64, F64]:
    """Local ENU metres → WGS84 latitude, longitude (degrees) and ellipsoidal height (m).

    Uses the meridian and prime-vertical radii of curvature at the datum: for
    the few hundred metres of a trail the error is far below a millimetre.
    """
    lat0, lon0, h0 = datum
    phi = np.radians(lat0)
    s2 = np.sin(phi) ** 2
    m_rad = _WGS84_A * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s2) ** 1.5
    n_rad = _WGS84_A / np.sqrt(1 - _WGS84_E2 * s2)
    lat = lat0 + np.degrees(np.asarray(north) / (m_rad + h0))
    lon = lon0 + np.degrees(np.asarray(east) / ((n_rad + h0) * np.cos(phi)))
    return lat, lon, h0 + np.asarray(up, np.float64)


def geodetic_to_enu(
    lat: F64, lon: F64, alt: F64, datum: tuple[float, float, float]
) -> tuple[F64, F64, F64]:
    """Inverse of :func:`enu_to_geodetic`."""
    lat0, lon0, h0 = datum
    phi = np.radians(lat0)
    s2 = np.sin(phi) ** 2
    m_rad = _WGS84_A * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s2) ** 1.5
    n_rad = _WGS84_A / np.sqrt(1 - _WGS84_E2 * s2)
    north = np.radians(np.asarray(lat) - lat0) * (m_rad + h0)
    east = np.radians(np.asarray(lon) - lon0) * (n_rad + h0) * np.cos(phi)
    return east, north, np.asarray(alt, np.float64) - h0


@dataclass(frozen=True)
class Pose:
    """Pose of the robot's sensor (LiDAR) frame in the world at one instant.

    Attributes:
        position: (3,) LiDAR origin in world ENU (m).
        rotation: (3, 3) body → world rotation (body: x forward, y left, z up).
        base: (3,) the robot's ground contact point below its centre (m).
        yaw, pitch, roll: the rotation as ZYX Euler angles (rad); yaw from east,
            counter-clockwise; pitch positive nose-down; roll positive left-up.
    """

    position: F64
    rotation: F64
    base: F64
    yaw: float
    pitch: float
    roll: float

    def quaternion(self) -> tuple[float, float, float, float]:
        """Body-in-world orientation as (x, y, z, w)."""
        q = quat_from_matrix(self.rotation)
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    def to_world(self, points: F64) -> F64:
        """Body-frame points (N, 3) → world."""
        return np.asarray(points, np.float64) @ self.rotation.T + self.position

    def to_body(self, points: F64) -> F64:
        """World points (N, 3) → body frame."""
        return (np.asarray(points, np.float64) - self.position) @ self.rotation


def _catmull_rom(table: F64, u: F64) -> tuple[F64, F64]:
    """Value and derivative (per knot spacing) of a uniform Catmull–Rom spline.

    ``table``: (K, C) knots; ``u``: (N,) knot coordinates (clamped to [1, K-2)).
    """
    k = table.shape[0]
    uu = np.clip(np.asarray(u, np.float64), 1.0, k - 2.000001)
    i = np.floor(uu).astype(np.intp)
    f = (uu - i)[:, None]
    p0, p1, p2, p3 = table[i - 1], table[i], table[i + 1], table[i + 2]
    c1 = -p0 + p2
    c2 = 2 * p0 - 5 * p1 + 4 * p2 - p3
    c3 = -p0 + 3 * p1 - 3 * p2 + p3
    val = 0.5 * (2 * p1 + c1 * f + c2 * f * f + c3 * f * f * f)
    der = 0.5 * (c1 + 2 * c2 * f + 3 * c3 * f * f)
    return val, der


class Trajectory:
    """The robot's drive along the trail for one sequence.

    Args:
        seed, index: world seed and sequence index (speed wobble, steering).
        trail, terrain: the world.
        duration: sequence length (s).
        speed: mean speed (m/s).
        reverse: drive the route end → start.
        s_start: arc length (m) of the start (forward runs).
        route_length: arc length (m) of the route; reversed runs start there.
        mount_height: LiDAR origin above the ground plane (m).
        mount_forward: LiDAR origin ahead of the base centre (m).
    """

    #: Knot spacing (s) of the pose table.
    DT = 0.02
    #: Wheel contact points (forward, left) relative to the base centre (m):
    #: Rover Pro wheelbase ≈ 0.48 m, track ≈ 0.40 m.
    WHEELS = ((0.24, 0.2), (0.24, -0.2), (-0.24, 0.2), (-0.24, -0.2))

    def __init__(
        self,
        seed: int,
        index: int,
        trail: Trail,
        terrain: Terrain,
        *,
        duration: float,
        speed: float,
        reverse: bool,
        s_start: float,
        route_length: float,
        mount_height: float = 0.5,
        mount_forward: float = 0.12,
    ) -> None:
        rng = rng_for(seed, "seq/trajectory", index)
        self.duration = float(duration)
        self.speed = float(speed)
        self.reverse = bool(reverse)
        self.mount = np.array([mount_forward, 0.0, mount_height])
        pad = 2.0
        n = int(np.ceil((duration + 2 * pad) / self.DT)) + 3
        self.t0 = -pad - self.DT
        tau = self.t0 + np.arange(n) * self.DT
        # Speed: slow throttle variation of a tele-operated robot (±10 %).
        p1, p2 = rng.uniform(12.0, 25.0), rng.uniform(4.0, 7.0)
        f1, f2 = rng.uniform(0, 2 * np.pi, 2)
        a1, a2 = 0.06, 0.04
        w1, w2 = 2 * np.pi / p1, 2 * np.pi / p2
        self._speed_params = (a1, w1, f1, a2, w2, f2)
        s = speed * (
            tau
            - a1 / w1 * (np.cos(w1 * tau + f1) - np.cos(f1))
            - a2 / w2 * (np.cos(w2 * tau + f2) - np.cos(f2))
        )
        sigma = (route_length - s) if reverse else (s_start + s)
        a = trail.a_of_s(sigma)
        # Steering wobble about the centreline (a few cm), fading out when still.
        wob = min(1.0, speed / 0.2)
        q1, q2 = rng.uniform(7.0, 12.0), rng.uniform(2.5, 4.5)
        g1, g2 = rng.uniform(0, 2 * np.pi, 2)
        e = wob * (
            0.05 * np.sin(2 * np.pi * tau / q1 + g1) + 0.02 * np.sin(2 * np.pi * tau / q2 + g2)
        )
        u, nrm = trail.axes
        f1d = trail.lateral_d1(a)
        tang = u[None, :] + f1d[:, None] * nrm[None, :]
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        left = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
        xy = trail.centre(a) + e[:, None] * left
        vel = np.gradient(xy, self.DT, axis=0)
        heading_dir = -tang if reverse else tang
        # Near standstill the heading is the route direction.
        v_eff = vel + 1e-4 * heading_dir
        yaw = np.unwrap(np.arctan2(v_eff[:, 1], v_eff[:, 0]))
        z, pitch, roll = self._ride(terrain, xy, yaw)
        self._table = np.stack([xy[:, 0], xy[:, 1], z, yaw, pitch, roll], axis=1)
        self._sigma = sigma

    def _ride(self, terrain: Terrain, xy: F64, yaw: F64) -> tuple[F64, F64, F64]:
        """Height, pitch and roll of the body at positions ``xy`` heading ``yaw``.

        From the ground under the wheels, then low-passed (tyres, suspension):
        the body rides the ground, not every blade of grass.
        """
        cy, sy = np.cos(yaw), np.sin(yaw)
        hw = []
        for fwd, lft in self.WHEELS:
            wx = xy[:, 0] + fwd * cy - lft * sy
            wy = xy[:, 1] + fwd * sy + lft * cy
            hw.append(
                terrain.height(wx.astype(np.float32), wy.astype(np.float32)).astype(np.float64)
            )
        fl, fr, rl, rr = hw
        z = 0.25 * (fl + fr + rl + rr)
        pitch = np.arctan2(0.5 * ((rl + rr) - (fl + fr)), 0.48)
        roll = np.arctan2(0.5 * ((fl + rl) - (fr + rr)), 0.40)
        k = round(0.12 / self.DT)
        ker = np.exp(-0.5 * (np.arange(-3 * k, 3 * k + 1) / k) ** 2)
        ker /= ker.sum()

        def smooth(v: F64) -> F64:
            return np.convolve(np.pad(v, 3 * k, mode="edge"), ker, mode="valid")

        return smooth(z), smooth(pitch), smooth(roll)

    # -- evaluation -----------------------------------------------------------
    def _knots(self, tau: F64) -> F64:
        return (np.asarray(tau, np.float64) - self.t0) / self.DT

    def state(self, tau: npt.ArrayLike) -> tuple[F64, F64, F64, F64]:
        """Vectorised pose at sequence times ``tau`` (s).

        Returns ``(position (N,3), rotation (N,3,3), base (N,3), euler (N,3))``:
        LiDAR origin, body → world rotation, ground point under the base centre,
        and (yaw, pitch, roll).
        """
        tau = np.atleast_1d(np.asarray(tau, np.float64))
        val, _ = _catmull_rom(self._table, self._knots(tau))
        base = val[:, :3]
        euler = val[:, 3:]
        rot = rot_zyx(euler[:, 0], euler[:, 1], euler[:, 2])
        pos = base + rot @ self.mount
        return pos, rot, base, euler

    def pose(self, tau: float) -> Pose:
        pos, rot, base, eu = self.state(np.array([tau]))
        return Pose(
            position=pos[0],
            rotation=rot[0],
            base=base[0],
            yaw=float(eu[0, 0]),
            pitch=float(eu[0, 1]),
            roll=float(eu[0, 2]),
        )

    def imu_truth(self, tau: npt.ArrayLike, h: float = 0.005) -> tuple[F64, F64, F64]:
        """Noise-free IMU at sequence times ``tau`` (s), at the body origin.

        Returns ``(quaternion (N,4) x,y,z,w body-in-ENU, angular velocity (N,3)
        rad/s in the body frame, specific force (N,3) m/s² in the body frame)``.
        Specific force is ``Rᵀ(a + g·ẑ)``: (0, 0, +9.81) at rest and level.
        """
        tau = np.atleast_1d(np.asarray(tau, np.float64))
        pm, rm, _, _ = self.state(tau - h)
        p0, r0, _, _ = self.state(tau)
        pp, rp, _, _ = self.state(tau + h)
        acc = (pp - 2 * p0 + pm) / (h * h)
        rdot = (rp - rm) / (2 * h)
        w = np.einsum("nji,njk->nik", r0, rdot)  # Rᵀ Ṙ = [ω]×
        omega = np.stack(
            [
                0.5 * (w[:, 2, 1] - w[:, 1, 2]),
                0.5 * (w[:, 0, 2] - w[:, 2, 0]),
                0.5 * (w[:, 1, 0] - w[:, 0, 1]),
            ],
            1,
        )
        f_world = acc + np.array([0.0, 0.0, GRAVITY])
        f_body = np.einsum("nji,nj->ni", r0, f_world)
        return quat_from_matrix(r0), omega, f_body

    def command(self, tau: npt.ArrayLike, lag: float = 0.1) -> tuple[F64, F64]:
        """Tele-operation command at ``tau``: forward speed (m/s) and yaw rate (rad/s).

        The operator leads the motion by ``lag`` seconds (the robot's response time).
        """
        t = np.atleast_1d(np.asarray(tau, np.float64)) + lag
        a1, w1, f1, a2, w2, f2 = self._speed_params
        v = self.speed * (1 + a1 * np.sin(w1 * t + f1) + a2 * np.sin(w2 * t + f2))
        _, der = _catmull_rom(self._table, self._knots(t))
        return v, der[:, 3] / self.DT
