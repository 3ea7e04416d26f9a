"""Decoders of ROS messages into this package's records, by message type.

- ``PointCloud2``: a zero-copy structured view of ``data`` whose dtype is built
  from the message's own ``fields``, ``point_step`` and endianness;
- ``Image`` (bgra8, bgr8, rgba8, rgb8, mono8, mono16) and ``CompressedImage``
  (JPEG/PNG) → H×W×3 uint8 RGB;
- ``NavSatFix``, ``Imu``, ``Twist`` / ``TwistStamped``;
- lux: ``Float32`` / ``Float64`` / ``Illuminance`` / any bag-defined type with a
  numeric field (the reader picks which).

Each takes the deserialised message (rosbags' dataclass); :func:`decoder_for`
picks one by stream and message type (never by size).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from tomd_datasets.errors import DecodeError, StreamError
from tomd_datasets.sources._image import check_encoded
from tomd_datasets.sources.records import (
    CameraImage,
    GnssFix,
    ImuReading,
    PointCloud,
    Stream,
    Twist,
)

__all__ = ["cloud_dtype", "decode_image_msg", "decoder_for", "encoded_decoder"]

_PF_TYPES: dict[int, str] = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def cloud_dtype(fields: Sequence[Any], point_step: int, is_bigendian: bool) -> np.dtype[Any]:
    """The numpy dtype of one point, from a PointCloud2's ``fields``.

    Raises:
        DecodeError: unknown datatype, a field past ``point_step``, or no x/y/z.
    """
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    order = ">" if is_bigendian else "<"
    for f in fields:
        code = _PF_TYPES.get(int(f.datatype))
        if code is None:
            raise DecodeError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
        count = int(f.count) if int(f.count) > 0 else 1
        base = np.dtype(order + code)
        if int(f.offset) + base.itemsize * count > point_step:
            raise DecodeError(
                f"PointCloud2 field {f.name!r} (offset {f.offset}) runs past "
                f"point_step {point_step}"
            )
        if f.name in names:
            continue
        names.append(str(f.name))
        formats.append(base if count == 1 else (base, count))
        offsets.append(int(f.offset))
    missing = [n for n in ("x", "y", "z") if n not in names]
    if missing:
        raise DecodeError(f"PointCloud2 has no {'/'.join(missing)} field (fields: {names})")
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )


def _decode_cloud(msg: Any) -> PointCloud:
    h, w, step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    dtype = cloud_dtype(msg.fields, step, bool(msg.is_bigendian))
    data = np.asarray(msg.data, dtype=np.uint8)
    if row_step < w * step:
        raise DecodeError(f"PointCloud2 row_step {row_step} < width {w} × point_step {step}")
    if data.size < h * row_step:
        raise DecodeError(
            f"PointCloud2 data has {data.size} bytes, header says {h}×{row_step}={h * row_step}"
        )
    if row_step == w * step:
        points = np.frombuffer(data, dtype=dtype, count=h * w)
    else:  # padded rows: gather the used part of every row
        rows = data[: h * row_step].reshape(h, row_step)[:, : w * step]
        points = np.frombuffer(np.ascontiguousarray(rows), dtype=dtype)
    return PointCloud(points=points, height=h, width=w)


_CHANNELS = {"bgra8": 4, "rgba8": 4, "bgr8": 3, "rgb8": 3, "mono8": 1, "8uc1": 1, "mono16": 1}


def decode_image_msg(msg: Any) -> npt.NDArray[np.uint8]:
    """``sensor_msgs/Image`` → H×W×3 uint8 RGB.

    Decoding happens only when a sample's value is asked for (images nobody
    looks at cost nothing). bgra8, bgr8 and rgba8 rows without padding are
    packed to RGB by OpenCV (a fraction of a millisecond for 1080p, where
    numpy's strided copy takes ~10 ms and every encoder needs packed pixels);
    rgb8, and padded rows, give a strided view of the buffer. mono8/mono16 are
    expanded to three channels (a copy).

    Raises:
        DecodeError: unsupported encoding or a data size that disagrees with the header.
    """
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = _CHANNELS.get(enc)
    if ch is None:
        raise DecodeError(f"unsupported image encoding {msg.encoding!r}")
    bpp = 2 if enc == "mono16" else 1
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch * bpp or data.size < h * step:
        raise DecodeError(
            f"image {w}x{h} {enc} with step {step} does not fit {data.size} bytes of data"
        )
    rows = data[: h * step].reshape(h, step)[:, : w * ch * bpp]
    if enc == "mono16":
        big = bool(msg.is_bigendian)
        px = np.ascontiguousarray(rows).view(">u2" if big else "<u2").reshape(h, w)
        gray = (px >> 8).astype(np.uint8)
        return np.repeat(gray[:, :, None], 3, axis=2)
    img = rows.reshape(h, w, ch)
    if ch == 1:
        return np.repeat(img, 3, axis=2)
    packed = step == w * ch
    if packed and enc in _TO_RGB:
        return np.asarray(cv2.cvtColor(img, _TO_RGB[enc]), np.uint8)
    if enc in ("bgra8", "bgr8"):
        return img[:, :, 2::-1]
    return img[:, :, :3]


_TO_RGB = {
    "bgra8": cv2.COLOR_BGRA2RGB,
    "bgr8": cv2.COLOR_BGR2RGB,
    "rgba8": cv2.COLOR_RGBA2RGB,
}


def _decode_compressed_encoded(msg: Any) -> CameraImage:
    """A ``CompressedImage``, checked, with its bytes when they can be stored as they are."""
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    return check_encoded(data, f"compressed image ({msg.format!r}, {len(data)} bytes)")


def _decode_compressed(msg: Any) -> npt.NDArray[np.uint8]:
    buf = np.asarray(msg.data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise DecodeError(f"compressed image ({msg.format!r}, {buf.size} bytes) does not decode")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def _lux_value(v: Any) -> float:
    """A lux reading; NaN, infinite or negative is a corrupt message, not a light level."""
    lux = float(v)
    if not np.isfinite(lux) or lux < 0:
        raise DecodeError(f"lux reading {lux!r} is not a finite, non-negative illuminance")
    return lux


def _vec3(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _decode_imu(msg: Any) -> ImuReading:
    q = msg.orientation
    return ImuReading(
        (float(q.x), float(q.y), float(q.z), float(q.w)),
        _vec3(msg.angular_velocity),
        _vec3(msg.linear_acceleration),
    )


def _decode_fix(msg: Any) -> GnssFix:
    return GnssFix(
        float(msg.latitude),
        float(msg.longitude),
        float(msg.altitude),
        int(msg.status.status),
        tuple(float(x) for x in np.asarray(msg.position_covariance).ravel()),
        int(msg.position_covariance_type),
    )


def _decode_twist(msg: Any) -> Twist:
    tw = msg.twist if hasattr(msg, "twist") else msg
    return Twist(_vec3(tw.linear), _vec3(tw.angular))


def decoder_for(
    stream: Stream, msgtype: str, msg: Callable[[bytes], Any], lux_field: str | None
) -> Callable[[bytes], Any]:
    """The decoder of ``stream``'s messages of ``msgtype``, given their deserialiser ``msg``.

    Args:
        lux_field: for a lux topic of a type other than ``Illuminance``, its numeric field.

    Raises:
        StreamError: a lux topic whose type has no numeric field.
    """
    if stream is Stream.LIDAR:
        return lambda raw: _decode_cloud(msg(raw))
    if stream in (Stream.LEFT, Stream.RIGHT):
        if msgtype.endswith("/CompressedImage"):
            return lambda raw: _decode_compressed(msg(raw))
        return lambda raw: decode_image_msg(msg(raw))
    if stream is Stream.IMU:
        return lambda raw: _decode_imu(msg(raw))
    if stream is Stream.GNSS:
        return lambda raw: _decode_fix(msg(raw))
    if stream is Stream.CMD_VEL:
        return lambda raw: _decode_twist(msg(raw))
    if msgtype.endswith("/Illuminance"):
        return lambda raw: _lux_value(msg(raw).illuminance)
    if lux_field is None:
        raise StreamError(f"lux type {msgtype} has no numeric field")
    field = lux_field
    return lambda raw: _lux_value(getattr(msg(raw), field))


def encoded_decoder(msg: Callable[[bytes], Any]) -> Callable[[bytes], CameraImage]:
    """Decoder of a ``CompressedImage`` topic that also returns the recorded bytes."""
    return lambda raw: _decode_compressed_encoded(msg(raw))
