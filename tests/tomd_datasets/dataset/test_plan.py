"""The plan: windows with their first frame index, splits from annotation keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tomd_datasets.dataset import ConvertOptions, schema
from tomd_datasets.dataset.plan import assign_random, make_plan


def test_windows_and_splits_are_planned(synth_dir: Path):
    plan = make_plan([synth_dir / "bags"], ConvertOptions(window_s=1.0, progress=False))
    # 3 sequences x 3 s at 10 Hz in 1 s windows: 9 shards of 10 sweeps
    assert [(s.sequence[-5:], s.window, s.first_index, s.frames) for s in plan.shards] == [
        (f"part{k}", w, 10 * w, 10) for k in (1, 2, 3) for w in range(3)
    ]
    assert [s.index for s in plan.shards] == list(range(9))
    # the split of every annotation key, decided up front: 8:1:1 of the 90 sorted keys
    labels = {}
    for s in plan.shards:
        labels.update(dict(s.labels))
    assert len(labels) == 90
    assert np.bincount(list(labels.values()), minlength=3).tolist() == [72, 9, 9]
    keys = sorted(labels, key=lambda p: (Path(p).parent.name, int(Path(p).stem)))
    want = assign_random(90, (8, 1, 1), 0).tolist()
    assert [labels[k] for k in keys] == want
    # the same sources give the same plan, whatever the engine or process count
    again = make_plan(
        [synth_dir / "bags"],
        ConvertOptions(window_s=1.0, num_proc=2, engine="ray", progress=False),
    )
    assert again.fingerprint == plan.fingerprint
    assert again.to_publish() == plan.to_publish()
    assert plan.by_sequence is not None
    assert sorted(plan.by_sequence.values()) == [0, 1, 2]


def test_window_is_part_of_the_identity(synth_dir: Path):
    a = make_plan([synth_dir / "bags"], ConvertOptions(window_s=1.0, progress=False))
    b = make_plan([synth_dir / "bags"], ConvertOptions(window_s=30.0, progress=False))
    assert a.fingerprint != b.fingerprint
    assert len(b.shards) == 3


@pytest.mark.parametrize("shard", [(3, 3), (-1, 2), (0, 0)])
def test_bad_shard_slice(shard):
    from tomd_datasets.errors import ConfigError

    with pytest.raises(ConfigError, match="--shard I/N needs 0 <= I < N"):
        ConvertOptions(shard=shard).validated()


def test_sequences_that_would_share_a_folder(synth_dir: Path, tmp_path: Path):
    import shutil

    from tomd_datasets.errors import ConfigError

    shutil.copy(synth_dir / "bags" / "TOMD_06_14_24_part1.bag", tmp_path / "a-b.bag")
    shutil.copy(synth_dir / "bags" / "TOMD_06_14_24_part1.bag", tmp_path / "a b.bag")
    with pytest.raises(ConfigError, match=r"'a b' and 'a-b' would share the folder data/a_b/"):
        make_plan([tmp_path], ConvertOptions(progress=False))
    assert schema.sequence_dir("a-b") == "data/a_b"
