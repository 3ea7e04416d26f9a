"""The released-layout writer of the synthetic world: one sequence as the public
release's extracted folders (:class:`ReleasedSink`)::

    <sequence>/Images/left/<ts>.png  Images/right/<ts>.png
    <sequence>/Pointclouds/<ts>.npy  (N, 4) float32 x, y, z, intensity
    <sequence>/IMU/imu.csv  GPS/pvt.csv  GPS/navstafix.csv
    <sequence>/Lux/illuminance.csv  Control/cmd_vel.csv  calibration.txt

``<ts>`` is the timestamp in integer nanoseconds.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, Literal

import cv2
import numpy as np

from tomd_datasets.rig import Calibration
from tomd_datasets.sources.records import GnssFix, ImuReading, Stream, Twist

__all__ = ["CsvStyle", "ReleasedSink"]

CsvStyle = Literal["plain", "rostopic"]


def _csv_time(t_ns: int) -> str:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return f"{sec}.{nsec:09d}"


class ReleasedSink:
    """Writes one sequence in the public release's extracted layout (see module docstring).

    ``csv_style``: ``plain`` writes named headers with times in seconds;
    ``rostopic`` writes ``rostopic echo -p`` style (``%time``, ``field.*``, ns).
    """

    def __init__(self, seq_dir: Path, calibration: Calibration, *, csv_style: CsvStyle) -> None:
        self.dir = seq_dir
        self.style = csv_style
        for sub in ("Images/left", "Images/right", "Pointclouds", "IMU", "GPS", "Lux", "Control"):
            (seq_dir / sub).mkdir(parents=True, exist_ok=True)
        (seq_dir / "calibration.txt").write_text(calibration.to_text(), encoding="utf-8")
        self._files: list[IO[str]] = []
        self._csv: dict[str, Any] = {}
        self._seq: dict[str, int] = {}
        self.count = 0

    def __enter__(self) -> ReleasedSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for f in self._files:
            f.close()

    def _writer(self, rel: str, header: Sequence[str]) -> Any:
        w = self._csv.get(rel)
        if w is None:
            f = (self.dir / rel).open("w", newline="", encoding="utf-8")
            self._files.append(f)
            w = csv.writer(f)
            w.writerow(header)
            self._csv[rel] = w
        return w

    def _row(self, rel: str, t_ns: int, names: Sequence[str], values: Sequence[Any]) -> None:
        """Write one row; ``names`` are dotted ROS field paths (``orientation.x``)."""
        if self.style == "plain":
            header = ["timestamp", *[n.replace(".", "_") for n in names]]
            row = [_csv_time(t_ns), *values]
        else:
            seq = self._seq.get(rel, 0)
            self._seq[rel] = seq + 1
            stamped = not rel.startswith("Control") and not rel.startswith("Lux")
            pre = ["field.header.seq", "field.header.stamp", "field.header.frame_id"]
            header = ["%time", *(pre if stamped else []), *[f"field.{n}" for n in names]]
            # %time is the bag record time, which the synthetic bags set to the stamp
            row = [t_ns, *([seq, t_ns, "frame"] if stamped else []), *values]
        self._writer(rel, header).writerow(row)

    def write(self, t_ns: int, stream: Stream, value: Any) -> None:
        """Write one event; masks are not release content and must not be passed here."""
        if stream in (Stream.LEFT, Stream.RIGHT):
            path = self.dir / "Images" / stream.value / f"{t_ns}.png"
            cv2.imwrite(str(path), cv2.cvtColor(value, cv2.COLOR_RGB2BGR))
        elif stream is Stream.LIDAR:
            pts = np.asarray(value).reshape(-1)
            arr = np.stack([pts["x"], pts["y"], pts["z"], pts["intensity"]], axis=1)
            np.save(self.dir / "Pointclouds" / f"{t_ns}.npy", arr.astype(np.float32))
        elif stream is Stream.IMU:
            imu: ImuReading = value
            names = [
                *(f"orientation.{a}" for a in "xyzw"),
                *(f"angular_velocity.{a}" for a in "xyz"),
                *(f"linear_acceleration.{a}" for a in "xyz"),
            ]
            vals = [*imu.orientation, *imu.angular_velocity, *imu.linear_acceleration]
            self._row("IMU/imu.csv", t_ns, names, [f"{v:.9g}" for v in vals])
        elif stream is Stream.GNSS:
            self._write_fix(t_ns, value)
        elif stream is Stream.LUX:
            self._row(
                "Lux/illuminance.csv",
                t_ns,
                ["lux" if self.style == "plain" else "data"],
                [f"{float(value):.2f}"],
            )
        elif stream is Stream.CMD_VEL:
            tw: Twist = value
            names = [*(f"linear.{a}" for a in "xyz"), *(f"angular.{a}" for a in "xyz")]
            self._row(
                "Control/cmd_vel.csv", t_ns, names, [f"{v:.6g}" for v in (*tw.linear, *tw.angular)]
            )
        self.count += 1

    def _write_fix(self, t_ns: int, fix: GnssFix) -> None:
        """A fix's rows: ``GPS/navstafix.csv`` (NavSatFix) and ``GPS/pvt.csv`` (u-blox PVT)."""
        names = [
            "status.status",
            "latitude",
            "longitude",
            "altitude",
            *(f"position_covariance{i}" for i in range(9)),
            "position_covariance_type",
        ]
        gvals: list[object] = [
            fix.status,
            f"{fix.latitude:.10f}",
            f"{fix.longitude:.10f}",
            f"{fix.altitude:.4f}",
            *(f"{c:.6g}" for c in fix.covariance),
            fix.covariance_type,
        ]
        self._row("GPS/navstafix.csv", t_ns, names, gvals)
        self._row(
            "GPS/pvt.csv",
            t_ns,
            ["lat", "lon", "height", "h_msl", "vel_n", "vel_e", "vel_d"],
            [
                f"{fix.latitude:.10f}",
                f"{fix.longitude:.10f}",
                f"{fix.altitude:.4f}",
                f"{fix.altitude - 48.0:.4f}",
                0,
                0,
                0,
            ],
        )
