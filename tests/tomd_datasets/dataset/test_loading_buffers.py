"""The Decoder's reused output arrays: handed out again only once nothing holds them."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import torch

from tomd_datasets.dataset import Decoder, collate
from tomd_datasets.dataset._buffers import BatchBuffers

SHAPES = {"a": ((4, 3, 5), np.float32), "m": ((4, 5), np.int64)}


def test_arrays_come_back_only_once_released():
    pool = BatchBuffers()
    first = pool.take(SHAPES)
    assert {k: (v.shape, v.dtype) for k, v in first.items()} == {
        "a": ((4, 3, 5), np.float32),
        "m": ((4, 5), np.int64),
    }
    ptr = first["a"].ctypes.data
    held = torch.from_numpy(first["a"])[2]  # a view of a tensor of it: still in use
    del first
    second = pool.take(SHAPES)
    assert second["a"].ctypes.data != ptr
    del held
    third = pool.take(SHAPES)  # the first set again (the second is still held)
    assert third["a"].ctypes.data == ptr
    assert not np.shares_memory(third["m"], second["m"])


def test_a_set_in_use_by_any_of_its_arrays_is_not_handed_out():
    pool = BatchBuffers()
    first = pool.take(SHAPES)
    ptr = first["a"].ctypes.data
    mask = first["m"][1:]  # only the mask kept (a numpy view)
    del first
    assert pool.take(SHAPES)["a"].ctypes.data != ptr
    del mask
    assert pool.take(SHAPES)["a"].ctypes.data == ptr


def test_a_smaller_batch_gets_the_first_rows_of_a_free_set():
    pool = BatchBuffers()
    whole = pool.take(SHAPES)
    ptr = whole["a"].ctypes.data
    del whole
    part = pool.take({"a": ((2, 3, 5), np.float32), "m": ((2, 5), np.int64)})
    assert part["a"].shape == (2, 3, 5)
    assert part["m"].shape == (2, 5)
    assert part["a"].ctypes.data == ptr
    assert part["a"].flags.c_contiguous
    del part
    # another dtype or trailing shape is never served from it
    other = pool.take({"a": ((4, 3, 5), np.float64), "m": ((4, 5), np.int64)})
    assert other["a"].dtype == np.float64
    assert other["a"].ctypes.data != ptr


def test_at_most_keep_sets_are_kept():
    pool = BatchBuffers(keep=2)
    held = [pool.take(SHAPES) for _ in range(3)]
    assert len(pool._sets) == 2
    ptrs = [h["a"].ctypes.data for h in held]
    del held
    again = [pool.take(SHAPES)["a"].ctypes.data for _ in range(2)]  # each released at once
    assert again == [ptrs[1], ptrs[2]]  # the oldest was dropped; the released ones come back


def test_copies_start_empty():
    pool = BatchBuffers(keep=3)
    kept = pool.take(SHAPES)
    for clone in (pickle.loads(pickle.dumps(pool)), copy.deepcopy(pool)):
        assert clone.keep == 3
        assert clone._sets == []
        assert clone.take(SHAPES)["a"].ctypes.data != kept["a"].ctypes.data


def _raw_rows(repo, n):
    import datasets

    ds = datasets.load_dataset(str(repo), "annotated", split="train")
    for col in ("left", "right", "sparse_depth", "dense_depth", "mask"):
        ds = ds.cast_column(col, datasets.Image(decode=False))
    return ds[:n]


def test_decoding_never_overwrites_a_batch_still_held(converted):
    rows = _raw_rows(converted, 8)
    first = {k: v[:4] for k, v in rows.items()}
    second = {k: v[4:] for k, v in rows.items()}
    decoder = Decoder((32, 18))
    fresh = Decoder((32, 18))  # decodes each batch into new arrays: the values to keep
    want_a, want_b = fresh(first), Decoder((32, 18))(second)
    a = decoder(first)
    b = decoder(second)  # a is held: b goes into other arrays
    c = decoder(second)  # both held: a third set
    for key in ("rgb", "rgd_s", "rgd_d", "sparse_depth", "dense_depth", "mask", "intrinsics"):
        assert torch.equal(a[key], want_a[key]), key
        assert torch.equal(b[key], want_b[key]), key
        assert torch.equal(c[key], want_b[key]), key
        assert not np.shares_memory(a[key].numpy(), b[key].numpy())
    ptr = c["rgd_d"].data_ptr()
    del c
    d = decoder(first)  # the released set (of the two kept), overwritten with other frames
    assert d["rgd_d"].data_ptr() == ptr
    for key in ("rgb", "rgd_s", "rgd_d", "sparse_depth", "dense_depth", "mask"):
        assert torch.equal(d[key], want_a[key]), key
        assert torch.equal(a[key], want_a[key]), key
        assert torch.equal(b[key], want_b[key]), key


def test_a_dataloader_batch_kept_by_collate_keeps_its_values(converted):
    from tomd_datasets.dataset import load

    ds = load(converted, "annotated", split="validation", size=(32, 18))
    want = [ds[i] for i in range(len(ds))]
    loader = torch.utils.data.DataLoader(ds, batch_size=2, collate_fn=collate)
    batches = list(loader)  # every batch held at once: none may share arrays
    for i, w in enumerate(want):
        got = batches[i // 2]
        for key in ("rgb", "rgd_d", "mask"):
            assert torch.equal(got[key][i % 2], w[key]), (key, i)
