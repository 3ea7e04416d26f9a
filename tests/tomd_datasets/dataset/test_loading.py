from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from tomd_datasets.dataset import Decoder, load
from tomd_datasets.errors import ConfigError
from tomd_datasets.rig import scale_intrinsics


def test_training_tensors(converted):
    full = load(converted, "annotated", split="validation")
    small = load(converted, "annotated", split="validation", size=(32, 18))
    a, b = full[0], small[0]
    assert a["rgb"].shape == (3, 36, 64)
    assert a["rgb"].dtype == torch.uint8
    for key, c in (("sparse_depth", 1), ("dense_depth", 1), ("rgd_s", 3), ("rgd_d", 3)):
        assert b[key].shape == (c, 18, 32)
        assert b[key].dtype == torch.float32
    assert b["mask"].shape == (18, 32)
    assert set(b["mask"].unique().tolist()) <= {0, 1}
    # nearest: every resized depth / mask value exists in the full-size map
    assert set(b["sparse_depth"].unique().tolist()) <= set(a["sparse_depth"].unique().tolist())
    assert torch.allclose(b["rgd_d"][2:], b["dense_depth"])
    r, g = b["rgd_s"][0], b["rgd_s"][1]
    rgb = b["rgb"].double()
    s = rgb.sum(0)
    assert torch.allclose(r.double(), torch.where(s > 0, rgb[0] / s, 0.0), atol=1e-6)
    assert torch.all((g >= 0) & (g <= 1))
    want = scale_intrinsics(a["intrinsics"].double().numpy(), (64, 36), (32, 18))
    assert np.allclose(b["intrinsics"].numpy(), want, atol=1e-5)
    assert int(b["illumination"]) in (0, 1, 2)
    assert float(b["lux"]) > 0


def test_dataloader_batches_model_inputs(converted):
    ds = load(
        converted,
        "annotated",
        split="train",
        size=(32, 18),
        modalities=("rgb", "rgd_d", "intrinsics"),
    )
    loader = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=0)
    batch = next(iter(loader))
    assert batch["rgb"].shape == (8, 3, 18, 32)
    assert batch["intrinsics"].shape == (8, 3, 3)
    assert "sparse_depth" not in batch
    assert batch["mask"].shape == (8, 18, 32)
    try:
        from model_zoo._inputs import INPUTS
    except ImportError:  # pragma: no cover - the model zoo is optional
        return
    assert {"rgb", "rgd_d", "intrinsics"} <= set(INPUTS)


def test_streaming_decoding(converted):
    it = load(converted, "annotated", split="test", streaming=True, size=(32, 18))
    rows = list(it)
    assert len(rows) == 9
    assert rows[0]["dense_depth"].shape == (1, 18, 32)


def test_sequences_unlabelled_mask_is_ignored(make_tiny, tmp_path):
    """Every 3rd frame annotated: the others' masks are all IGNORE_INDEX, never 0 or 1."""
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.dataset.loading import IGNORE_INDEX

    src = make_tiny(tmp_path / "s", sequences=1, duration_s=1.0, annotate_every=3)
    repo = tmp_path / "tomd"
    convert([src / "bags"], repo, ConvertOptions(configs=("sequences",), progress=False))
    name = "TOMD_06_14_24_part1"  # the synthetic set's first sequence
    ds = load(repo, "sequences", split=name)
    masks = [ds[i]["mask"] for i in range(len(ds))]
    assert len(masks) == 10
    assert all(m.dtype == torch.int64 and m.shape == (36, 64) for m in masks)
    unlabelled = [i for i, m in enumerate(masks) if bool((m == IGNORE_INDEX).all())]
    labelled = [i for i, m in enumerate(masks) if set(m.unique().tolist()) <= {0, 1}]
    assert len(labelled) == 4  # frames 0, 3, 6, 9
    assert sorted(labelled + unlabelled) == list(range(10))  # nothing in between
    assert all(set(masks[i].unique().tolist()) == {0, 1} for i in labelled)


def test_decoder_rejects_bad_settings():
    with pytest.raises(ConfigError, match="unknown modalities"):
        Decoder(modalities=("rgb", "normals"))
    with pytest.raises(ConfigError, match="positive"):
        Decoder(size=(0, 10))
    with pytest.raises(ConfigError, match="mask_dtype"):
        Decoder(mask_dtype="uint8")


# -- the fast decoder's values, against the plain reference ---------------------------------


def _reference(row, size):
    """What a Decoder must give, from the public helpers (decode, cv2.resize, rgd_stack)."""
    import cv2

    from tomd_datasets.dataset.loading import decode_image
    from tomd_datasets.geometry.chroma import rgd_stack

    bgr = cv2.imdecode(np.frombuffer(row["left"]["bytes"], np.uint8), cv2.IMREAD_COLOR)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    assert np.array_equal(rgb, decode_image(row["left"]))
    h0, w0 = rgb.shape[:2]
    w, h = size or (w0, h0)
    if (w, h) != (w0, h0):
        # the module's rule: area averaging when both sides shrink, else bilinear
        interp = cv2.INTER_AREA if w < w0 and h < h0 else cv2.INTER_LINEAR
        rgb = cv2.resize(rgb, (w, h), interpolation=interp)
    out = {"rgb": rgb.transpose(2, 0, 1)}
    for col, stack in (("sparse_depth", "rgd_s"), ("dense_depth", "rgd_d")):
        raw = cv2.imdecode(np.frombuffer(row[col]["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
        d = cv2.resize((raw.astype(np.float64) / 256.0), (w, h), interpolation=cv2.INTER_NEAREST)
        out[col] = d[None].astype(np.float32)
        out[stack] = rgd_stack(rgb, d.astype(np.float32)).transpose(2, 0, 1)
    m = cv2.imdecode(np.frombuffer(row["mask"]["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
    out["mask"] = cv2.resize((m > 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    return out


def _raw_split(repo, split):
    import datasets

    ds = datasets.load_dataset(str(repo), "annotated", split=split)
    for col in ("left", "right", "sparse_depth", "dense_depth", "mask"):
        ds = ds.cast_column(col, datasets.Image(decode=False))
    return ds


@pytest.mark.parametrize("size", [None, (32, 18), (40, 30), (96, 54)])
def test_decoder_equals_the_reference(converted, size):
    # (40, 30) shrinks one side only and (96, 54) enlarges: colour is bilinear there
    raw = _raw_split(converted, "validation")
    decoder = Decoder(size)
    for i in range(3):
        row = raw[i]
        got = decoder.decode_example(row)
        for key, value in _reference(row, size).items():
            t = got[key].numpy()
            assert t.dtype == (np.int64 if key == "mask" else value.dtype), key
            assert np.array_equal(t, value), (key, i, size)


def test_decode_image_rgb_equals_bgr_then_swap_for_jpeg():
    import cv2

    from tomd_datasets.dataset.loading import decode_image

    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (37, 53, 3), dtype=np.uint8), (5, 5), 2)
    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    bgr = cv2.imdecode(jpg, cv2.IMREAD_COLOR)
    assert np.array_equal(decode_image(jpg.tobytes()), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


# -- the resized copy --------------------------------------------------------------------------


def test_resized_copy_gives_the_on_the_fly_tensors(converted, tmp_path):
    import cv2

    from tomd_datasets.dataset import resized_copy
    from tomd_datasets.dataset.loading import decode_depth, decode_image

    size = (32, 18)
    cache = {"cache_dir": str(tmp_path / "hf")}
    fly = load(converted, "annotated", split="validation", size=size, **cache)
    copied = load(
        converted, "annotated", split="validation", size=size, cache_resized=True, **cache
    )
    assert len(fly) == len(copied) == 9
    for i in range(len(fly)):
        a, b = fly[i], copied[i]
        assert a.keys() == b.keys()
        for key in a:
            if isinstance(a[key], torch.Tensor):
                assert a[key].dtype == b[key].dtype
                assert torch.equal(a[key], b[key]) or (key == "lux" and a[key].isnan()), (key, i)
            else:
                assert a[key] == b[key]
    # what is stored: the images at 32x18, colour area-averaged, depth and mask nearest
    raw = _raw_split(converted, "validation")
    small = resized_copy(raw, size)
    assert "right" not in small.features
    row, full = small[4], raw[4]
    rgb = cv2.resize(decode_image(full["left"]), size, interpolation=cv2.INTER_AREA)
    assert np.array_equal(decode_image(row["left"]), rgb)
    d = cv2.resize(decode_depth(full["dense_depth"]), size, interpolation=cv2.INTER_NEAREST)
    assert np.array_equal(decode_depth(row["dense_depth"]), d)
    assert json.loads(row["calibration"])["image_size"] == [32, 18]
    assert row["timestamp_ns"] == full["timestamp_ns"]
    assert row["lux"] == full["lux"]


def test_resized_copy_is_made_once_and_cached(converted, tmp_path):
    from tomd_datasets.dataset import resized_copy

    raw = _raw_split(converted, "test").select(range(4))
    first = resized_copy(raw, (32, 18))
    files = [f["filename"] for f in first.cache_files]
    assert len(files) == 1
    made = Path(files[0]).stat().st_mtime_ns
    again = resized_copy(raw, (32, 18))
    assert [f["filename"] for f in again.cache_files] == files  # the same fingerprint
    assert Path(files[0]).stat().st_mtime_ns == made  # read back, not written again
    other = resized_copy(raw, (16, 9))
    assert [f["filename"] for f in other.cache_files] != files
    assert resized_copy(raw, (64, 36)) is not None  # the stored size: no copy at all
    assert resized_copy(raw, (64, 36)).cache_files == raw.cache_files


def test_resize_rows_keeps_unlabelled_frames_unlabelled(converted):
    from tomd_datasets.dataset import resize_rows

    row = _raw_split(converted, "test")[0]
    batch = {k: [v, v] for k, v in row.items()}
    batch["mask"] = [None, row["mask"]]
    out = resize_rows(batch, (16, 9))
    assert out["mask"][0] is None
    assert out["mask"][1] is not None


def test_resized_copy_errors(converted):
    from tomd_datasets.dataset import resized_copy

    with pytest.raises(ConfigError, match="needs a size"):
        load(converted, "annotated", split="test", cache_resized=True)
    with pytest.raises(ConfigError, match="map-style"):
        load(converted, "annotated", split="test", size=(8, 8), cache_resized=True, streaming=True)
    with pytest.raises(ConfigError, match="positive"):
        resized_copy(_raw_split(converted, "test"), (0, 9))


def test_broken_stored_image_names_the_frame(converted):
    from tomd_datasets.dataset import resize_rows
    from tomd_datasets.errors import DatasetError

    row = _raw_split(converted, "test")[0]
    batch = {k: [v] for k, v in row.items()}
    batch["dense_depth"] = [{"bytes": b"\x89PNG\r\n\x1a\n broken", "path": None}]
    with pytest.raises(
        DatasetError, match=rf"{row['timestamp_ns']} dense_depth: .*does not decode"
    ):
        resize_rows(batch, (16, 9))


def test_collate_equals_default_collate_without_copying_a_decoded_batch(converted):
    from torch.utils.data import default_collate

    from tomd_datasets.dataset import collate

    ds = load(converted, "annotated", split="validation", size=(32, 18))
    apart = [ds[i] for i in range(3)]  # three decoder calls: stacked, as default_collate does
    batch = ds.__getitems__([2, 0, 1])  # one decoder call, as a DataLoader asks for a batch
    for samples in (apart, batch):
        fast, plain = collate(samples), default_collate(samples)
        assert fast.keys() == plain.keys()
        for key, want in plain.items():
            if isinstance(want, torch.Tensor):
                assert fast[key].dtype == want.dtype
                assert torch.equal(fast[key], want), key
            else:
                assert fast[key] == want, key
        assert fast["rgd_d"].shape == (3, 3, 18, 32)
    assert torch.equal(collate(batch)["rgb"][1], apart[0]["rgb"])
    # the decoded batch is handed on as it is: no second copy
    assert collate(batch)["rgd_d"].data_ptr() == batch[0]["rgd_d"].data_ptr()
    assert collate(apart)["rgd_d"].data_ptr() != apart[0]["rgd_d"].data_ptr()
    # in a worker it stacks into shared memory, as default_collate does
    loader = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=1, collate_fn=collate)
    got = next(iter(loader))
    assert torch.equal(got["rgd_d"], collate(apart)["rgd_d"])
    assert got["sequence"] == [a["sequence"] for a in apart]


def test_batch_decoding_equals_row_decoding(converted):
    raw = _raw_split(converted, "validation")
    decoder = Decoder((32, 18))
    rows = [raw[i] for i in range(4)]
    whole = decoder({k: [r[k] for r in rows] for k in rows[0]})
    assert whole["dense_depth"].shape == (4, 1, 18, 32)
    for i, row in enumerate(rows):
        one = decoder.decode_example(row)
        for key, value in one.items():
            if isinstance(value, torch.Tensor):
                assert torch.equal(whole[key][i], value), key
            else:
                assert whole[key][i] == value, key


@pytest.mark.parametrize("size", [None, (32, 18)])
def test_int8_mask_holds_the_int64_values(converted, size):
    from tomd_datasets.dataset.loading import IGNORE_INDEX

    batch = _raw_split(converted, "validation")[:3]
    batch["mask"][1] = None  # an unlabelled frame: IGNORE_INDEX (-100) fits int8
    wide, narrow = Decoder(size), Decoder(size, mask_dtype="int8")
    a, b = wide(batch)["mask"], narrow(batch)["mask"]
    assert a.dtype == torch.int64
    assert b.dtype == torch.int8
    assert torch.equal(b.long(), a)
    assert bool((a[1] == IGNORE_INDEX).all())
    assert set(a[0].unique().tolist()) == {0, 1}
    ds = load(converted, "annotated", split="validation", mask_dtype="int8", modalities=("rgb",))
    assert ds[0]["mask"].dtype == torch.int8


@pytest.mark.parametrize("mods", [("rgd_d",), ("rgd_s", "dense_depth"), ("rgb", "rgd_s")])
def test_subsets_of_modalities_give_the_full_decoders_values(converted, mods):
    # without the rgb tensor the chromaticity comes from the image split anew
    batch = _raw_split(converted, "validation")[:3]
    every = Decoder((32, 18))(batch)
    some = Decoder((32, 18), mods)(batch)
    assert set(some) - {"illumination", "lux", "sequence", "frame_index", "timestamp_ns"} == {
        *mods,
        "mask",
    }
    for key in (*mods, "mask"):
        assert torch.equal(some[key], every[key]), key
    stack = next(m for m in mods if m.startswith("rgd"))
    assert float(some[stack][:, 2].max()) > 0.5  # depth in metres after the chromaticity
    assert float(some[stack][:, :2].max()) <= 1.0


def test_depth_planes_are_the_stored_units_over_256_for_every_value():
    from tomd_datasets.dataset._decoder import _metres_into
    from tomd_datasets.dataset.loading import depth_from_png_units

    raw = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    want = (raw.astype(np.float64) / 256.0).astype(np.float32)
    assert np.array_equal(depth_from_png_units(raw), want)
    out = np.full((256, 256), np.nan, np.float32)
    _metres_into(raw, out)
    assert np.array_equal(out, want)  # bit for bit: 65535 -> 255.99609375
    assert out[255, 255] == np.float32(255.99609375)
    wide = np.full((256, 512), -1.0, np.float32)
    _metres_into(raw, wide[:, ::2])  # a strided view: written in place all the same
    assert np.array_equal(wide[:, ::2], want)
    assert (wide[:, 1::2] == -1.0).all()
