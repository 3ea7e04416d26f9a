"""Shared inputs: one tiny synthetic TOMD (bags + released layout) and its conversion.

Sizes follow the issue's "tiny" settings: 3 sequences x 3 s at 10 Hz (90 LiDAR
frames, every one annotated), 64x36 images, a 16x128 LiDAR. The synthetic
lighting gives one illumination level per sequence (high, medium, low).
"""

from __future__ import annotations

from pathlib import Path

import pytest


def tiny_config(**over: object):
    from dataclasses import replace

    from tomd_datasets.synth.world import SynthConfig

    cfg = SynthConfig(
        sequences=3, duration_s=3.0, image_size=(64, 36), lidar_beams=16, lidar_columns=128
    )
    return replace(cfg, **over)


def write_tiny(out: Path, **over: object) -> Path:
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    write_synth(out, tiny_config(**over), SynthOptions(jobs=1), progress=False)
    return out


@pytest.fixture(scope="session")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny(tmp_path_factory.mktemp("synth") / "mini")


@pytest.fixture(scope="session")
def converted(synth_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bags converted with default settings (all three configs)."""
    from tomd_datasets.dataset import ConvertOptions, convert

    out = tmp_path_factory.mktemp("repo") / "tomd"
    convert([synth_dir / "bags"], out, ConvertOptions(progress=False))
    return out


@pytest.fixture(scope="session")
def make_tiny():
    """``make_tiny(out, **SynthConfig overrides)`` writes a tiny synthetic set."""
    return write_tiny
