"""PNG encoder settings per column: size and time of OpenCV's strategy / filter / level.

On full-size synthetic frames of a ``tomd synth`` set (one frame per sequence;
the synthetic lighting gives high, medium and noisy low light), encodes each
kind of column the converter writes raw:

- ``colour``: the left image (H×W×3 uint8; bag ``Image`` messages are re-encoded),
- ``depth``: D_s and D_d as uint16 PNG of metres × 256,
- ``mask``: the 0/1 traversability mask (uint8),

with every ``IMWRITE_PNG_STRATEGY_*`` at zlib levels 1, 3 and 6, plus the
``IMWRITE_PNG_FILTER`` choices at level 1, checks that each decodes back to the
same pixels (lossless), and prints bytes and median milliseconds per setting.
``builder.PNG_SETTINGS`` holds the choice.

    python benchmarks/bench_png.py [--synth DIR] [--repeats 3]

Without ``--synth`` a set of 3 sequences x 1 frame at 1920x1080 is rendered first
(about a minute per frame on a shared 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import median_ms

STRATEGIES = {
    "default": cv2.IMWRITE_PNG_STRATEGY_DEFAULT,
    "filtered": cv2.IMWRITE_PNG_STRATEGY_FILTERED,
    "huffman": cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
    "rle": cv2.IMWRITE_PNG_STRATEGY_RLE,
    "fixed": cv2.IMWRITE_PNG_STRATEGY_FIXED,
}
FILTERS = {
    name: getattr(cv2, f"IMWRITE_PNG_FILTER_{name.upper()}")
    for name in ("none", "sub", "up", "avg", "paeth")
    if hasattr(cv2, f"IMWRITE_PNG_FILTER_{name.upper()}")
}


def _frames(root: Path) -> dict[str, list[np.ndarray]]:
    from tomd_datasets.geometry.completion import fill_in_fast
    from tomd_datasets.geometry.projection import project_to_depth
    from tomd_datasets.labels import load_mask
    from tomd_datasets.rig import load_calibration

    calib = load_calibration(root / "calibration.txt")
    out: dict[str, list[np.ndarray]] = {"colour": [], "depth": [], "mask": []}
    for seq in sorted((root / "TOMD").iterdir()):
        left = sorted((seq / "Images" / "left").glob("*.png"))[0]
        cloud = sorted((seq / "Pointclouds").glob("*.npy"))[0]
        out["colour"].append(cv2.imread(str(left), cv2.IMREAD_COLOR))
        sparse = project_to_depth(np.load(cloud)[:, :3], calib)
        for d in (sparse, fill_in_fast(sparse, max_depth=100.0)):
            out["depth"].append(np.clip(np.rint(d * 256.0), 0, 65535).astype(np.uint16))
        masks = sorted((root / "annotations" / seq.name).glob("*.png"))
        if masks:
            out["mask"].append(load_mask(masks[0]).astype(np.uint8))
    return out


def _measure(imgs: list[np.ndarray], params: list[int], repeats: int) -> tuple[int, float]:
    size = 0
    ms = 0.0
    for img in imgs:
        ok, buf = cv2.imencode(".png", img, params)
        assert ok
        back = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        assert np.array_equal(back, img), "not lossless"
        size += len(buf)
        ms += median_ms(lambda img=img: cv2.imencode(".png", img, params), repeats, warmup=0)
    return size // len(imgs), ms / len(imgs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--synth", type=Path, help="a full-size tomd synth output folder")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    root = args.synth
    tmp = None
    if root is None:
        from tomd_datasets.synth.world import SynthConfig
        from tomd_datasets.synth.writers import SynthOptions, write_synth

        tmp = tempfile.TemporaryDirectory(prefix="bench-png-")
        root = Path(tmp.name) / "synth"
        cfg = SynthConfig(
            sequences=3,
            duration_s=0.1,
            image_size=(1920, 1080),
            lidar_beams=128,
            lidar_columns=2048,
        )
        write_synth(root, cfg, SynthOptions(formats=("released",), jobs=1), progress=False)
    frames = _frames(root)
    results = []
    for kind, imgs in frames.items():
        if not imgs:
            continue
        print(f"\n{kind}: {len(imgs)} images of {imgs[0].shape} {imgs[0].dtype}")
        print(f"{'setting':28s} {'bytes':>10s} {'ms':>8s}")
        for level in (1, 3, 6):
            for name, strat in STRATEGIES.items():
                params = [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_STRATEGY, strat]
                size, ms = _measure(imgs, params, args.repeats)
                label = f"level {level} {name}"
                print(f"{label:28s} {size:10d} {ms:8.1f}")
                results.append({"column": kind, "setting": label, "bytes": size, "ms": ms})
        for name, flt in FILTERS.items():
            params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, flt]
            size, ms = _measure(imgs, params, args.repeats)
            label = f"level 1 filter {name}"
            print(f"{label:28s} {size:10d} {ms:8.1f}")
            results.append({"column": kind, "setting": label, "bytes": size, "ms": ms})
    print(json.dumps(results))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
