from __future__ import annotations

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
