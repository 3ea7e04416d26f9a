"""``tomd predict`` on a tiny synthetic TOMD: inputs, masks, evaluation, Hub, ONNX, outputs."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import model_zoo
from model_zoo.benchmark.evaluate import evaluate_model, evaluate_predictions, load_model
from model_zoo.cli import main
from model_zoo.predict import STAGES, PredictConfig, overlay_image, predict, read_report
from tomd_datasets.labels import load_mask

pytestmark = pytest.mark.slow  # one synthetic world, converted and trained (~25 s), for all

MODEL = "dmf_mixed_rgb_rgdd"
SIZE = (32, 18)  # the run's training size (stored frames are 64x36)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Two 2 s sequences (bags and released folders), converted with sequence B all test,
    and a tiny mixed RGB + rgD_d model "trained" by ``train`` on A at 32x18: one step at
    lr 1e-5, so close to its seeded initialisation that it predicts both classes (a few
    real steps on 20 frames teach it "never trail", which would make the mask checks
    vacuous)."""
    from model_zoo.benchmark.train import TrainConfig, train
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    root = tmp_path_factory.mktemp("predict")
    cfg = SynthConfig(
        sequences=2, duration_s=2.0, image_size=(64, 36), lidar_beams=16, lidar_columns=128
    )
    write_synth(root / "synth", cfg, SynthOptions(jobs=1), progress=False)
    bags = sorted((root / "synth" / "bags").glob("*.bag"))
    a, b = (p.stem for p in bags)
    stamps = sorted(int(p.stem) for p in (root / "synth" / "annotations" / a).glob("*.png"))
    mid = stamps[len(stamps) // 2]
    splits = root / "splits.csv"
    splits.write_text(
        "sequence,start_ns,end_ns,split\n"
        f"{a},0,{mid},train\n{a},{mid},{2**62},validation\n{b},0,{2**62},test\n"
    )
    repo = root / "tomd"
    convert(
        bags,
        repo,
        ConvertOptions(
            configs=("annotated", "sequences"),
            splits=splits,
            empty_splits="omit",
            progress=False,
        ),
    )
    run = root / "run"
    torch.manual_seed(0)
    train(
        TrainConfig(
            model=MODEL,
            data=str(repo),
            out=run,
            tiny=True,
            size=SIZE,
            max_steps=1,
            batch_size=4,
            lr=1e-5,
            progress=False,
        )
    )
    return {
        "root": root,
        "repo": repo,
        "run": run,
        "bag_b": root / "synth" / "bags" / f"{b}.bag",
        "released_b": root / "synth" / "TOMD" / b,
        "b": b,
    }


def _masks(folder: Path) -> dict[tuple[str, int], np.ndarray]:
    return {(p.parent.name, int(p.stem)): load_mask(p) for p in sorted(folder.glob("*/*.png"))}


@pytest.fixture(scope="module")
def torch_run(world, tmp_path_factory) -> dict:
    """``predict`` of the run folder on bag B, with every frame's inputs kept."""
    out = tmp_path_factory.mktemp("torch-run")
    seen: list = []
    report = predict(
        PredictConfig(
            sources=(world["bag_b"],), weights=str(world["run"]), out=out, progress=False
        ),
        on_frame=seen.append,
    )
    return {"out": out, "report": report, "frames": seen}


def test_inputs_equal_the_converted_datasets(world, torch_run) -> None:
    from tomd_datasets.dataset import load, schema

    model = model_zoo.from_pretrained(world["run"] / "model")
    keys = model.required_inputs
    split = schema.split_name(world["b"])
    rows = load(world["repo"], "sequences", split=split, size=SIZE, modalities=keys)
    stored = {int(rows[i]["timestamp_ns"]): rows[i] for i in range(len(rows))}
    frames = torch_run["frames"]
    assert len(frames) == len(stored) > 10
    for f in frames:
        row = stored[f.timestamp_ns]
        for k in keys:
            assert f.inputs[k].shape == (1, *row[k].shape)
            assert torch.equal(f.inputs[k][0], row[k]), k
    # the run's training size came from its train_log.json
    assert frames[0].inputs["rgb"].shape[-2:] == (SIZE[1], SIZE[0])


def test_evaluate_predictions_gives_evaluate_weights_figures(world, torch_run) -> None:
    masks = torch_run["out"] / "masks"
    scored = evaluate_predictions(masks, world["repo"], split="test", progress=False)
    model = load_model(None, str(world["run"] / "model"))
    direct = evaluate_model(
        model, world["repo"], split="test", input_size=SIZE, batch_size=1, progress=False
    )
    assert scored["dataset"]["frames"] == direct["dataset"]["frames"] == len(torch_run["frames"])
    assert scored["overall"]["confusion"] == direct["overall"]["confusion"]
    assert scored["by_illumination"] == direct["by_illumination"]
    assert [f["confusion"] for f in scored["frames"]] == [f["confusion"] for f in direct["frames"]]
    # not a degenerate model: both classes predicted somewhere
    c = scored["overall"]["confusion"]
    assert c["tp"] + c["fp"] > 0
    assert c["tn"] + c["fn"] > 0


def test_masks_are_palette_pngs_named_by_lidar_stamp(world, torch_run) -> None:
    masks = torch_run["out"] / "masks" / world["b"]
    files = sorted(masks.glob("*.png"))
    assert [int(p.stem) for p in files] == [f.timestamp_ns for f in torch_run["frames"]]
    img = cv2.imread(str(files[0]), cv2.IMREAD_COLOR)[:, :, ::-1]
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert colours <= {(128, 64, 128), (244, 35, 232)}
    assert np.array_equal(load_mask(files[0]), torch_run["frames"][0].mask.astype(bool))


def test_report(torch_run) -> None:
    d = read_report(torch_run["out"])
    n = len(torch_run["frames"])
    assert d["frames"] == n
    assert not d["interrupted"]
    for stage in (*STAGES, "frame"):
        lat = d["latency"][stage]
        assert lat["median_ms"] >= 0
        assert lat["p95_ms"] >= lat["median_ms"]
    assert d["latency"]["model"]["median_ms"] > 0
    assert d["latency"]["dense_depth"]["median_ms"] > 0
    assert d["fps"] == pytest.approx(n / d["seconds"])
    assert d["realtime_factor"] == pytest.approx(d["fps"] / 10.0)
    assert d["model"]["name"] == MODEL
    assert d["model"]["backend"] == "torch"
    assert d["settings"]["size"] == list(SIZE)
    (src,) = d["sources"]
    assert src["accounting"]["kept"] == n
    assert src["frames"] == n


def test_overlay_video_reads_back_with_opencv(world, torch_run) -> None:
    video = torch_run["out"] / "overlay" / f"{world['b']}.mp4"
    cap = cv2.VideoCapture(str(video))
    got = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        got.append(bgr[:, :, ::-1])
    cap.release()
    frames = torch_run["frames"]
    assert len(got) == len(frames)
    assert got[0].shape == (36, 64, 3)
    # the drawn trail survives H.264: red where predicted, the plain image elsewhere
    from tomd_datasets.sources import open_source

    with open_source(world["released_b"]) as src:
        from tomd_datasets.frames import assemble_frames

        lefts = {f.timestamp_ns: f.left for f in assemble_frames(src, world["b"])}
    for i in (0, len(frames) // 2):
        expected = overlay_image(lefts[frames[i].timestamp_ns], frames[i].mask)
        err = np.abs(got[i].astype(int) - expected.astype(int)).mean()
        assert err < 6, err
        sel = frames[i].mask.astype(bool)
        if sel.any():  # redder than the image under it
            tint = got[i][sel].astype(int)
            plain = lefts[frames[i].timestamp_ns][sel].astype(int)
            assert (tint[:, 0] - tint[:, 2]).mean() > (plain[:, 0] - plain[:, 2]).mean() + 20


def test_released_folder_and_mcap_give_the_bags_masks(world, torch_run, tmp_path) -> None:
    from bagkit import ros2_copy

    expected = _masks(torch_run["out"] / "masks")
    mcap = ros2_copy(world["bag_b"], tmp_path / world["b"], "mcap")
    calib = world["root"] / "synth" / "calibration.txt"  # the MCAP copy is not beside it
    for src, extra in ((world["released_b"], []), (mcap, ["--calib", str(calib)])):
        out = tmp_path / f"out-{src.name}-{src.parent.name}"
        rc = main(
            [
                "predict",
                str(src),
                *extra,
                "--weights",
                str(world["run"]),
                "--out",
                str(out),
                "--quiet",
                "--no-overlay",
            ]
        )
        assert rc == 0
        got = _masks(out / "masks")
        assert got.keys() == expected.keys()
        assert all(np.array_equal(got[k], expected[k]) for k in expected)


def test_weights_from_the_loopback_hub(world, torch_run, hub, tmp_path) -> None:
    model = model_zoo.from_pretrained(world["run"] / "model")
    model.push_to_hub("tomd/predict-tiny")
    out = tmp_path / "hub"
    report = predict(
        PredictConfig(
            sources=(world["bag_b"],),
            weights="tomd/predict-tiny",
            out=out,
            size=SIZE,
            overlay=False,
            progress=False,
        )
    )
    assert report.frames == len(torch_run["frames"])
    assert ("GET", "/tomd/predict-tiny/resolve/main/model.safetensors") in hub.requests
    got, expected = _masks(out / "masks"), _masks(torch_run["out"] / "masks")
    assert got.keys() == expected.keys()
    assert all(np.array_equal(got[k], expected[k]) for k in expected)


def _iou(a: dict, b: dict) -> float:
    inter = sum(int((a[k] & b[k]).sum()) for k in a)
    union = sum(int((a[k] | b[k]).sum()) for k in a)
    return inter / union


def test_onnx_backend_agrees_with_torch(world, torch_run, tmp_path) -> None:
    expected = _masks(torch_run["out"] / "masks")
    exported = tmp_path / "exported"
    predict(
        PredictConfig(
            sources=(world["bag_b"],),
            weights=str(world["run"]),
            out=exported,
            backend="onnx",
            overlay=False,
            progress=False,
        )
    )
    onnx_file = exported / "model.onnx"
    assert onnx_file.is_file()
    from_file = tmp_path / "from-file"
    report = predict(
        PredictConfig(
            sources=(world["bag_b"],),
            weights=str(onnx_file),
            out=from_file,
            overlay=False,
            progress=False,
        )
    )
    assert report.model["backend"] == "onnx"
    assert report.model["input_size"] == list(SIZE)
    for folder in (exported, from_file):
        got = _masks(folder / "masks")
        assert got.keys() == expected.keys()
        assert _iou(got, expected) >= 0.999


def test_every_start_end(world, torch_run, tmp_path) -> None:
    all_stamps = [f.timestamp_ns for f in torch_run["frames"]]
    seen: list = []
    predict(
        PredictConfig(
            sources=(world["bag_b"],),
            weights=str(world["run"]),
            out=tmp_path / "part",
            every=3,
            start_s=0.5,
            end_s=1.5,
            overlay=False,
            progress=False,
        ),
        on_frame=seen.append,
    )
    from tomd_datasets.sources import open_source

    stamps = [f.timestamp_ns for f in seen]
    d = read_report(tmp_path / "part")
    first = d["sources"][0]
    assert d["frames"] == len(stamps) > 0
    with open_source(world["bag_b"]) as src:
        t0 = src.time_span()[0]
    # frames stamped in [0.5 s, 1.5 s) after the recording's first message, every third
    inside = [t for t in all_stamps if 0.5e9 <= t - t0 < 1.5e9]
    assert stamps == inside[::3]
    assert first["first_ns"] == stamps[0]
    assert first["last_ns"] == stamps[-1]
    assert (
        sorted(int(p.stem) for p in (tmp_path / "part" / "masks" / world["b"]).glob("*.png"))
        == stamps
    )


@pytest.mark.parametrize("pipeline", [True, False], ids=["pipelined", "sequential"])
def test_ctrl_c_leaves_complete_outputs(world, tmp_path, pipeline) -> None:
    from model_zoo._recording import MASK_TOPIC

    out = tmp_path / "cut"
    count = {"n": 0}

    def stop_at_third(frame) -> None:
        count["n"] += 1
        if count["n"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        predict(
            PredictConfig(
                sources=(world["bag_b"],),
                weights=str(world["run"]),
                out=out,
                recording=out / "cut.bag",
                pipeline=pipeline,
                progress=False,
            ),
            on_frame=stop_at_third,
        )
    d = read_report(out)
    assert d["interrupted"]
    assert d["frames"] == 2
    files = sorted((out / "masks" / world["b"]).glob("*"))
    assert len(files) == 2
    assert all(load_mask(p).shape == (36, 64) for p in files)
    cap = cv2.VideoCapture(str(out / "overlay" / f"{world['b']}.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 2
    # the recording is closed, indexed and holds the two predicted frames' masks
    recorded = _read_recording(out / "cut.bag")
    assert len(recorded[MASK_TOPIC]) == 2
    assert len(recorded["/ouster/points"]) >= 3
    assert not list(out.rglob("*.tmp"))
    assert not list(out.rglob("*.partial"))


def _raw_recording(path: Path) -> list[tuple[str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


@pytest.mark.parametrize("every", [1, 3])
def test_pipelined_outputs_equal_the_sequential_ones(world, tmp_path, every) -> None:
    """Masks byte for byte, the recording message for message, frames in order, and no more
    frames held at once than the pipeline's queues allow (20 frames, at most 7 alive)."""
    from model_zoo._predict_pipeline import DEPTH

    runs = {}
    for pipeline in (True, False):
        out = tmp_path / ("pipelined" if pipeline else "sequential")
        stamps: list[int] = []
        report = predict(
            PredictConfig(
                sources=(world["bag_b"],),
                weights=str(world["run"]),
                out=out,
                every=every,
                recording=out / "rec.mcap",
                pipeline=pipeline,
                progress=False,
            ),
            on_frame=lambda f, stamps=stamps: stamps.append(f.timestamp_ns),
        )
        masks = {p.name: p.read_bytes() for p in sorted((out / "masks").rglob("*.png"))}
        runs[pipeline] = (report, masks, stamps, _raw_recording(out / "rec.mcap"))
    (rp, mp, sp, recp), (rs, ms, ss, recs) = runs[True], runs[False]
    assert len(mp) == rp.frames == rs.frames >= 20 // every
    assert mp == ms
    assert sp == ss == sorted(sp)
    assert recp == recs
    assert rp.settings["pipeline"]
    assert not rs.settings["pipeline"]
    assert rs.settings["peak_frames_in_flight"] == 1
    assert 1 < rp.settings["peak_frames_in_flight"] <= 2 * DEPTH + 3
    for a, b in zip(rp.sources, rs.sources, strict=True):  # all but the output paths
        assert {**a.to_dict(), "outputs": None} == {**b.to_dict(), "outputs": None}


def test_bad_input_is_one_line(world, tmp_path, capsys) -> None:
    damaged = tmp_path / "damaged.bag"
    damaged.write_bytes(world["bag_b"].read_bytes()[:5000])
    cases = [
        ([str(tmp_path / "missing.bag")], "no such file"),
        ([str(damaged)], "damaged.bag"),
        ([str(world["bag_b"]), "--weights", str(tmp_path)], "has no config.json"),
        ([str(world["bag_b"]), "--every", "0"], "--every"),
        ([str(world["bag_b"]), "--recording", str(tmp_path / "r.db3")], "--recording"),
        ([str(world["released_b"]), "--recording", str(tmp_path / "r.mcap")], "released folder"),
        (
            [str(world["root"] / "synth" / "bags"), "--recording", str(tmp_path / "r.bag")],
            "give one SRC",
        ),
    ]
    for extra, needle in cases:
        argv = ["predict", *extra]
        if "--weights" not in argv:
            argv += ["--weights", str(world["run"])]
        rc = main([*argv, "--out", str(tmp_path / "o"), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert rc == 2, err
        assert len(err.splitlines()) == 1, err
        assert needle in err, err
        assert err.startswith("tomd predict: error:")


# -- --recording -----------------------------------------------------------------------------


def _read_recording(path: Path) -> dict[str, list[tuple[int, object]]]:
    """topic → [(record time, message)] of a recording, read back with rosbags."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
    return out


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _bag_lefts(bag: Path) -> dict[int, np.ndarray]:
    """LiDAR stamp → the left image, as predict assembles the bag's frames."""
    from tomd_datasets.frames import assemble_frames
    from tomd_datasets.sources import open_source

    with open_source(bag) as src:
        return {f.timestamp_ns: f.left for f in assemble_frames(src, bag.stem)}


def _check_recording(
    got: dict, source: dict, frames: list, masks: Path, lefts: dict, left_topic: str, exact: bool
) -> None:
    from model_zoo._recording import MASK_TOPIC, MASK_TRAIL, OVERLAY_TOPIC

    assert set(got) == set(source) | {MASK_TOPIC, OVERLAY_TOPIC}
    for topic, msgs in source.items():  # every source message, in its place
        assert [t for t, _ in got[topic]] == [t for t, _ in msgs], topic
    cloud_in, cloud_out = source["/ouster/points"][3][1], got["/ouster/points"][3][1]
    assert bytes(cloud_out.data) == bytes(cloud_in.data)  # converted, not changed
    left_time = {_stamp(m): (t, m.header.frame_id) for t, m in source[left_topic]}
    assert len(got[MASK_TOPIC]) == len(got[OVERLAY_TOPIC]) == len(frames) > 3
    for f, (t, mask), (t_o, ov) in zip(frames, got[MASK_TOPIC], got[OVERLAY_TOPIC], strict=True):
        # stamped as the camera frame, written at its image's record time
        assert _stamp(mask) == _stamp(ov) == f.camera_timestamp_ns
        assert t == t_o == left_time[f.camera_timestamp_ns][0]
        assert mask.header.frame_id == left_time[f.camera_timestamp_ns][1]
        assert mask.encoding == "mono8"
        px = np.asarray(mask.data).reshape(mask.height, mask.width)
        png = load_mask(masks / f"{f.timestamp_ns}.png")
        assert np.array_equal(px, np.where(png, MASK_TRAIL, 0))
        drawn = cv2.imdecode(np.asarray(ov.data), cv2.IMREAD_COLOR)[:, :, ::-1]
        expected = overlay_image(lefts[f.timestamp_ns], png.astype(np.uint8))
        err = np.abs(drawn.astype(int) - expected.astype(int))
        assert err.max() == 0 if exact else err.mean() < 6, err.mean()  # jpeg q90 on 64x36
    assert any(load_mask(masks / f"{f.timestamp_ns}.png").any() for f in frames)


def test_recording_mcap_from_a_ros1_bag(world, torch_run, tmp_path) -> None:
    """ROS1 in, MCAP out: every message converted to CDR, masks and jpeg overlays added."""
    rec = tmp_path / "pred.mcap"
    rc = main(
        [
            "predict",
            str(world["bag_b"]),
            "--weights",
            str(world["run"]),
            "--out",
            str(tmp_path / "out"),
            "--recording",
            str(rec),
            "--quiet",
            "--no-overlay",
        ]
    )
    assert rc == 0
    assert rec.is_file()
    assert not (tmp_path / "pred.mcap.partial").exists()
    assert rec.read_bytes()[:8] == b"\x89MCAP0\r\n"
    got, source = _read_recording(rec), _read_recording(world["bag_b"])
    _check_recording(
        got,
        source,
        torch_run["frames"],
        tmp_path / "out" / "masks" / world["b"],
        _bag_lefts(world["bag_b"]),
        "/zedx/zed_node/left/image_rect_color",
        exact=False,
    )
    d = read_report(tmp_path / "out")
    assert d["sources"][0]["recording"] == {
        "copied": sum(len(v) for v in source.values()),
        "masks": len(torch_run["frames"]),
    }


def test_recording_bag_from_an_mcap_every_other_frame(world, torch_run, tmp_path) -> None:
    """MCAP in, ROS1 out (CDR → ROS1), png overlays (exact), masks for every other frame."""
    from bagkit import ros2_copy

    mcap = ros2_copy(world["bag_b"], tmp_path / world["b"], "mcap")
    rec = tmp_path / "pred.bag"
    predict(
        PredictConfig(
            sources=(mcap,),
            weights=str(world["run"]),
            out=tmp_path / "out",
            calibration=world["root"] / "synth" / "calibration.txt",
            every=2,
            recording=rec,
            recording_overlay="png",
            overlay=False,
            progress=False,
        )
    )
    got, source = _read_recording(rec), _read_recording(mcap)
    _check_recording(
        got,
        source,
        torch_run["frames"][::2],
        tmp_path / "out" / "masks" / world["b"],
        _bag_lefts(world["bag_b"]),
        "/zedx/zed_node/left/image_rect_color",
        exact=True,
    )
