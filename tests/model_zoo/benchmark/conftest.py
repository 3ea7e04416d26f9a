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


#: A submission name that would break the page if it were not escaped.
EVIL_NAME = "<img src=x onerror=\"alert(1)\"> & 'quoted' </td></table><script>alert(2)</script>"


def _write_predictions(repo: Path, folder: Path, corrupt) -> Path:
    """Ground-truth masks of the test split, each changed by ``corrupt(mask, i)``, as PNGs."""
    import cv2

    from tomd_datasets.dataset import load

    test = load(repo, "annotated", split="test", modalities=())
    for i in range(len(test)):
        row = test[i]
        mask = corrupt(row["mask"].numpy().astype("uint8"), i)
        path = folder / row["sequence"] / f"{row['timestamp_ns']}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), mask * 255)
    return folder


def _top_rows_flipped(mask, i):
    out = mask.copy()
    out[: 2 + 3 * i] = 1 - out[: 2 + 3 * i]  # a different amount of damage per frame
    return out


def _shifted(mask, i):
    import numpy as np

    return np.roll(mask, 4 + i, axis=1)


@pytest.fixture(scope="session")
def site_results(tiny_repo: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Three result files made by the real evaluate paths, for the leaderboard page.

    * a tiny untrained ``dmf_mixed_rgb_rgdd`` scored by ``evaluate_model`` (FPS and
      device), its weights saved with a model card that carries the result;
    * two predictions folders (ground truth with damage that differs per frame),
      scored by ``evaluate_predictions``, one under :data:`EVIL_NAME`.
    """
    import torch

    import model_zoo
    from model_zoo.benchmark import (
        evaluate_model,
        evaluate_predictions,
        write_model_card,
        write_result,
    )

    root = tmp_path_factory.mktemp("site")
    torch.manual_seed(0)
    name = "dmf_mixed_rgb_rgdd"
    model = model_zoo.create_model(name, **model_zoo.get_model_spec(name).tiny_kwargs)
    weights = root / "weights"
    model.save_pretrained(weights)
    scored = evaluate_model(
        model, tiny_repo, input_size=(32, 18), batch_size=4, weights=str(weights), progress=False
    )
    write_model_card(model, scored, weights)
    paths = [write_result(scored, root / "results" / "model.json")]
    flipped = _write_predictions(tiny_repo, root / "flipped", _top_rows_flipped)
    shifted = _write_predictions(tiny_repo, root / "shifted", _shifted)
    for folder, sub_name in ((flipped, "flipped-rows"), (shifted, EVIL_NAME)):
        r = evaluate_predictions(folder, tiny_repo, name=sub_name, progress=False)
        paths.append(write_result(r, root / "results" / f"{folder.name}.json"))
    return {
        "paths": paths,
        "weights": weights,
        "predictions": flipped,
        "root": root,
        "evil_name": EVIL_NAME,
    }
