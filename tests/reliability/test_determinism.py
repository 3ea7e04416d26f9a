"""Determinism: the same inputs give the same rows, in the same order, in the same bytes.

A tiny synthetic TOMD is converted three times: ``--num-proc 1``, ``--num-proc 2``
and ``--num-proc 1`` again into a fresh folder. Every Parquet file, the card and
``tomd_info.json`` must be byte-identical across the three, and the rows
(sequence, timestamp) in every file in the same order.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def _hashes(repo: Path) -> dict[str, str]:
    files = [*sorted((repo / "data").rglob("*.parquet")), repo / "README.md"]
    files.append(repo / "tomd_info.json")
    return {
        p.relative_to(repo).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() for p in files
    }


def _rows(repo: Path) -> dict[str, list[tuple[str, int]]]:
    import pyarrow.parquet as pq

    out = {}
    for p in sorted((repo / "data").rglob("*.parquet")):
        t = pq.read_table(p, columns=["sequence", "timestamp_ns"])
        out[p.relative_to(repo).as_posix()] = list(
            zip(t["sequence"].to_pylist(), t["timestamp_ns"].to_pylist(), strict=True)
        )
    return out


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from dataclasses import replace

    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    out = tmp_path_factory.mktemp("det") / "mini"
    cfg = replace(
        SynthConfig(),
        sequences=3,
        duration_s=3.0,
        image_size=(64, 36),
        lidar_beams=16,
        lidar_columns=128,
    )
    write_synth(out, cfg, SynthOptions(jobs=1), progress=False)
    return out


def test_num_proc_and_reruns_identical(synth: Path, tmp_path: Path) -> None:
    from tomd_datasets.dataset import ConvertOptions, convert

    repos = []
    for k, num_proc in enumerate((1, 2, 1)):
        out = tmp_path / f"run{k}"
        convert(
            [synth / "bags"], out, ConvertOptions(num_proc=num_proc, window_s=1.0, progress=False)
        )
        repos.append(out)
    first = _hashes(repos[0])
    assert len(first) > 10
    assert _hashes(repos[1]) == first  # --num-proc 2
    assert _hashes(repos[2]) == first  # a second run
    rows = _rows(repos[0])
    assert rows == _rows(repos[1]) == _rows(repos[2])
    for name, seq in rows.items():  # within a file: sorted by (sequence, time)
        assert seq == sorted(seq), name
