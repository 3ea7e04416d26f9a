"""Accounting: every LiDAR message read is either a kept frame or a drop with a reason.

Each bad-input case below is built into a small bag (or released folder),
assembled into frames, and checked: ``kept + sum(dropped) == read``, the
expected reason is counted the expected number of times, and the per-stream
message counts are those of the input. One conversion runs end to end and
checks the same books in ``tomd_info.json`` (per source and stream) and their
summary in the card.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from bagkit import MS, T0, make_cloud, make_events

from tomd_datasets._frame_report import SkipReason
from tomd_datasets.frames import DropReason, FrameReport, assemble_frames
from tomd_datasets.sources import Stream
from tomd_datasets.sources.records import BadRows
from tomd_datasets.sources.rosbag import BagSource
from tomd_datasets.synth.writers import DEFAULT_BAG_TOPICS, BagSink

Events = list[tuple[int, Stream, Any]]


def _raw(sink: BagSink, stream: Stream, t: int, value: Any) -> bytes:
    mt = sink._msgtype(stream)
    return sink.ts.serialize_ros1(sink._payload(stream, mt, sink._header(stream, t), value), mt)


def write(path: Path, events: Events, tamper: Callable[[BagSink, int, Stream, Any], bool]) -> Path:
    """Write ``events``; ``tamper(sink, t, stream, value)`` may write its own bytes instead."""
    with BagSink(path) as sink:
        for t, s, v in events:
            if not tamper(sink, t, s, v):
                sink.write(t, s, v)
    return path


def books(path: Path, bad_rows: BadRows = "error") -> FrameReport:
    with BagSource([path]) as src:
        rep = FrameReport(str(path))
        frames = list(assemble_frames(src, "seq", report=rep, bad_rows=bad_rows))
    assert rep.kept == len(frames)
    assert rep.kept + rep.dropped_total == rep.read  # the invariant, on every case
    # every drop counted again by the file (here: the topic) it came from
    assert {r: sum(f.values()) for r, f in rep.dropped_files.items()} == rep.dropped
    rep.check()
    return rep


def _lidar_times(n: int) -> list[int]:
    return [T0 + k * 100 * MS for k in range(n)]


def _at(k: int) -> int:
    return T0 + k * 100 * MS


def case_duplicate(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
    if s is Stream.LIDAR and t == _at(2):
        sink.write(t, s, v)
        sink.write(t, s, v)  # the same stamp twice
        return True
    return False


def case_backwards(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
    if s is Stream.LIDAR and t == _at(3):  # stamped before frame 2, recorded in order
        sink.writer.write(sink._conn(s), t, _raw(sink, s, _at(2) - 10 * MS, v))
        return True
    return False


def case_corrupt_cloud(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
    if s is Stream.LIDAR and t == _at(1):
        raw = _raw(sink, s, t, v)
        sink.writer.write(sink._conn(s), t, raw[: len(raw) // 2])  # payload cut in half
        return True
    return False


def case_corrupt_left(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
    if s is Stream.LEFT and t == _at(4) + 2 * MS:
        T = sink.ts.types
        msg = T["sensor_msgs/msg/Image"](
            header=sink._header(s, t),
            height=4,
            width=6,
            encoding="bgra8",
            is_bigendian=0,
            step=24,
            data=np.zeros(10, np.uint8),  # 10 bytes for a 96-byte image
        )
        raw = sink.ts.serialize_ros1(msg, "sensor_msgs/msg/Image")
        sink.writer.write(sink._conn(s), t, raw)
        return True
    return False


def case_missing_left(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
    return s is Stream.LEFT and t == _at(0) + 2 * MS  # frame 0 has no left image


def case_bad_lux(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
    if s is Stream.LUX and t in (_at(1) + 7 * MS, _at(3) + 7 * MS):
        value = -5.0 if t == _at(1) + 7 * MS else float("nan")
        sink.write(t, s, value)  # a negative and a NaN illuminance
        return True
    return False


CASES = {
    "duplicate-stamp": (case_duplicate, DropReason.DUPLICATE_TIMESTAMP, 1, 1),
    "stamp-backwards": (case_backwards, DropReason.TIMESTAMP_BACKWARDS, 1, 0),
    "corrupt-cloud": (case_corrupt_cloud, DropReason.CORRUPT_CLOUD, 1, 0),
    "corrupt-left-image": (case_corrupt_left, DropReason.CORRUPT_LEFT_IMAGE, 1, 0),
    "missing-left-image": (case_missing_left, DropReason.NO_LEFT_IMAGE, 1, 0),
    # a lux sample is interpolated into the frames on both sides of it: 2 bad, 4 drops
    "bad-lux": (case_bad_lux, DropReason.CORRUPT_PAYLOAD, 4, 0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_bag_input(tmp_path: Path, case: str) -> None:
    """Each fault drops exactly the frames it damages, with its reason; the rest are kept."""
    tamper, reason, n, extra = CASES[case]
    events = make_events(6)
    rep = books(write(tmp_path / f"{case}.bag", events, tamper))
    assert rep.read == 6 + extra
    assert rep.dropped == {reason.value: n}, rep.dropped
    assert rep.kept == 6 + extra - n
    assert rep.messages[Stream.LIDAR.value] == 6 + extra
    stream = {"corrupt-left-image": Stream.LEFT, "bad-lux": Stream.LUX}.get(case, Stream.LIDAR)
    assert rep.dropped_files == {reason.value: {DEFAULT_BAG_TOPICS[stream]: n}}
    assert len(rep.lines()) == 1


def test_bad_messages_skipped(tmp_path: Path) -> None:
    """``bad_rows="skip"``: the two bad lux messages are left out, counted by topic, and the
    four frames that read them are kept, their lux from the sound messages around them."""
    path = write(tmp_path / "bad-lux.bag", make_events(6), case_bad_lux)
    rep = books(path, "skip")
    assert rep.dropped == {}
    assert rep.kept == 6
    lux = DEFAULT_BAG_TOPICS[Stream.LUX]
    assert rep.skipped == {SkipReason.UNDECODABLE_MESSAGE.value: {lux: 2}}
    reason = SkipReason.UNDECODABLE_MESSAGE.value
    assert rep.lines() == [f"2 messages dropped: {reason} ({path} {lux})"]
    assert sum(lux in e for e in rep.decode_errors) == 2  # each with its cause
    sound = books(write(tmp_path / "lux.bag", make_events(6), lambda *a: False), "skip")
    assert sound.skipped == {}


def test_oversized_message(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A message over MAX_MESSAGE_BYTES is refused with a clear error and counted."""
    from tomd_datasets.sources import _ros1

    events = make_events(4)
    big = make_cloud(0, beams=16, cols=64)  # 1024 points x 48 bytes
    events = [(t, s, big if (s is Stream.LIDAR and t == _at(2)) else v) for t, s, v in events]
    path = write(tmp_path / "big.bag", events, lambda *a: False)
    monkeypatch.setattr(_ros1, "MAX_MESSAGE_BYTES", 20_000)
    rep = books(path)
    assert rep.dropped == {DropReason.CORRUPT_CLOUD.value: 1}
    assert any("over the 20000 byte limit" in e and str(path) in e for e in rep.decode_errors)


def test_truncated_then_salvaged(tmp_path: Path) -> None:
    """A bag cut mid-way is refused; salvaged, its surviving frames balance the books."""
    from tomd_datasets.errors import BagDamagedError
    from tomd_datasets.sources.salvage import salvage_bag

    whole = write(tmp_path / "whole.bag", make_events(6), lambda *a: False)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])
    with pytest.raises(BagDamagedError, match=str(cut)):
        BagSource([cut]).open()
    report = salvage_bag(cut, tmp_path / "fixed.bag")
    rep = books(tmp_path / "fixed.bag")
    assert rep.read == report.recovered["/ouster/points"]
    assert 0 < rep.read < 6


def test_released_damaged_files(tmp_path: Path) -> None:
    """A released sequence with a corrupt .npy and a corrupt left PNG: both drops counted."""
    from tomd_datasets.sources.released import ReleasedSource
    from tomd_datasets.synth.writers import ReleasedSink  # noqa: F401 - layout reference

    root = tmp_path / "TOMD_06_14_24_part1"
    (root / "Pointclouds").mkdir(parents=True)
    (root / "Images" / "left").mkdir(parents=True)
    for k in range(5):
        t = _at(k)
        np.save(root / "Pointclouds" / f"{t}.npy", np.ones((8, 4), np.float32) * k)
        cv2.imwrite(str(root / "Images" / "left" / f"{t}.png"), np.full((4, 6, 3), k, np.uint8))
    (root / "Pointclouds" / f"{_at(1)}.npy").write_bytes(b"\x93NUMPY garbage")
    (root / "Images" / "left" / f"{_at(3)}.png").write_bytes(b"\x89PNG\r\n\x1a\n cut")
    with ReleasedSource(root) as src:
        rep = FrameReport(str(root))
        frames = list(assemble_frames(src, root.name, report=rep))
    assert rep.read == 5
    assert rep.kept == len(frames) == 3
    assert rep.dropped == {
        DropReason.CORRUPT_CLOUD.value: 1,
        DropReason.CORRUPT_LEFT_IMAGE.value: 1,
    }
    assert any(f"{_at(1)}.npy" in e for e in rep.decode_errors)


@pytest.mark.slow
def test_conversion_report(tmp_path: Path) -> None:
    """``tomd convert`` on a faulty bag: tomd_info.json holds the same books, per stream."""
    from tomd_datasets.dataset import ConvertOptions, convert

    def tamper(sink: BagSink, t: int, s: Stream, v: Any) -> bool:
        return any(
            c(sink, t, s, v) for c in (case_duplicate, case_corrupt_cloud, case_missing_left)
        )

    write(tmp_path / "faulty.bag", make_events(8), tamper)
    out = tmp_path / "repo"
    convert(
        [tmp_path / "faulty.bag"],
        out,
        ConvertOptions(
            configs=("sequences",),
            explicit_configs=True,
            scale_calibration=True,
            progress=False,
            window_s=0.3,
        ),
    )
    info = json.loads((out / "tomd_info.json").read_text("utf-8"))
    acc = info["accounting"]["faulty"]
    assert acc["lidar_read"] == 9
    assert acc["dropped"] == {
        DropReason.DUPLICATE_TIMESTAMP.value: 1,
        DropReason.CORRUPT_CLOUD.value: 1,
        DropReason.NO_LEFT_IMAGE.value: 1,
    }
    assert acc["kept"] + sum(acc["dropped"].values()) == acc["lidar_read"]
    assert acc["kept"] == acc["rows"] == 6
    assert acc["messages"][Stream.LIDAR.value] == 9
    assert acc["messages"][Stream.LEFT.value] == 7
    assert acc["messages"][Stream.IMU.value] == 32
    card = (out / "README.md").read_text("utf-8")
    assert "| `faulty` |" in card
    assert "| 9 | 6 | 3 (" in card
    row = next(line for line in card.splitlines() if line.startswith("| `faulty` |"))
    for reason in acc["dropped"]:
        assert f"{reason}: 1" in row
    assert "lidar 9" in row
    assert "imu 32" in row
