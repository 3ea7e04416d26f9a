"""The dataset stage: conversion speed and scaling, bytes per frame, loading speed.

Synthesises a small set of bags (default: real sizes, 1920x1080 images and a
128x2048 LiDAR, 2 sequences x 0.6 s; ``--quick``: 320x180, 32x512, 2 x 2 s),
or takes a converted repository (``--repo``), then, in one run:

1. converts it with ``--num-proc 1`` and ``2`` (frames/s and the scaling ratio;
   not with ``--repo``);
2. reports stored bytes per frame per column (Parquet column chunks of every
   file under ``data/``: each stored frame is in exactly one file);
3. measures the depth encoding choice: uint16 PNG (what is stored) against the
   same uint16 values as an Array2D-style list column written by pyarrow with
   zstd + BYTE_STREAM_SPLIT;
4. the loader against the PNG floor, at the stored (full) size: a torch
   DataLoader over ``tomd_datasets.dataset.load`` (every modality, and the
   paper's best model's inputs RGB + rgD_d) against one over the same frames'
   PNG files in the ORFD layout (image_data / sparse_depth / dense_depth /
   gt_image) that only decodes them (``cv2.imdecode``, as tensors, no
   conversion): milliseconds per sample and the ratio, with torch's
   ``default_collate`` and with ``tomd_datasets.dataset.collate`` (no second
   copy of a decoded batch), and with ``mask_dtype="int8"``; ``--before REV``
   adds the loader of that git revision, in the same process (``--floor-only``:
   this section alone);
5. at ``--train-size``: the same DataLoader over ``load`` against the PNG
   folder decoded by the same :class:`Decoder`;
6. a training epoch at ``--train-size`` from the full-size store and from the
   resized copy (``load(..., cache_resized=True)``; the time to make it, once,
   apart): the loading part (DataLoader over the training inputs) and a whole
   epoch of ``model_zoo``'s ``train`` with the tiny ``dmf_mixed_rgb_rgdd``.

The ``datasets`` cache is a fresh folder inside the run's temporary folder.

    python benchmarks/bench_dataset.py [--quick] [--repo DIR] [--train-size 640x360]
        [--workers 2] [--before REV] [--floor-only]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any


def synth(out: Path, quick: bool) -> int:
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    cfg = SynthConfig(sequences=2)
    if quick:
        cfg = replace(cfg, duration_s=2.0, image_size=(320, 180), lidar_beams=32, lidar_columns=512)
    else:
        cfg = replace(
            cfg, duration_s=0.6, image_size=(1920, 1080), lidar_beams=128, lidar_columns=2048
        )
    write_synth(out, cfg, SynthOptions(jobs=2, formats=("bag",)), progress=False)
    return round(cfg.duration_s * cfg.lidar_hz) * cfg.sequences


def timed_convert(src: Path, out: Path, num_proc: int) -> float:
    from tomd_datasets.dataset import ConvertOptions, convert

    t0 = time.perf_counter()
    convert(
        [src],
        out,
        ConvertOptions(
            configs=("annotated", "sequences"),
            explicit_configs=True,
            num_proc=num_proc,
            empty_splits="omit",
            progress=False,
        ),
    )
    return time.perf_counter() - t0


def column_bytes(repo: Path) -> tuple[int, dict[str, float]]:
    import pyarrow.parquet as pq

    totals: dict[str, int] = {}
    rows = 0
    # format 2.0: data/<sequence>/w<window>-<group>-<part>.parquet, every frame in one file
    for f in sorted((repo / "data").glob("*/*.parquet")):
        md = pq.ParquetFile(f).metadata
        rows += md.num_rows
        for rg in range(md.num_row_groups):
            g = md.row_group(rg)
            for c in range(g.num_columns):
                col = g.column(c)
                top = col.path_in_schema.split(".")[0]
                totals[top] = totals.get(top, 0) + col.total_compressed_size
    return rows, {k: v / max(rows, 1) for k, v in totals.items()}


def depth_encodings(repo: Path) -> dict[str, float]:
    """Bytes per frame of D_s and D_d: PNG (stored) vs uint16 list + zstd + byte-stream split."""
    import datasets
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tomd_datasets.dataset.loading import decode_depth

    out: dict[str, float] = {}
    for split in datasets.get_dataset_split_names(str(repo), "sequences"):
        ds = datasets.load_dataset(str(repo), "sequences", split=split)
        for col in ("sparse_depth", "dense_depth"):
            ds = ds.cast_column(col, datasets.Image(decode=False))
        for col in ("sparse_depth", "dense_depth"):
            pngs = [r["bytes"] for r in ds[col]]
            q = [np.rint(decode_depth(r) * 256).astype(np.uint16).ravel() for r in ds[col]]
            table = pa.table({col: pa.array(q, type=pa.list_(pa.uint16()))})
            with tempfile.TemporaryDirectory() as tmp:
                f = Path(tmp) / "d.parquet"
                pq.write_table(
                    table,
                    f,
                    compression="zstd",
                    compression_level=3,
                    use_dictionary=False,
                    column_encoding={col: "BYTE_STREAM_SPLIT"},
                    row_group_size=8,
                )
                arr = f.stat().st_size
            n = len(pngs)
            out[f"{col} png"] = out.get(f"{col} png", 0) + sum(len(b) for b in pngs)
            out[f"{col} uint16+zstd+bss"] = out.get(f"{col} uint16+zstd+bss", 0) + arr
            out["_n"] = out.get("_n", 0) + n / 2
    n = out.pop("_n")
    return {k: v / n for k, v in out.items()}


def write_orfd(repo: Path, folder: Path) -> int:
    """The annotated frames as an ORFD-style folder of PNG files."""
    import datasets

    ds = datasets.load_dataset(str(repo), "annotated", split="train")
    for col in ("left", "sparse_depth", "dense_depth", "mask"):
        ds = ds.cast_column(col, datasets.Image(decode=False))
    subs = {
        "left": "image_data",
        "sparse_depth": "sparse_depth",
        "dense_depth": "dense_depth",
        "mask": "gt_image",
    }
    for sub in subs.values():
        (folder / sub).mkdir(parents=True, exist_ok=True)
    for row in ds:
        # sequence and stamp: the synthetic sequences share their clocks
        name = f"{row['sequence']}-{row['timestamp_ns']}"
        for col, sub in subs.items():
            (folder / sub / f"{name}.png").write_bytes(row[col]["bytes"])
        (folder / "calib").mkdir(exist_ok=True)
        (folder / "calib" / f"{name}.json").write_text(row["calibration"])
    return len(ds)


class OrfdFolder:
    """A map-style torch dataset over the ORFD-style folder, decoded like :class:`Decoder`."""

    def __init__(self, folder: Path, size: tuple[int, int]) -> None:
        from tomd_datasets.dataset import Decoder

        self.folder = folder
        self.names = sorted(p.stem for p in (folder / "image_data").glob("*.png"))
        self.decoder = Decoder(size)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> dict[str, Any]:
        f, n = self.folder, self.names[i]
        row = {
            "left": {"bytes": (f / "image_data" / f"{n}.png").read_bytes()},
            "sparse_depth": {"bytes": (f / "sparse_depth" / f"{n}.png").read_bytes()},
            "dense_depth": {"bytes": (f / "dense_depth" / f"{n}.png").read_bytes()},
            "mask": {"bytes": (f / "gt_image" / f"{n}.png").read_bytes()},
            "calibration": (f / "calib" / f"{n}.json").read_text(),
            "sequence": n.rsplit("-", 1)[0],
            "timestamp_ns": int(n.rsplit("-", 1)[1]),
            "frame_index": i,
            "lux": 1.0,
            "illumination": 0,
        }
        return self.decoder.decode_example(row)


class PngFloor:
    """The same frames' PNG files, only decoded (``cv2.imdecode``) and wrapped as tensors.

    What any loader of these PNGs must pay: the files read, left decoded as
    colour, depth and mask as stored (uint16 depth reinterpreted as int16, which
    torch can stack; no copy), nothing converted.
    """

    def __init__(self, folder: Path, subs: tuple[str, ...]) -> None:
        self.folder = folder
        self.subs = subs
        self.names = sorted(p.stem for p in (folder / "image_data").glob("*.png"))

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import cv2
        import numpy as np
        import torch

        out = {}
        for sub in self.subs:
            data = (self.folder / sub / f"{self.names[i]}.png").read_bytes()
            flags = cv2.IMREAD_COLOR if sub == "image_data" else cv2.IMREAD_UNCHANGED
            img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
            out[sub] = torch.from_numpy(img.view(np.int16) if img.dtype == np.uint16 else img)
        return out


def ms_per_sample(
    datasets: dict[str, Any], workers: int, rounds: int, collate_fn: Any = None
) -> dict[str, float]:
    """Wall milliseconds per sample of a DataLoader epoch (batch 4) over each dataset.

    One warm-up epoch each (page cache, Arrow memory map, worker start-up), then
    ``rounds`` rounds of one epoch per dataset, interleaved, so that a busy
    moment of a shared machine falls on all of them; the fastest epoch of each
    is reported (what the code costs, not what its neighbours did).
    """
    import torch

    loaders = {
        k: torch.utils.data.DataLoader(
            ds,
            batch_size=4,
            num_workers=workers,
            persistent_workers=workers > 0,
            collate_fn=collate_fn,
        )
        for k, ds in datasets.items()
    }
    for loader in loaders.values():
        for _ in loader:
            pass
    best = dict.fromkeys(loaders, float("inf"))
    for _ in range(rounds):
        for k, loader in loaders.items():
            n = 0
            t0 = time.perf_counter()
            for batch in loader:
                n += len(next(iter(batch.values())))
            best[k] = min(best[k], (time.perf_counter() - t0) / n * 1e3)
    return best


def loading_module_of(rev: str, tmp: Path) -> Any:
    """``tomd_datasets/dataset/loading.py`` as it was at git revision ``rev``, importable."""
    root = Path(__file__).resolve().parent.parent
    text = subprocess.run(
        ["git", "show", f"{rev}:tomd_datasets/dataset/loading.py"],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = tmp / f"loading_{rev}.py"
    path.write_text(text, encoding="utf-8")
    spec = importlib.util.spec_from_file_location(f"loading_{rev}", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


#: Modality sets timed against the floor, with the ORFD folders holding the PNGs they need.
FLOOR_SETS = {
    "every modality": (
        ("rgb", "sparse_depth", "dense_depth", "rgd_s", "rgd_d", "intrinsics"),
        ("image_data", "sparse_depth", "dense_depth", "gt_image"),
    ),
    "RGB + rgD_d": (("rgb", "rgd_d"), ("image_data", "dense_depth", "gt_image")),
}


def floor_table(repo: Path, orfd: Path, args: argparse.Namespace, tmp: Path) -> None:
    """Section 4: ``load`` at the stored size against the PNG floor."""
    from torch.utils.data import default_collate

    from tomd_datasets.dataset import collate, load

    _, h0, w0 = load(repo, "annotated", split="train", modalities=("rgb",))[0]["rgb"].shape
    n = len(PngFloor(orfd, ()))
    print(
        f"loader vs PNG floor at the stored {w0}x{h0} ({n} frames x {args.epochs}, batch 4; "
        "the floor decodes the PNGs the set needs, the mask's included), ms per sample:"
    )
    before = loading_module_of(args.before, tmp) if args.before else None
    runs: list[tuple[int, str, Any]] = [(0, "default_collate", default_collate)]
    runs.append((0, "tomd collate", collate))
    if args.workers:
        runs.append((args.workers, "default_collate", default_collate))
    for workers, cname, cfn in runs:
        for label, (mods, subs) in FLOOR_SETS.items():
            sets = {
                "floor": PngFloor(orfd, subs),
                "load": load(repo, "annotated", split="train", modalities=mods),
                "int8": load(repo, "annotated", split="train", modalities=mods, mask_dtype="int8"),
            }
            if before is not None:
                sets["before"] = before.load(repo, "annotated", split="train", modalities=mods)
            ms = ms_per_sample(sets, workers, args.epochs, cfn)
            floor = ms["floor"]
            line = f"PNG floor {floor:6.1f} | load {ms['load']:6.1f} (x{ms['load'] / floor:.2f})"
            line += f" | int8 mask {ms['int8']:6.1f} (x{ms['int8'] / floor:.2f})"
            if before is not None:
                line += f" | {args.before}'s load {ms['before']:6.1f} (x{ms['before'] / floor:.2f})"
            print(f"  {workers} workers, {cname:<15} {label:<15} {line}")


def training_epoch(repo: Path, size: tuple[int, int], args: argparse.Namespace, tmp: Path) -> None:
    """Section 6: an epoch at ``size`` from the full-size store and from the resized copy."""
    import datasets

    from tomd_datasets.dataset import collate, load, resized_copy

    w, h = size
    raw = datasets.load_dataset(str(repo), "annotated", split="train")
    t0 = time.perf_counter()
    resized_copy(raw, size)
    made = time.perf_counter() - t0
    t0 = time.perf_counter()
    resized_copy(raw, size)
    cached = time.perf_counter() - t0
    n = len(raw)
    print(
        f"training epoch at {w}x{h} ({n} frames, {args.workers} workers): resized copy made "
        f"once in {made:.1f} s ({made / n * 1e3:.0f} ms per frame), found in the cache "
        f"in {cached:.2f} s"
    )
    mods = ("rgb", "rgd_d")
    sets = {
        flag: load(repo, "annotated", split="train", size=size, modalities=mods, cache_resized=flag)
        for flag in (False, True)
    }
    ms = ms_per_sample(sets, args.workers, args.epochs, collate)
    a, b = ms[False] * n / 1e3, ms[True] * n / 1e3
    print(
        f"  loading only (RGB + rgD_d + mask, batch 4): full-size store {a:.2f} s per epoch, "
        f"resized copy {b:.2f} s (x{a / b:.1f} faster)"
    )
    try:
        from model_zoo.benchmark.train import TrainConfig, train
    except ImportError:  # the models extra is not installed
        print("  (model_zoo not installed: no whole-epoch timing)")
        return
    whole = {}
    for label, flag in (("full-size store", False), ("resized copy", True)):
        cfg = TrainConfig(
            model="dmf_mixed_rgb_rgdd",
            data=str(repo),
            out=tmp / f"run-{flag}",
            size=size,
            cache_resized=flag,
            tiny=True,
            epochs=args.epochs,
            batch_size=2,
            num_workers=args.workers,
            progress=False,
        )
        whole[label] = train(cfg).seconds / args.epochs
    a, b = whole.values()
    print(
        f"  whole epoch, tiny dmf_mixed_rgb_rgdd on the CPU, batch 2: full-size store "
        f"{a:.2f} s, resized copy {b:.2f} s (x{a / b:.1f} faster)"
    )


def loader_rate(dataset: Any, workers: int, epochs: int) -> float:
    import torch

    loader = torch.utils.data.DataLoader(dataset, batch_size=4, num_workers=workers)
    n = 0
    t0 = time.perf_counter()
    for _ in range(epochs):
        for batch in loader:
            n += batch["rgb"].shape[0]
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="small images (seconds, not minutes)")
    ap.add_argument(
        "--repo", type=Path, help="a converted repository (annotated + sequences): no synthesis"
    )
    ap.add_argument(
        "--train-size", default=None, help="WxH for loading (default 640x360; quick 160x90)"
    )
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers (default 2)")
    ap.add_argument(
        "--epochs", type=int, default=5, help="timed passes over the frames when loading"
    )
    ap.add_argument("--before", metavar="REV", help="also time the loader of this git revision")
    ap.add_argument(
        "--floor-only",
        action="store_true",
        help="only the loader against the PNG floor (section 4; one conversion, --num-proc 1)",
    )
    args = ap.parse_args()
    size_text = args.train_size or ("160x90" if args.quick else "640x360")
    w, h = (int(v) for v in size_text.lower().split("x"))

    tmp = Path(tempfile.mkdtemp(prefix="bench-dataset-"))
    # a fresh datasets cache: the resized copy is made in this run, and nothing is left behind
    os.environ["HF_DATASETS_CACHE"] = str(tmp / "hf-cache")
    try:
        if args.repo is None:
            t0 = time.perf_counter()
            frames = synth(tmp / "synth", args.quick)
            print(f"synthesised {frames} frames in {time.perf_counter() - t0:.1f} s ({tmp})")
            rates = {}
            for n in (1,) if args.floor_only else (1, 2):
                dt = timed_convert(tmp / "synth" / "bags", tmp / f"repo{n}", n)
                rates[n] = frames / dt
                print(f"convert --num-proc {n}: {dt:6.1f} s, {rates[n]:6.2f} frames/s")
            if not args.floor_only:
                print(f"scaling 1 -> 2 processes: x{rates[2] / rates[1]:.2f}")
            repo = tmp / "repo1"
        else:
            repo = args.repo
        if args.floor_only:
            write_orfd(repo, tmp / "orfd")
            floor_table(repo, tmp / "orfd", args, tmp)
            return

        rows, per_col = column_bytes(repo)
        total = sum(per_col.values())
        print(f"bytes per frame (all stored frames, {rows} frames): {total / 1e6:.2f} MB")
        for k, v in sorted(per_col.items(), key=lambda kv: -kv[1]):
            print(f"  {k:<18} {v / 1e3:10.1f} kB")
        print("depth encoding, bytes per frame:")
        for k, v in depth_encodings(repo).items():
            print(f"  {k:<32} {v / 1e3:10.1f} kB")

        from tomd_datasets.dataset import load

        n = write_orfd(repo, tmp / "orfd")
        floor_table(repo, tmp / "orfd", args, tmp)

        ds = load(repo, "annotated", split="train", size=(w, h))
        ds[0]  # warm the Arrow cache
        orfd = OrfdFolder(tmp / "orfd", (w, h))
        r_parquet = loader_rate(ds, args.workers, args.epochs)
        r_folder = loader_rate(orfd, args.workers, args.epochs)
        print(
            f"DataLoader at {w}x{h}, {n} frames x {args.epochs}, {args.workers} workers: "
            f"Parquet {r_parquet:.1f} samples/s, PNG folder {r_folder:.1f} samples/s "
            f"(ratio x{r_parquet / r_folder:.2f})"
        )
        training_epoch(repo, (w, h), args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
