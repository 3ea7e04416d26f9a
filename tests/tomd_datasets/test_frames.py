from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tomd_datasets.errors import ConfigError, DecodeError, FrameError, StreamError
from tomd_datasets.frames import (
    DropReason,
    FrameReport,
    FrameTolerances,
    assemble_frames,
    frame_clock,
    match_annotations,
)
from tomd_datasets.sources import ImuReading, PointCloud, Sample, Stream, TopicInfo, Twist

MS = 1_000_000
T0 = 1_718_359_200_000_000_000


class ListSource:
    """An in-memory source: the real Sample type over a list, in the order given."""

    def __init__(self, samples, streams=None):
        self.name = "mem"
        self.samples_ = list(samples)
        present = streams or {s.stream for s in self.samples_}
        self.resolved = {s: TopicInfo(f"/{s.value}", "x", 0) for s in present}
        self.topics = list(self.resolved.values())

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def time_span(self):
        ts = [s.timestamp_ns for s in self.samples_]
        return min(ts), max(ts)

    def samples(self, streams=None, *, start_ns=None, stop_ns=None):
        for s in self.samples_:
            if streams is not None and s.stream not in streams:
                continue
            if start_ns is not None and s.timestamp_ns < start_ns:
                continue
            if stop_ns is not None and s.timestamp_ns >= stop_ns:
                continue
            yield s


def _cloud(marker: float) -> PointCloud:
    pts = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    pts["x"] = marker
    return PointCloud(pts, 1, 2)


def _s(stream, t, value):
    return Sample(stream, t, f"/{stream.value}", lambda v=value: v)


def _bad(stream, t):
    def fail():
        raise DecodeError(f"bad {stream} at {t}")

    return Sample(stream, t, f"/{stream.value}", fail)


def _img(v):
    return np.full((2, 3, 3), v, np.uint8)


def _sorted(samples):
    return sorted(samples, key=lambda s: s.timestamp_ns)


def test_nearest_image_within_tolerance_and_drop_outside():
    samples = [
        _s(Stream.LIDAR, T0, _cloud(0)),
        _s(Stream.LEFT, T0 - 30 * MS, _img(1)),
        _s(Stream.LEFT, T0 + 10 * MS, _img(2)),  # nearest to frame 0
        _s(Stream.LIDAR, T0 + 100 * MS, _cloud(1)),
        _s(Stream.LIDAR, T0 + 200 * MS, _cloud(2)),
        _s(Stream.LEFT, T0 + 260 * MS, _img(3)),  # 60 ms from frame 2: out of 50 ms
    ]
    rep = FrameReport("mem")
    frames = list(assemble_frames(ListSource(_sorted(samples)), "seq", report=rep))
    assert [f.index for f in frames] == [0]
    assert frames[0].left[0, 0, 0] == 2
    assert frames[0].left_timestamp_ns == T0 + 10 * MS
    assert rep.read == 3
    assert rep.kept == 1
    assert rep.dropped == {DropReason.NO_LEFT_IMAGE.value: 2}
    # a wider tolerance keeps frame 2; frame 1 is 90 ms from its nearest image
    rep2 = FrameReport("mem")
    tol = FrameTolerances(image_ns=60 * MS)
    frames2 = list(assemble_frames(ListSource(_sorted(samples)), "seq", tol, report=rep2))
    assert [f.index for f in frames2] == [0, 2]
    assert frames2[1].left[0, 0, 0] == 3
    assert rep2.dropped == {DropReason.NO_LEFT_IMAGE.value: 1}


def test_duplicate_backwards_and_corrupt_clouds_are_dropped_with_reasons():
    lidar = [
        _s(Stream.LIDAR, T0, _cloud(0)),
        _s(Stream.LIDAR, T0, _cloud(1)),  # duplicate stamp
        _s(Stream.LIDAR, T0 + 100 * MS, _cloud(2)),
        _s(Stream.LIDAR, T0 + 50 * MS, _cloud(3)),  # goes backwards (arrives late)
        _bad(Stream.LIDAR, T0 + 200 * MS),
        _s(Stream.LIDAR, T0 + 300 * MS, _cloud(5)),
    ]
    images = [_s(Stream.LEFT, T0 + k * 50 * MS, _img(k)) for k in range(8)]
    # images arrive first, then the clouds in the (disordered) order above
    src = ListSource(images + lidar)
    rep = FrameReport("mem")
    tol = FrameTolerances(lookahead_ns=0)
    frames = list(assemble_frames(src, "seq", tol, report=rep))
    assert [f.cloud.points["x"][0] for f in frames] == [0, 2, 5]
    assert [f.index for f in frames] == [0, 2, 5]
    assert rep.dropped == {
        DropReason.DUPLICATE_TIMESTAMP.value: 1,
        DropReason.TIMESTAMP_BACKWARDS.value: 1,
        DropReason.CORRUPT_CLOUD.value: 1,
    }
    assert rep.kept + rep.dropped_total == rep.read == 6
    assert any("bad lidar" in e for e in rep.decode_errors)


def test_lux_interpolated_and_stream_that_stops_halfway():
    samples = [_s(Stream.LIDAR, T0 + k * 100 * MS, _cloud(k)) for k in range(10)]
    samples += [_s(Stream.LEFT, T0 + k * 100 * MS + 3 * MS, _img(k)) for k in range(10)]
    # lux at 10 Hz offset by 50 ms, only during the first half
    samples += [_s(Stream.LUX, T0 + k * 100 * MS - 50 * MS, 100.0 * k) for k in range(6)]
    rep = FrameReport("mem")
    frames = list(assemble_frames(ListSource(_sorted(samples)), "seq", report=rep))
    lux = [f.lux for f in frames]
    assert lux[:5] == pytest.approx([50.0, 150.0, 250.0, 350.0, 450.0])
    # frame 5 is 50 ms after the last lux sample: nearest within 200 ms
    assert lux[5] == pytest.approx(500.0)
    assert lux[6] == pytest.approx(500.0)  # 150 ms: still within tolerance
    assert lux[7:] == [None, None, None]
    assert rep.missing["lux"] == 3
    assert rep.kept == 10
    # nearest mode picks a sample, no interpolation
    frames_n = list(
        assemble_frames(ListSource(_sorted(samples)), "seq", FrameTolerances(lux_mode="nearest"))
    )
    assert frames_n[0].lux == 0.0  # tie at 50 ms: the earlier sample
    # lux required: the frames without it are dropped, with the reason
    rep_r = FrameReport("mem")
    tol = FrameTolerances(require=frozenset({Stream.LIDAR, Stream.LEFT, Stream.LUX}))
    kept = list(assemble_frames(ListSource(_sorted(samples)), "seq", tol, report=rep_r))
    assert len(kept) == 7
    assert rep_r.dropped == {DropReason.NO_LUX.value: 3}


def _quat_z(angle):
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def test_imu_slerp_and_linear_interpolation():
    samples = [
        _s(Stream.LIDAR, T0 + 25 * MS, _cloud(0)),
        _s(Stream.LEFT, T0 + 25 * MS, _img(0)),
        _s(Stream.IMU, T0, ImuReading(_quat_z(0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 9.0))),
        _s(Stream.IMU, T0 + 100 * MS, ImuReading(_quat_z(math.pi / 2), (0, 0, 3.0), (0, 0, 11.0))),
    ]
    # a 100 ms IMU gap is more than the default 50 ms: no IMU
    rep = FrameReport("mem")
    f0 = next(assemble_frames(ListSource(_sorted(samples)), "seq", report=rep))
    assert f0.imu is None
    assert rep.missing["imu"] == 1
    tol = FrameTolerances(imu_gap_ns=100 * MS)
    f = next(assemble_frames(ListSource(_sorted(samples)), "seq", tol))
    assert f.imu is not None
    np.testing.assert_allclose(f.imu.orientation, _quat_z(math.pi / 8), atol=1e-12)
    assert f.imu.angular_velocity == pytest.approx((0.0, 0.0, 1.5))
    assert f.imu.linear_acceleration == pytest.approx((0.0, 0.0, 9.5))


def test_cmd_vel_is_last_held_and_expires():
    samples = [_s(Stream.LIDAR, T0 + k * 500 * MS, _cloud(k)) for k in range(5)]
    samples += [_s(Stream.LEFT, T0 + k * 500 * MS, _img(k)) for k in range(5)]
    samples += [
        _s(Stream.CMD_VEL, T0 - 10 * MS, Twist((0.2, 0, 0), (0, 0, 0.1))),
        _s(Stream.CMD_VEL, T0 + 600 * MS, Twist((0.3, 0, 0), (0, 0, 0.0))),
    ]
    frames = list(assemble_frames(ListSource(_sorted(samples)), "seq"))
    cmds = [f.cmd_vel.linear[0] if f.cmd_vel else None for f in frames]
    # 0 s: held from -10 ms; 0.5 s: 510 ms old, still held; 1.0 s: newer command;
    # 1.5 s: 900 ms old; 2.0 s: 1.4 s old -> expired
    assert cmds == [0.2, 0.2, 0.3, 0.3, None]


def test_gnss_nearest_within_tolerance():
    from tomd_datasets.sources import GnssFix

    fix = GnssFix(54.77, -1.57, 60.0, 2, (0.0,) * 9, 2)
    samples = [
        _s(Stream.LIDAR, T0, _cloud(0)),
        _s(Stream.LEFT, T0, _img(0)),
        _s(Stream.LIDAR, T0 + 1000 * MS, _cloud(1)),
        _s(Stream.LEFT, T0 + 1000 * MS, _img(0)),
        _s(Stream.GNSS, T0 + 200 * MS, fix),
    ]
    frames = list(assemble_frames(ListSource(_sorted(samples)), "seq"))
    assert frames[0].gnss == fix
    assert frames[0].gnss_timestamp_ns == T0 + 200 * MS
    assert frames[1].gnss is None


def test_corrupt_optional_stream_drops_frame_with_reason():
    sec = 1000 * MS
    samples = [
        _s(Stream.LIDAR, T0, _cloud(0)),
        _s(Stream.LEFT, T0, _img(0)),
        _bad(Stream.LUX, T0 + 5 * MS),
        _s(Stream.LIDAR, T0 + sec, _cloud(1)),
        _s(Stream.LEFT, T0 + sec, _img(1)),
        _s(Stream.LUX, T0 + sec + 5 * MS, 40.0),
    ]
    rep = FrameReport("mem")
    frames = list(assemble_frames(ListSource(samples), "seq", report=rep))
    assert [(f.index, f.lux) for f in frames] == [(1, 40.0)]
    assert rep.dropped == {DropReason.CORRUPT_PAYLOAD.value: 1}
    assert rep.decodes["lux"] == {"ok": 1, "failed": 1, "first": f"bad lux at {T0 + 5 * MS}"}


def test_corrupt_left_image_drops_frame():
    samples = [
        _s(Stream.LIDAR, T0, _cloud(0)),
        _bad(Stream.LEFT, T0 + MS),
        _s(Stream.LIDAR, T0 + 100 * MS, _cloud(1)),
        _s(Stream.LEFT, T0 + 101 * MS, _img(1)),
    ]
    rep = FrameReport("mem")
    assert [f.index for f in assemble_frames(ListSource(samples), "seq", report=rep)] == [1]
    assert rep.dropped == {DropReason.CORRUPT_LEFT_IMAGE.value: 1}


@pytest.mark.parametrize("stream", [Stream.LEFT, Stream.LUX])
def test_a_stream_none_of_whose_messages_decodes_is_one_error(stream):
    """Not 50 counted drops: one error naming the stream and the first failure."""
    samples = []
    for k in range(50):
        t = T0 + k * 100 * MS
        samples += [_s(Stream.LIDAR, t, _cloud(k)), _s(Stream.LEFT, t + MS, _img(k))]
        samples.append(_s(Stream.LUX, t + 2 * MS, 10.0))
    samples = [_bad(s.stream, s.timestamp_ns) if s.stream is stream else s for s in samples]
    with pytest.raises(
        DecodeError,
        match=rf"mem: no {stream} message decodes \(\d+ tried, none worked\); "
        rf"the first: bad {stream} at {T0 + (1 if stream is Stream.LEFT else 2) * MS}$",
    ):
        list(assemble_frames(ListSource(samples), "seq"))


def test_windows_reproduce_the_whole_run():
    samples = [_s(Stream.LIDAR, T0 + k * 100 * MS, _cloud(k)) for k in range(30)]
    samples += [_s(Stream.LEFT, T0 + k * 100 * MS + 7 * MS, _img(k % 200)) for k in range(30)]
    samples += [_s(Stream.LUX, T0 + k * 100 * MS + 40 * MS, float(k)) for k in range(30)]
    src = ListSource(_sorted(samples))
    whole = [(f.index, f.timestamp_ns, f.lux) for f in assemble_frames(src, "seq")]
    parts = []
    for i0 in range(0, 30, 7):
        i1 = min(i0 + 7, 30)
        start, stop = T0 + i0 * 100 * MS, T0 + i1 * 100 * MS
        parts += [
            (f.index, f.timestamp_ns, f.lux)
            for f in assemble_frames(src, "seq", start_ns=start, stop_ns=stop, first_index=i0)
        ]
    assert parts == whole
    assert len(whole) == 30


def test_bad_tolerances():
    with pytest.raises(ConfigError):
        FrameTolerances(image_ns=-1).validated()
    with pytest.raises(ConfigError):
        FrameTolerances(lux_mode="cubic").validated()
    with pytest.raises(ConfigError):
        FrameTolerances(require=frozenset({Stream.LEFT})).validated()


# -- the camera clock ---------------------------------------------------------------------

CAMERA_ONLY = FrameTolerances(require=frozenset({Stream.LEFT}))


def test_camera_clock_without_lidar_makes_a_frame_of_every_left_image():
    samples = [_s(Stream.LEFT, T0 + k * 66 * MS, _img(k)) for k in range(6)]  # 15 Hz
    samples += [_s(Stream.LUX, T0 + k * 100 * MS, 10.0 * k) for k in range(5)]
    src = ListSource(_sorted(samples))
    assert frame_clock(src) == "camera"
    rep = FrameReport("mem")
    frames = list(assemble_frames(src, "seq", CAMERA_ONLY, clock="camera", report=rep))
    assert [f.index for f in frames] == list(range(6))
    assert [f.timestamp_ns for f in frames] == [T0 + k * 66 * MS for k in range(6)]
    assert all(f.timestamp_ns == f.left_timestamp_ns for f in frames)
    assert [int(f.left[0, 0, 0]) for f in frames] == list(range(6))
    assert all(f.clock == "camera" and f.sweep is None for f in frames)
    assert all(f.lidar_timestamp_ns is None for f in frames)
    assert frames[1].lux == pytest.approx(6.6)  # interpolated at the image's time
    with pytest.raises(FrameError, match="frame 0 .*has no LiDAR sweep"):
        frames[0].cloud  # noqa: B018
    assert rep.clock == "camera"
    assert rep.missing == {s: 6 for s in ("lidar", "right", "gnss", "imu", "cmd_vel")}
    d = rep.to_dict()
    assert d["clock"] == "camera"
    assert d["camera_read"] == d["kept"] == 6
    assert "lidar_read" not in d


def test_camera_clock_matches_the_nearest_sweep_and_may_require_it():
    samples = [_s(Stream.LEFT, T0 + k * 50 * MS, _img(k)) for k in range(6)]  # 20 Hz
    # sweeps at 10 Hz, 5 ms after every other image; the last one is missing
    samples += [_s(Stream.LIDAR, T0 + k * 100 * MS + 5 * MS, _cloud(k)) for k in range(2)]
    src = ListSource(_sorted(samples))
    assert frame_clock(src) == "lidar"
    rep = FrameReport("mem")
    frames = list(assemble_frames(src, "seq", clock="camera", report=rep))  # LiDAR required
    # images 0..3 have a sweep within 50 ms (45 ms at most); 4 and 5 do not
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert [f.cloud.points["x"][0] for f in frames] == [0, 0, 1, 1]
    assert [f.lidar_timestamp_ns for f in frames] == [T0 + 5 * MS] * 2 + [T0 + 105 * MS] * 2
    assert rep.dropped == {DropReason.NO_LIDAR.value: 2}
    optional = list(assemble_frames(src, "seq", CAMERA_ONLY, clock="camera"))
    assert [f.index for f in optional] == list(range(6))
    assert [f.sweep is None for f in optional] == [False] * 4 + [True] * 2


def test_camera_clock_drops_duplicates_and_damaged_images_and_counts_bad_sweeps():
    samples = [
        _s(Stream.LEFT, T0, _img(0)),
        _s(Stream.LIDAR, T0 + 2 * MS, _cloud(0)),
        _s(Stream.LEFT, T0, _img(1)),  # duplicate stamp
        _bad(Stream.LEFT, T0 + 50 * MS),
        _s(Stream.LEFT, T0 + 100 * MS, _img(3)),
        _bad(Stream.LIDAR, T0 + 101 * MS),
        _s(Stream.LEFT, T0 + 150 * MS, _img(4)),
    ]
    rep = FrameReport("mem")
    frames = list(
        assemble_frames(ListSource(samples), "seq", CAMERA_ONLY, clock="camera", report=rep)
    )
    assert [f.index for f in frames] == [0, 3, 4]
    assert frames[0].cloud.points["x"][0] == 0
    assert frames[1].sweep is None  # damaged, and not required: noted, the frame kept
    assert any("bad lidar" in e for e in rep.decode_errors)
    assert rep.dropped == {
        DropReason.DUPLICATE_TIMESTAMP.value: 1,
        DropReason.CORRUPT_LEFT_IMAGE.value: 1,
    }
    assert rep.kept + rep.dropped_total == rep.read == 5


def test_camera_clock_windows_reproduce_the_whole_run():
    samples = [_s(Stream.LEFT, T0 + k * 66 * MS, _img(k % 200)) for k in range(40)]
    samples += [_s(Stream.LUX, T0 + k * 100 * MS + 40 * MS, float(k)) for k in range(27)]
    src = ListSource(_sorted(samples))
    whole = [
        (f.index, f.timestamp_ns, f.lux)
        for f in assemble_frames(src, "seq", CAMERA_ONLY, clock="camera")
    ]
    parts, total = [], FrameReport("mem", clock="camera")
    for i0 in range(0, 40, 9):
        i1 = min(i0 + 9, 40)
        start, stop = T0 + i0 * 66 * MS, T0 + i1 * 66 * MS
        rep = FrameReport("mem")
        frames = assemble_frames(
            src,
            "seq",
            CAMERA_ONLY,
            clock="camera",
            report=rep,
            start_ns=start,
            stop_ns=stop,
            first_index=i0,
        )
        parts += [(f.index, f.timestamp_ns, f.lux) for f in frames]
        total = total.merge(rep)
    assert parts == whole
    assert len(whole) == 40
    assert total.read == total.kept == 40
    with pytest.raises(FrameError, match="clock"):
        total.merge(FrameReport("mem"))  # the LiDAR clock's books do not add to the camera's


def test_clock_choice_and_its_refusals():
    lidar_only = ListSource([_s(Stream.LIDAR, T0, _cloud(0))])
    assert frame_clock(lidar_only) == "lidar"
    nothing = ListSource([_s(Stream.LUX, T0, 1.0)])
    with pytest.raises(StreamError, match="need a lidar or a left camera stream.*/lux"):
        frame_clock(nothing)
    with pytest.raises(ConfigError, match="left stream is the frame clock"):
        FrameTolerances(require=frozenset({Stream.LIDAR})).validated("camera")
    with pytest.raises(ConfigError, match="clock must be lidar or camera"):
        FrameTolerances().validated("gnss")  # type: ignore[arg-type]
    camera_only = ListSource([_s(Stream.LEFT, T0, _img(0))])
    with pytest.raises(StreamError, match="frames need lidar"):
        list(assemble_frames(camera_only, "seq", clock="camera"))  # the default requires it


def test_match_annotations_by_timestamp_and_image_name():
    frames = [(T0, T0 + 3 * MS), (T0 + 100 * MS, T0 + 104 * MS)]
    files = [
        Path(f"{T0 + 3 * MS}.png"),  # by left image stamp
        Path(f"{(T0 + 100 * MS) / 1e9:.9f}.png"),  # by LiDAR stamp in seconds
        Path(f"{T0 + 500 * MS}.png"),  # no frame
        Path("mask_final.png"),  # not a timestamp
        Path(f"{T0}.png"),  # second file for frame 0
    ]
    m = match_annotations(files, frames)
    assert m.by_frame == {T0: files[0], T0 + 100 * MS: files[1]} or m.by_frame == {
        T0: files[4],
        T0 + 100 * MS: files[1],
    }
    assert len(m.unmatched) == 2
    assert Path(f"{T0 + 500 * MS}.png") in m.unmatched
    assert m.unreadable == [Path("mask_final.png")]
