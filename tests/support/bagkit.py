"""Builders for test inputs: clouds, images and event lists, and bags written from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tomd_datasets.sources import OUSTER_DTYPE, GnssFix, ImuReading, Stream, Twist

MS = 1_000_000
T0 = 1_718_359_200_000_000_000


def make_cloud(k: int, beams: int = 4, cols: int = 8) -> np.ndarray:
    c = np.zeros((beams, cols), OUSTER_DTYPE)
    r = np.arange(beams * cols, dtype=np.float32).reshape(beams, cols)
    c["x"] = 1.0 + r + k
    c["y"] = -r / 10
    c["z"] = 0.5 + k / 100
    c["intensity"] = r * 2
    c["ring"] = np.arange(beams)[:, None]
    c["range"] = (1000 + r).astype(np.uint32)
    c[0, 0] = np.zeros((), OUSTER_DTYPE)  # a no-return point
    return c


def make_image(k: int, w: int = 6, h: int = 4) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = 10 + k
    img[..., 1] = np.arange(w)[None, :] * 20
    img[..., 2] = np.arange(h)[:, None] * 40
    return img


def make_events(n: int = 3):
    """(t, stream, value) in timestamp order: n LiDAR frames with every stream."""
    ev = []
    for k in range(n):
        t = T0 + k * 100 * MS
        ev.append((t, Stream.LIDAR, make_cloud(k)))
        ev.append((t + 2 * MS, Stream.LEFT, make_image(k)))
        ev.append((t + 2 * MS, Stream.RIGHT, make_image(k + 50)))
        for j in range(4):
            q = (0.0, 0.0, 0.1 * j, 1.0)
            ev.append(
                (t + j * 25 * MS + 1, Stream.IMU, ImuReading(q, (0.1, 0.2, k), (0.0, 0.0, 9.81)))
            )
        ev.append(
            (
                t + 5 * MS,
                Stream.GNSS,
                GnssFix(54.77 + k * 1e-6, -1.57, 60.0 + k, 2, tuple(float(i) for i in range(9)), 2),
            )
        )
        ev.append((t + 7 * MS, Stream.LUX, 12.5 * (k + 1)))
        ev.append((t + 9 * MS, Stream.CMD_VEL, Twist((0.2, 0.0, 0.0), (0.0, 0.0, 0.05 * k))))
    ev.sort(key=lambda e: e[0])
    return ev


def write_bag(path: Path, events, **kw) -> Path:
    from tomd_datasets.synth.writers import BagSink

    with BagSink(path, **kw) as sink:
        for t, s, v in events:
            sink.write(t, s, v)
    return path


def write_ros_bag(path: Path, messages) -> Path:
    """A ROS1 bag written with rosbags' own Writer and typestore, as a ROS tool would.

    ``messages``: (topic, msgtype, t_ns, build) in time order, where ``build(T, header)``
    makes the message from the typestore's classes ``T`` and a Header stamped t_ns.
    """
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    conns = {}
    with Writer(path) as w:
        for seq, (topic, msgtype, t, build) in enumerate(messages):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            header = T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="base")
            w.write(conns[topic], t, ts.serialize_ros1(build(T, header), msgtype))
    return path


def ros2_copy(bag: Path, dst: Path, storage: str, exclude_topics=()) -> Path:
    """``bag`` converted by rosbags' converter into a ROS2 bag folder (sqlite3 or mcap),
    without the topics of ``exclude_topics``."""
    return _converted(bag, dst, storage, exclude_topics)


def ros1_copy(bag: Path, dst: Path, exclude_topics=()) -> Path:
    """``bag`` copied by rosbags' converter into the ROS1 bag ``dst`` (``.bag``), without
    the topics of ``exclude_topics`` (a LiDAR-less copy, say)."""
    assert dst.suffix == ".bag", dst
    return _converted(bag, dst, "sqlite3", exclude_topics)


def _converted(bag: Path, dst: Path, storage: str, exclude_topics) -> Path:
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    dst.parent.mkdir(parents=True, exist_ok=True)
    convert(
        [bag],
        dst,
        dst_storage=storage,
        dst_version=9,
        compress=None,
        compress_mode="file",
        default_typestore=get_typestore(Stores.ROS1_NOETIC),
        typestore=None,
        exclude_topics=tuple(exclude_topics),
        include_topics=(),
        exclude_msgtypes=(),
        include_msgtypes=(),
    )
    return dst
