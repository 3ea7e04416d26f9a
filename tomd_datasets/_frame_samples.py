"""Sample buffers and interpolation for frame assembly (:mod:`tomd_datasets.frames`).

A :class:`SampleBuffer` holds the recent samples of one stream in stamp order;
:func:`lux_at`, :func:`imu_at` and :func:`cmd_at` read a stream's value at a
frame's time from it, by the rules :mod:`~tomd_datasets.frames` documents.
This module does not know the tolerances object: callers pass the values.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from tomd_datasets.sources.records import ImuReading, Sample, Twist

__all__ = ["SampleBuffer", "cmd_at", "imu_at", "interp_imu", "lerp3", "lux_at", "slerp"]


def slerp(
    q0: tuple[float, float, float, float], q1: tuple[float, float, float, float], a: float
) -> tuple[float, float, float, float]:
    """Spherical interpolation of unit quaternions (x, y, z, w), shortest path."""
    v0 = np.asarray(q0, np.float64)
    v1 = np.asarray(q1, np.float64)
    n0, n1 = np.linalg.norm(v0), np.linalg.norm(v1)
    if n0 == 0 or n1 == 0:
        return q0 if a < 0.5 else q1
    v0, v1 = v0 / n0, v1 / n1
    dot = float(np.dot(v0, v1))
    if dot < 0:
        v1, dot = -v1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to float precision and stable
        v = v0 + a * (v1 - v0)
    else:
        th = math.acos(dot)
        v = (math.sin((1 - a) * th) * v0 + math.sin(a * th) * v1) / math.sin(th)
    v /= np.linalg.norm(v)
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


def lerp3(
    a: tuple[float, float, float], b: tuple[float, float, float], f: float
) -> tuple[float, float, float]:
    return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))


def interp_imu(s0: ImuReading, s1: ImuReading, f: float) -> ImuReading:
    return ImuReading(
        slerp(s0.orientation, s1.orientation, f),
        lerp3(s0.angular_velocity, s1.angular_velocity, f),
        lerp3(s0.linear_acceleration, s1.linear_acceleration, f),
    )


class SampleBuffer:
    """Recent samples of one stream, in stamp order (inserted nearly sorted)."""

    def __init__(self) -> None:
        self.items: deque[Sample] = deque()

    def add(self, s: Sample) -> None:
        items = self.items
        if not items or items[-1].timestamp_ns <= s.timestamp_ns:
            items.append(s)
            return
        # out of order by receive time: insert in place (rare, small distance)
        i = len(items) - 1
        while i >= 0 and items[i].timestamp_ns > s.timestamp_ns:
            i -= 1
        items.insert(i + 1, s)

    def prune(self, before_ns: int, keep_last: bool) -> None:
        """Forget samples older than ``before_ns`` (keeping the newest of them if asked)."""
        items = self.items
        while len(items) > (1 if keep_last else 0) and items[0].timestamp_ns < before_ns:
            if keep_last and len(items) > 1 and items[1].timestamp_ns > before_ns:
                break
            items.popleft()

    def nearest(self, t: int, tol: int) -> list[Sample]:
        """Samples within ``tol`` of t, nearest first (ties: the earlier first)."""
        c = [s for s in self.items if abs(s.timestamp_ns - t) <= tol]
        c.sort(key=lambda s: (abs(s.timestamp_ns - t), s.timestamp_ns))
        return c

    def around(self, t: int) -> tuple[Sample | None, Sample | None]:
        """The last sample at or before t and the first after it."""
        before: Sample | None = None
        after: Sample | None = None
        for s in self.items:
            if s.timestamp_ns <= t:
                before = s
            else:
                after = s
                break
        return before, after


def lux_at(buf: SampleBuffer | None, t: int, lux_ns: int, interpolate: bool) -> float | None:
    """Lux at t: interpolated between samples within ``lux_ns`` around t, else the nearest."""
    if buf is None:
        return None
    if interpolate:
        b, a = buf.around(t)
        if b is not None and b.timestamp_ns == t:
            return float(b.value())
        if (
            b is not None
            and a is not None
            and t - b.timestamp_ns <= lux_ns
            and a.timestamp_ns - t <= lux_ns
        ):
            f = (t - b.timestamp_ns) / (a.timestamp_ns - b.timestamp_ns)
            v0, v1 = float(b.value()), float(a.value())
            return v0 + f * (v1 - v0)
    near = buf.nearest(t, lux_ns)
    return float(near[0].value()) if near else None


def imu_at(buf: SampleBuffer | None, t: int, gap_ns: int) -> ImuReading | None:
    """IMU at t, interpolated from the samples around it when at most ``gap_ns`` apart."""
    if buf is None:
        return None
    b, a = buf.around(t)
    if b is not None and b.timestamp_ns == t:
        v: ImuReading = b.value()
        return v
    if b is None or a is None or a.timestamp_ns - b.timestamp_ns > gap_ns:
        return None
    f = (t - b.timestamp_ns) / (a.timestamp_ns - b.timestamp_ns)
    return interp_imu(b.value(), a.value(), f)


def cmd_at(buf: SampleBuffer | None, t: int, max_age_ns: int) -> Twist | None:
    """The last command at or before t, if not older than ``max_age_ns``."""
    if buf is None:
        return None
    b, _ = buf.around(t)
    if b is None or t - b.timestamp_ns > max_age_ns:
        return None
    v: Twist = b.value()
    return v
