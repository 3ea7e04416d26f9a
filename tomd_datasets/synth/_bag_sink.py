"""The ROS1 bag writer of the synthetic world: one sequence's events as the rig's drivers
would publish them (:class:`BagSink`).

Each bag is written to a ``.partial`` file and renamed when complete, so an
interrupted run leaves no bag that looks whole.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tomd_datasets.sources.records import GnssFix, ImuReading, Stream, Twist

__all__ = [
    "CUSTOM_LUX_MSGDEF",
    "CUSTOM_LUX_TYPE",
    "DEFAULT_BAG_TOPICS",
    "BagSink",
    "ImageEncoding",
    "LuxType",
]

#: Topic names of the synthetic bags: the drivers' usual defaults.
DEFAULT_BAG_TOPICS: dict[Stream, str] = {
    Stream.LIDAR: "/ouster/points",
    Stream.LEFT: "/zedx/zed_node/left/image_rect_color",
    Stream.RIGHT: "/zedx/zed_node/right/image_rect_color",
    Stream.IMU: "/zedx/zed_node/imu/data",
    Stream.GNSS: "/ublox/fix",
    Stream.LUX: "/yoctopuce/lux",
    Stream.CMD_VEL: "/cmd_vel",
}

_FRAME_IDS: dict[Stream, str] = {
    Stream.LIDAR: "os_sensor",
    Stream.LEFT: "zedx_left_camera_optical_frame",
    Stream.RIGHT: "zedx_right_camera_optical_frame",
    Stream.IMU: "zedx_imu_link",
    Stream.GNSS: "gps",
    Stream.LUX: "yocto_light",
}

ImageEncoding = Literal["bgra8", "bgr8", "rgb8", "jpeg", "png"]
LuxType = Literal["float32", "illuminance", "custom"]

#: A vendor-style lux message, defined in the bag itself (tests the custom-type path).
CUSTOM_LUX_TYPE = "yoctopuce_msgs/msg/LightSensor"
CUSTOM_LUX_MSGDEF = "std_msgs/Header header\nfloat64 lux\nuint8 range_index\n"

_POINTFIELD = {"<f4": 7, "<u4": 6, "<u2": 4, "<u1": 2, "<f8": 8, "<i4": 5, "<i2": 3, "|u1": 2}


class BagSink:
    """Writes one sequence's events into a ROS1 bag, as the rig's drivers would publish them."""

    def __init__(
        self,
        path: Path,
        *,
        compression: Literal["none", "lz4"] = "none",
        image_encoding: ImageEncoding = "bgra8",
        lux_type: LuxType = "float32",
        topics: dict[Stream, str] | None = None,
    ) -> None:
        self.path = path
        self.partial = path.with_name(path.name + ".partial")
        if self.partial.exists():
            self.partial.unlink()
        self.ts = get_typestore(Stores.ROS1_NOETIC)
        if lux_type == "custom":
            self.ts.register(get_types_from_msg(CUSTOM_LUX_MSGDEF, CUSTOM_LUX_TYPE))
        self.writer = Writer(self.partial)
        if compression == "lz4":
            self.writer.set_compression(Writer.CompressionFormat.LZ4)
        self.image_encoding = image_encoding
        self.lux_type = lux_type
        self.topics = {**DEFAULT_BAG_TOPICS, **(topics or {})}
        self._conns: dict[Stream, Any] = {}
        self._seq: dict[Stream, int] = {}
        self.count = 0

    def __enter__(self) -> BagSink:
        self.writer.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.writer.close()
            os.replace(self.partial, self.path)
        else:
            self.writer.abort()
            self.partial.unlink(missing_ok=True)

    def _msgtype(self, stream: Stream) -> str:
        if stream in (Stream.LEFT, Stream.RIGHT):
            compressed = self.image_encoding in ("jpeg", "png")
            return "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
        if stream is Stream.LUX:
            return {
                "float32": "std_msgs/msg/Float32",
                "illuminance": "sensor_msgs/msg/Illuminance",
                "custom": CUSTOM_LUX_TYPE,
            }[self.lux_type]
        return {
            Stream.LIDAR: "sensor_msgs/msg/PointCloud2",
            Stream.IMU: "sensor_msgs/msg/Imu",
            Stream.GNSS: "sensor_msgs/msg/NavSatFix",
            Stream.CMD_VEL: "geometry_msgs/msg/Twist",
        }[stream]

    def _conn(self, stream: Stream) -> Any:
        conn = self._conns.get(stream)
        if conn is None:
            topic = self.topics[stream]
            if stream in (Stream.LEFT, Stream.RIGHT) and self.image_encoding in ("jpeg", "png"):
                topic = topic.rstrip("/") + "/compressed"
            conn = self.writer.add_connection(topic, self._msgtype(stream), typestore=self.ts)
            self._conns[stream] = conn
        return conn

    def _header(self, stream: Stream, t_ns: int) -> Any:
        T = self.ts.types
        seq = self._seq.get(stream, 0)
        self._seq[stream] = seq + 1
        sec, nsec = divmod(t_ns, 1_000_000_000)
        return T["std_msgs/msg/Header"](
            seq=seq,
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
            frame_id=_FRAME_IDS.get(stream, ""),
        )

    def write(self, t_ns: int, stream: Stream, value: Any) -> None:
        """Serialise one event; masks are not bag content and must not be passed here."""
        T = self.ts.types
        mt = self._msgtype(stream)
        if stream is Stream.CMD_VEL:
            tw: Twist = value
            V = T["geometry_msgs/msg/Vector3"]
            msg = T[mt](linear=V(*tw.linear), angular=V(*tw.angular))
        else:
            hdr = self._header(stream, t_ns)
            msg = self._payload(stream, mt, hdr, value)
        self.writer.write(self._conn(stream), t_ns, self.ts.serialize_ros1(msg, mt))
        self.count += 1

    def _payload(self, stream: Stream, mt: str, hdr: Any, value: Any) -> Any:
        T = self.ts.types
        if stream is Stream.LIDAR:
            return self._cloud(hdr, value)
        if stream in (Stream.LEFT, Stream.RIGHT):
            return self._image(hdr, value)
        if stream is Stream.IMU:
            imu: ImuReading = value
            V = T["geometry_msgs/msg/Vector3"]
            cov = np.zeros(9, np.float64)
            return T[mt](
                header=hdr,
                orientation=T["geometry_msgs/msg/Quaternion"](*imu.orientation),
                orientation_covariance=cov,
                angular_velocity=V(*imu.angular_velocity),
                angular_velocity_covariance=cov,
                linear_acceleration=V(*imu.linear_acceleration),
                linear_acceleration_covariance=cov,
            )
        if stream is Stream.GNSS:
            fix: GnssFix = value
            return T[mt](
                header=hdr,
                status=T["sensor_msgs/msg/NavSatStatus"](status=fix.status, service=1),
                latitude=fix.latitude,
                longitude=fix.longitude,
                altitude=fix.altitude,
                position_covariance=np.asarray(fix.covariance, np.float64),
                position_covariance_type=fix.covariance_type,
            )
        lux = float(value)
        if self.lux_type == "float32":
            return T[mt](data=np.float32(lux))
        if self.lux_type == "illuminance":
            return T[mt](header=hdr, illuminance=lux, variance=0.0)
        return T[mt](header=hdr, lux=lux, range_index=0)

    def _cloud(self, hdr: Any, cloud: npt.NDArray[Any]) -> Any:
        T = self.ts.types
        h, w = cloud.shape if cloud.ndim == 2 else (1, cloud.shape[0])
        dt = cloud.dtype
        fields = []
        assert dt.names is not None
        assert dt.fields is not None
        for name in dt.names:
            fdt, off = dt.fields[name][0], dt.fields[name][1]
            fields.append(
                T["sensor_msgs/msg/PointField"](
                    name=name, offset=off, datatype=_POINTFIELD[fdt.str], count=1
                )
            )
        data = np.frombuffer(np.ascontiguousarray(cloud).tobytes(), np.uint8)
        return T["sensor_msgs/msg/PointCloud2"](
            header=hdr,
            height=h,
            width=w,
            fields=fields,
            is_bigendian=False,
            point_step=dt.itemsize,
            row_step=dt.itemsize * w,
            data=data,
            is_dense=False,
        )

    def _image(self, hdr: Any, rgb: npt.NDArray[np.uint8]) -> Any:
        T = self.ts.types
        h, w = rgb.shape[:2]
        enc = self.image_encoding
        if enc in ("jpeg", "png"):
            ext = ".jpg" if enc == "jpeg" else ".png"
            ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            assert ok
            return T["sensor_msgs/msg/CompressedImage"](
                header=hdr, format=f"rgb8; {enc} compressed bgr8", data=buf.ravel()
            )
        if enc == "bgra8":
            px = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGRA)
        elif enc == "bgr8":
            px = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        else:
            px = np.ascontiguousarray(rgb)
        ch = px.shape[2]
        return T["sensor_msgs/msg/Image"](
            header=hdr,
            height=h,
            width=w,
            encoding=enc,
            is_bigendian=0,
            step=w * ch,
            data=px.reshape(-1),
        )
