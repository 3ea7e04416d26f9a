"""``tomd predict`` on recordings without a LiDAR: frames on the left camera's clock.

Synthetic bags (``Image`` and ``CompressedImage``) copied by rosbags' converter without
their ``PointCloud2`` topic, as ROS1 bags, ROS2 MCAP and sqlite3 folders. The RGB-only
model writes masks, the video and ``predict.json`` (its accounting on the camera
clock), with the masks it gives the same images on the LiDAR clock of the original; a
model that reads depth is refused in one line.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from bagkit import ros1_copy, ros2_copy

import model_zoo
from model_zoo.cli import main
from model_zoo.predict import PredictConfig, predict, read_report
from tomd_datasets.labels import load_mask

LIDAR_TOPIC = "/ouster/points"
LEFT_TOPIC = "/zedx/zed_node/left/image_rect_color"


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One 1 s synthetic sequence (64x36, 10 Hz) per image kind: raw ``Image`` (bgra8) and
    ``CompressedImage`` (jpeg), ROS1 bags."""
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    root = tmp_path_factory.mktemp("camera-only")
    cfg = SynthConfig(
        sequences=1, duration_s=1.0, image_size=(64, 36), lidar_beams=16, lidar_columns=128
    )
    bags = {}
    for kind, encoding in (("image", "bgra8"), ("compressed", "jpeg")):
        opts = SynthOptions(formats=("bag",), image_encoding=encoding, jobs=1)
        write_synth(root / kind, cfg, opts, progress=False)
        bags[kind] = next((root / kind / "bags").glob("*.bag"))
    return {"root": root, "bags": bags}


def _saved(root: Path, name: str) -> Path:
    """The registered model ``name`` with its tiny kwargs and seeded random weights, saved."""
    torch.manual_seed(0)
    spec = model_zoo.get_model_spec(name)
    model = model_zoo.create_model(name, **spec.tiny_kwargs)
    folder = root / name
    model.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def rgb_weights(world) -> Path:
    return _saved(world["root"], "dmf_none_rgb_rgb")


@pytest.fixture(scope="module")
def depth_weights(world) -> Path:
    return _saved(world["root"], "dmf_mixed_rgb_rgdd")


def _run(src: Path, weights: Path, out: Path, **kw) -> tuple[object, dict[int, np.ndarray]]:
    """``predict`` on ``src``: the report and each frame's mask by its left image's stamp."""
    masks: dict[int, np.ndarray] = {}
    report = predict(
        PredictConfig(sources=(src,), weights=str(weights), out=out, progress=False, **kw),
        on_frame=lambda f: masks.__setitem__(f.camera_timestamp_ns, f.mask),
    )
    return report, masks


def _left_stamps(src: Path) -> list[int]:
    from rosbags.highlevel import AnyReader

    paths = [src]
    with AnyReader(paths) as reader:
        conns = [c for c in reader.connections if c.topic.startswith(LEFT_TOPIC)]
        assert conns
        out = []
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    return sorted(out)


def _copy(world: dict, kind: str, fmt: str, dst: Path, exclude=(LIDAR_TOPIC,)) -> Path:
    bag = world["bags"][kind]
    if fmt == "ros1":
        return ros1_copy(bag, dst / f"{bag.stem}.bag", exclude)
    return ros2_copy(bag, dst / bag.stem, fmt, exclude)


@pytest.mark.parametrize(
    ("kind", "fmt"),
    [("image", "ros1"), ("compressed", "ros1"), ("image", "mcap"), ("compressed", "sqlite3")],
)
def test_rgb_model_on_a_camera_only_recording(world, rgb_weights, tmp_path, kind, fmt) -> None:
    src = _copy(world, kind, fmt, tmp_path / "src")
    from tomd_datasets.sources import open_source

    with open_source(src) as opened:
        assert not any(t.msgtype.endswith("PointCloud2") for t in opened.topics)
    out = tmp_path / "out"
    rc = main(["predict", str(src), "--weights", str(rgb_weights), "--out", str(out), "--quiet"])
    assert rc == 0
    stamps = _left_stamps(src)
    assert len(stamps) == 10
    sequence = world["bags"][kind].stem
    # a mask per left image, named by its stamp (the camera clock's)
    masks = sorted((out / "masks" / sequence).glob("*.png"))
    assert [int(p.stem) for p in masks] == stamps
    assert load_mask(masks[0]).shape == (36, 64)
    # the overlay video holds every frame
    cap = cv2.VideoCapture(str(out / "overlay" / f"{sequence}.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == len(stamps)
    # predict.json: every image accounted for, on the camera clock
    d = read_report(out)
    (source,) = d["sources"]
    acc = source["accounting"]
    assert acc["clock"] == "camera"
    assert acc["camera_read"] == acc["kept"] == d["frames"] == source["frames"] == len(stamps)
    assert "lidar_read" not in acc
    assert acc["dropped"] == {}
    assert acc["missing_optional"]["lidar"] == len(stamps)
    assert source["first_ns"] == stamps[0]
    assert source["last_ns"] == stamps[-1]
    assert source["calibration"] == "not used (the model reads rgb)"
    assert d["latency"]["sparse_depth"]["median_ms"] == 0  # no depth made


@pytest.mark.parametrize("kind", ["image", "compressed"])
def test_camera_clock_masks_equal_the_lidar_clocks(world, rgb_weights, tmp_path, kind) -> None:
    """The same images give the same masks whichever clock they come on."""
    bag = world["bags"][kind]
    lidar_report, on_lidar = _run(bag, rgb_weights, tmp_path / "lidar", overlay=False)
    assert lidar_report.sources[0].accounting["clock"] == "lidar"
    src = _copy(world, kind, "ros1", tmp_path / "src")
    _, on_camera = _run(src, rgb_weights, tmp_path / "camera", overlay=False)
    shared = on_lidar.keys() & on_camera.keys()
    assert len(shared) >= len(on_lidar) - 1 >= 8
    assert all(np.array_equal(on_lidar[t], on_camera[t]) for t in shared)


def test_camera_clock_pipelined_masks_equal_the_sequential_ones(
    world, rgb_weights, tmp_path
) -> None:
    src = _copy(world, "compressed", "mcap", tmp_path / "src")
    got = {}
    for pipeline in (True, False):
        out = tmp_path / str(pipeline)
        report, _ = _run(src, rgb_weights, out, pipeline=pipeline)
        assert report.sources[0].accounting["clock"] == "camera"
        got[pipeline] = {p.name: p.read_bytes() for p in sorted((out / "masks").rglob("*.png"))}
    assert len(got[True]) == 10
    assert got[True] == got[False]


def test_rgb_model_on_the_camera_clock_with_a_recording(world, rgb_weights, tmp_path) -> None:
    """``--recording``: the camera-only bag copied, a mask after each of its left images."""
    from rosbags.highlevel import AnyReader

    from model_zoo._recording import MASK_TOPIC

    src = _copy(world, "compressed", "ros1", tmp_path / "src")
    rec = tmp_path / "pred.mcap"
    _, masks = _run(src, rgb_weights, tmp_path / "out", overlay=False, recording=rec)
    with AnyReader([rec]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
    assert LIDAR_TOPIC not in topics
    assert topics[MASK_TOPIC] == len(masks) == topics[f"{LEFT_TOPIC}/compressed"] == 10


def test_a_depth_model_without_lidar_is_one_line(world, depth_weights, tmp_path, capsys) -> None:
    src = _copy(world, "image", "ros1", tmp_path / "src")
    out = tmp_path / "out"
    rc = main(["predict", str(src), "--weights", str(depth_weights), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("tomd predict: error:")
    assert "dmf_mixed_rgb_rgdd reads rgb, rgd_d" in err
    assert "rgd_d needs a LiDAR" in err
    assert f"{LEFT_TOPIC} (sensor_msgs/msg/Image, 10 msgs)" in err
    assert "PointCloud2" not in err
    assert not list(out.glob("masks/*/*.png"))


def test_a_recording_without_lidar_or_camera_is_one_line(
    world, rgb_weights, tmp_path, capsys
) -> None:
    src = _copy(world, "image", "ros1", tmp_path / "src", exclude=(LIDAR_TOPIC, LEFT_TOPIC))
    rc = main(["predict", str(src), "--weights", str(rgb_weights), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1, err
    assert "frames need a lidar or a left camera stream, and it has neither" in err
    assert "/yoctopuce/lux" in err
