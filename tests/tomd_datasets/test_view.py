"""``tomd view``: .rrd files written from a bag and from a converted repository, read back
with Rerun's own reader; the pixel conventions; the web viewer on loopback; one-line errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tomd_datasets import view as v
from tomd_datasets.rig import default_calibration

rr = pytest.importorskip("rerun")

#: every per-frame entity a labelled synthetic frame has (the world records every stream)
PER_FRAME = {
    v.LIDAR,
    v.LEFT,
    v.SPARSE_DEPTH,
    v.DENSE_DEPTH,
    v.MASK,
    v.LUX,
    v.ILLUMINATION,
    v.GNSS_POSITION,
    v.IMU_ANGULAR,
    v.IMU_LINEAR,
}
STATIC = {v.RIG, v.GNSS, v.CAMERA, v.IMAGE, v.GNSS_TRACK}


def read_rrd(path: Path) -> dict[str, dict]:
    """Entity path → {"static": [record batches], "rows": [record batches]} via rerun.chunk."""
    out: dict[str, dict] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        entry = out.setdefault(chunk.entity_path.lstrip("/"), {"static": [], "rows": []})
        entry["static" if chunk.is_static else "rows"].append(chunk.to_record_batch())
    out.pop("__properties", None)
    return out


def column(entry: dict, name: str) -> list:
    """A column of an entity's time-indexed rows, in timeline order."""
    import pyarrow as pa

    table = pa.Table.from_batches(entry["rows"]).sort_by(v.TIMELINE)
    return table.column(name).to_pylist()


def stamps(entry: dict) -> list[int]:
    import pyarrow as pa

    table = pa.Table.from_batches(entry["rows"])
    return sorted(table.column(v.TIMELINE).cast(pa.int64()).to_pylist())


def image(entry: dict, archetype: str, i: int) -> np.ndarray:
    """The i-th image (timeline order) of an Image-like entity, as an (H, W) uint8 array."""
    buf = column(entry, f"{archetype}:buffer")[i][0]
    fmt = column(entry, f"{archetype}:format")[i][0]
    return np.asarray(buf, np.uint8).reshape(fmt["height"], fmt["width"])


# -- no Rerun needed: the conventions -------------------------------------------------------


def test_viewer_projects_each_point_onto_its_d_s_pixel():
    """Rerun's pinhole (top-left pixel centre at 0.5) with viewer_intrinsics puts every
    point in the pixel where project_to_depth (one-based K, the paper's − (1, 1)) puts it."""
    from tomd_datasets.geometry.projection import project_to_depth

    calib = default_calibration()
    rng = np.random.default_rng(0)
    cam = np.stack([rng.uniform(-8, 8, 4000), rng.uniform(-3, 3, 4000), rng.uniform(2, 40, 4000)])
    lidar = (calib.R.T @ (cam - calib.t[:, None])).T  # camera points back in the LiDAR frame
    depth = project_to_depth(lidar.astype(np.float32), calib)
    k = v.viewer_intrinsics(calib)
    uv = (k @ cam)[:2] / cam[2]
    u, w = np.floor(uv[0]).astype(int), np.floor(uv[1]).astype(int)
    w_img, h_img = calib.image_size
    inside = (u >= 0) & (u < w_img) & (w >= 0) & (w < h_img)
    assert inside.sum() > 1000
    assert (depth[w[inside], u[inside]] > 0).all()  # each lands on a filled D_s pixel
    assert np.count_nonzero(depth) <= inside.sum()


def test_backproject_inverts_the_projection():
    from tomd_datasets.dataset.loading import depth_to_png_units
    from tomd_datasets.geometry.projection import project_to_depth

    calib = default_calibration()
    rng = np.random.default_rng(1)
    cam = np.stack([rng.uniform(-8, 8, 3000), rng.uniform(-3, 3, 3000), rng.uniform(2, 40, 3000)])
    lidar = (calib.R.T @ (cam - calib.t[:, None])).T.astype(np.float32)
    units = depth_to_png_units(project_to_depth(lidar, calib))
    pts = v.backproject(units, calib)
    assert len(pts) == np.count_nonzero(units) > 1000
    again = depth_to_png_units(project_to_depth(pts, calib))
    np.testing.assert_array_equal(again, units)  # the same pixels, the same depths


def test_bad_options_are_one_line_config_errors():
    from tomd_datasets.errors import ConfigError

    with pytest.raises(ConfigError, match="--every"):
        v.ViewConfig("x", every=0).validated()
    with pytest.raises(ConfigError, match=r"must end in \.rrd"):
        v.ViewConfig("x", save=Path("out.bin")).validated()


def test_without_rerun_the_error_names_the_extra(tmp_path):
    """A Python where ``import rerun`` fails: one line naming the view extra, exit 2."""
    code = (
        "import sys; sys.modules['rerun'] = None\n"  # makes `import rerun` raise ImportError
        "from tomd_datasets.cli import main\n"
        f"sys.exit(main(['view', {str(tmp_path)!r}, '--quiet']))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "tomd-datasets[view]" in lines[0]


# -- a synthetic world, converted ---------------------------------------------------------


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """One 1 s sequence (bag and released folder, every frame annotated) at 64x36 with a
    16x128 LiDAR, converted (sequences config)."""
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    root = tmp_path_factory.mktemp("view")
    cfg = SynthConfig(
        sequences=1, duration_s=1.0, image_size=(64, 36), lidar_beams=16, lidar_columns=128
    )
    write_synth(root / "synth", cfg, SynthOptions(jobs=1), progress=False)
    bag = next((root / "synth" / "bags").glob("*.bag"))
    repo = root / "tomd"
    convert([bag], repo, ConvertOptions(configs=("sequences",), progress=False))
    seq = bag.stem
    return {"root": root, "bag": bag, "repo": repo, "seq": seq}


@pytest.fixture(scope="module")
def stored(world):
    """The converted rows, read back with ``datasets``, by timestamp."""
    import datasets

    from tomd_datasets.dataset import schema
    from tomd_datasets.dataset.loading import decode_depth, decode_mask_png

    ds = datasets.load_dataset(
        str(world["repo"]), "sequences", split=schema.split_name(world["seq"])
    )
    ds = ds.cast_column("mask", datasets.Image(decode=False))
    ds = ds.cast_column("sparse_depth", datasets.Image(decode=False))
    rows = {}
    for r in ds:
        rows[int(r["timestamp_ns"])] = {
            "lux": r["lux"],
            "illumination": r["illumination"],
            "mask": decode_mask_png(r["mask"]),
            "sparse_points": int(np.count_nonzero(decode_depth(r["sparse_depth"]))),
        }
    return rows


@pytest.fixture(scope="module")
def predictions(world, stored, tmp_path_factory):
    """Masks as ``tomd predict`` writes them (palette PNGs named by the LiDAR stamp) for every
    other frame: the ground truth inverted, so that the mask shown in their place would fail."""
    import cv2

    from tomd_datasets.labels import encode_mask_palette

    out = tmp_path_factory.mktemp("pred")
    written = {}
    for t in sorted(stored)[::2]:
        inverted = (1 - stored[t]["mask"]).astype(np.uint8)
        path = out / "masks" / world["seq"] / f"{t}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), cv2.cvtColor(encode_mask_palette(inverted), cv2.COLOR_RGB2BGR))
        written[t] = inverted
    return out, written


@pytest.fixture(scope="module")
def bag_rrd(world, tmp_path_factory):
    out = tmp_path_factory.mktemp("bag-rrd") / "bag.rrd"
    report = v.view(v.ViewConfig(world["bag"], save=out), progress=False)
    return out, report


@pytest.fixture(scope="module")
def repo_rrd(world, predictions, tmp_path_factory):
    out = tmp_path_factory.mktemp("repo-rrd") / "repo.rrd"
    cfg = v.ViewConfig(world["repo"], save=out, predictions=predictions[0])
    return out, v.view(cfg, progress=False)


@pytest.mark.slow
def test_a_bag_as_rrd_entities_counts_and_timeline(world, stored, bag_rrd):
    from tomd_datasets.frames import assemble_frames
    from tomd_datasets.sources.base import open_source

    path, report = bag_rrd
    got = read_rrd(path)
    n = len(stored)
    assert n >= 9
    assert report.frames == n
    assert set(got) == PER_FRAME | STATIC
    for entity in PER_FRAME:
        assert stamps(got[entity]) == sorted(stored), entity  # the frames' LiDAR stamps
    for entity in STATIC:
        assert got[entity]["static"], entity
        assert not got[entity]["rows"], entity
    # every sweep's returns, nothing more: counted again from the bag's own clouds
    with open_source(world["bag"]) as src:
        expect = [
            int(np.count_nonzero((f.cloud.xyz() != 0).any(axis=1)))
            for f in assemble_frames(src, world["seq"])
        ]
    points = [len(p) for p in column(got[v.LIDAR], "Points3D:positions")]
    assert points == expect
    assert min(points) > 0
    # values: lux and its bin, the mask's pixels
    ordered = [stored[t] for t in sorted(stored)]
    lux = [x[0] for x in column(got[v.LUX], "Scalars:scalars")]
    np.testing.assert_allclose(lux, [r["lux"] for r in ordered], rtol=1e-6)
    levels = [int(x[0]) for x in column(got[v.ILLUMINATION], "Scalars:scalars")]
    assert levels == [r["illumination"] for r in ordered]
    for i in (0, n - 1):
        np.testing.assert_array_equal(
            image(got[v.MASK], "SegmentationImage", i), ordered[i]["mask"]
        )
    # GNSS in metres from the first fix; the track holds every fix
    enu = [p[0] for p in column(got[v.GNSS_POSITION], "Points3D:positions")]
    assert enu[0] == [0.0, 0.0, 0.0]
    assert len(pa_static(got[v.GNSS_TRACK], "LineStrips3D:strips")) == n
    assert max(abs(c) for p in enu for c in p) < 100  # a robot at walking pace, in metres
    # the layout travels with the recording
    assert rr.chunk.RrdReader(path).blueprints()
    # the camera: K as the viewer wants it, the extrinsics as p_cam = R p + t
    pinhole = pa_static(got[v.IMAGE], "Pinhole:image_from_camera")
    calib = default_calibration().scaled(64, 36)
    np.testing.assert_allclose(
        np.asarray(pinhole).reshape(3, 3).T, v.viewer_intrinsics(calib), rtol=1e-6
    )


def pa_static(entry: dict, name: str) -> list:
    import pyarrow as pa

    return pa.Table.from_batches(entry["static"]).column(name).to_pylist()[0][0]


@pytest.mark.slow
def test_a_converted_sequence_as_rrd_with_predictions(stored, predictions, repo_rrd):
    path, report = repo_rrd
    got = read_rrd(path)
    n = len(stored)
    assert report.frames == n
    assert set(got) == PER_FRAME | STATIC | {v.PREDICTION}
    for entity in PER_FRAME:
        assert stamps(got[entity]) == sorted(stored), entity
    # no cloud is stored: the points are D_s back-projected, one per filled pixel
    points = [len(p) for p in column(got[v.LIDAR], "Points3D:positions")]
    assert points == [stored[t]["sparse_points"] for t in sorted(stored)]
    assert min(points) > 0
    # the stored left PNG passes through as an encoded image
    assert column(got[v.LEFT], "EncodedImage:media_type")[0] == ["image/png"]
    # predictions where predict wrote them, with their own pixels (not the ground truth)
    written = predictions[1]
    assert stamps(got[v.PREDICTION]) == sorted(written)
    first = image(got[v.PREDICTION], "SegmentationImage", 0)
    np.testing.assert_array_equal(first, written[min(written)])
    assert not np.array_equal(first, stored[min(written)]["mask"])
    assert report.entities[v.PREDICTION] == len(written)


def classes(entry: dict) -> dict[int, tuple[str, int]]:
    """A static AnnotationContext's classes: id → (label, RGBA as 0xRRGGBBAA)."""
    out = {}
    for c in pa_static(entry, "AnnotationContext:context"):
        info = c["class_description"]["info"]
        out[info["id"]] = (info["label"], info["color"])
    return out


@pytest.mark.slow
def test_the_camera_pane_leaves_not_trail_untinted(bag_rrd, repo_rrd):
    """The mask and prediction layers tint the trail only (light, MASK_OPACITY), the rest of
    the image untinted (class 0 fully transparent); the prediction in its own colour."""
    from tomd_datasets.labels import TRAVERSABLE_RGB

    def rgba(rgb, a=255):
        return (rgb[0] << 24) | (rgb[1] << 16) | (rgb[2] << 8) | a

    got = read_rrd(bag_rrd[0])
    assert classes(got[v.IMAGE]) == {0: ("not trail", 0), 1: ("trail", rgba(TRAVERSABLE_RGB))}
    assert v.PREDICTION not in got  # no predictions: no layer of its own
    got = read_rrd(repo_rrd[0])
    assert classes(got[v.PREDICTION]) == {0: ("not trail", 0), 1: ("trail", rgba(v.PREDICTION_RGB))}
    for entity in (v.MASK, v.PREDICTION):
        opacity = column(got[entity], "SegmentationImage:opacity")[0]
        assert opacity == [pytest.approx(v.MASK_OPACITY)]
    assert column(got[v.LIDAR], "Points3D:colors")[0] == [rgba(v.LIDAR_RGB)]  # apart from both


@pytest.mark.slow
def test_a_bag_without_lidar_on_the_camera_clock(world, tmp_path):
    """The bag copied without its PointCloud2 topic: a frame per left image, stamped with
    it, everything but the points and depth; the predictions of its camera-clock frames."""
    import cv2
    from bagkit import ros1_copy

    from tomd_datasets.labels import encode_mask_palette
    from tomd_datasets.sources import Stream, open_source

    bag = ros1_copy(world["bag"], tmp_path / "cam" / world["bag"].name, ("/ouster/points",))
    with open_source(bag) as src:
        assert Stream.LIDAR not in src.resolved
        lefts = sorted(s.timestamp_ns for s in src.samples([Stream.LEFT]))
    pred = tmp_path / "pred" / "masks" / world["seq"]
    pred.mkdir(parents=True)
    mask = np.zeros((36, 64), np.uint8)
    mask[20:, 10:50] = 1
    cv2.imwrite(str(pred / f"{lefts[1]}.png"), encode_mask_palette(mask)[:, :, ::-1])
    out = tmp_path / "cam.rrd"
    cfg = v.ViewConfig(
        bag,
        save=out,
        calibration=world["root"] / "synth" / "calibration.txt",
        annotations=world["root"] / "synth" / "annotations",
        predictions=tmp_path / "pred",
    )
    report = v.view(cfg, progress=False)
    assert report.clock == "camera"
    assert "camera's clock" in report.summary()
    assert report.frames == len(lefts) >= 9
    got = read_rrd(out)
    assert set(got) == (PER_FRAME - {v.LIDAR, v.SPARSE_DEPTH, v.DENSE_DEPTH}) | STATIC | {
        v.PREDICTION
    }
    for entity in (v.LEFT, v.LUX, v.IMU_ANGULAR, v.GNSS_POSITION):
        assert stamps(got[entity]) == lefts, entity
    assert stamps(got[v.PREDICTION]) == [lefts[1]]
    np.testing.assert_array_equal(image(got[v.PREDICTION], "SegmentationImage", 0), mask)


@pytest.mark.slow
def test_cli_view_errors_are_one_line(world, tmp_path, capsys):
    from tomd_datasets.cli import main

    assert main(["view", str(world["bag"]), "--sequence", "nope", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "nope" in err[0]
    assert world["seq"] in err[0]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["view", str(world["repo"]), "--predictions", str(empty), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "--predictions" in err[0]
    # a repository of a format this release does not read: named, one line, nothing shown
    newer = tmp_path / "newer"
    shutil.copytree(world["repo"], newer)
    info = json.loads((newer / "tomd_info.json").read_text())
    info["format_version"] = "99.0"
    (newer / "tomd_info.json").write_text(json.dumps(info))
    assert main(["view", str(newer), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "99.0" in err[0]
    assert str(newer) in err[0]


@pytest.mark.slow
def test_cli_default_writes_sequence_rrd_when_no_viewer_can_spawn(world, tmp_path, monkeypatch):
    """No display here: the default is SEQUENCE.rrd in the working folder, and torch stays
    out of a data verb."""
    code = (
        "import json, sys\n"
        "from model_zoo.cli import main\n"
        f"c = main(['view', {str(world['bag'])!r}, '--every', '3', '--quiet'])\n"
        "print(json.dumps({'code': c, 'torch': 'torch' in sys.modules}))\n"
    )
    env = {k: val for k, val in os.environ.items() if "DISPLAY" not in k}
    done = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result == {"code": 0, "torch": False}
    out = tmp_path / f"{world['seq']}.rrd"
    assert "no display" in done.stdout
    got = read_rrd(out)
    assert len(stamps(got[v.LIDAR])) == 4  # frames 0, 3, 6, 9 of 10


@pytest.mark.slow
def test_serve_answers_on_loopback_with_analytics_off(world):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = v.ViewConfig(world["bag"], serve=True, web_port=port, every=5)
    report = v.view(cfg, progress=False)
    assert report.url is not None
    url = urllib.parse.urlsplit(report.url)
    assert (url.hostname, url.port) == ("127.0.0.1", port)
    query = urllib.parse.parse_qs(url.query)
    assert query["analytics"] == ["off"]
    assert query["hide_welcome_screen"] == ["1"]
    assert urllib.parse.urlsplit(query["manifest_url"][0]).hostname == "127.0.0.1"
    relay = urllib.parse.urlsplit(query["url"][0].replace("rerun+http", "http"))
    assert relay.hostname == "127.0.0.1"
    with urllib.request.urlopen(report.url, timeout=30) as page:
        assert page.status == 200
        assert b"<html" in page.read(4096).lower()
    # the relay the page connects to is up after view() returned (it lives with the report)
    with socket.create_connection((relay.hostname, relay.port), timeout=10):
        pass
