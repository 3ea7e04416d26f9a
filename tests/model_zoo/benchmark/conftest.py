"""A tiny converted TOMD for the benchmark tests (3 sequences x 3 s, 64x36, one lux level each)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A converted repository: annotated train 72 / validation 9 / test 9 frames (64x36)."""
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    root = tmp_path_factory.mktemp("bench")
    cfg = SynthConfig(
        sequences=3, duration_s=3.0, image_size=(64, 36), lidar_beams=16, lidar_columns=128
    )
    write_synth(root / "synth", cfg, SynthOptions(jobs=1), progress=False)
    repo = root / "tomd"
    convert([root / "synth" / "bags"], repo, ConvertOptions(configs=("annotated",), progress=False))
    return repo
