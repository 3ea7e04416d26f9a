"""The dataset stage: conversion speed and scaling, bytes per frame, loading speed.

Synthesises a small set of bags (default: real sizes, 1920x1080 images and a
128x2048 LiDAR, 2 sequences x 0.6 s; ``--quick``: 320x180, 32x512, 2 x 2 s),
then, in one run:

1. converts it with ``--num-proc 1`` and ``2`` (frames/s and the scaling ratio);
2. reports stored bytes per frame per column (Parquet column chunks);
3. measures the depth encoding choice: uint16 PNG (what is stored) against the
   same uint16 values as an Array2D-style list column written by pyarrow with
   zstd + BYTE_STREAM_SPLIT;
4. times a torch DataLoader over ``tomd_datasets.dataset.load`` at training
   resolution against the same frames read from a folder of PNG files in the
   ORFD layout (image_data / sparse_depth / dense_depth / gt_image), decoded
   the same way, in the same process.

    python benchmarks/bench_dataset.py [--quick] [--train-size 640x360] [--workers 2]
"""

from __future__ import annotations

import argparse
import shutil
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
    for f in sorted((repo / "data" / "sequences").glob("*.parquet")):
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
        for col, sub in subs.items():
            (folder / sub / f"{row['timestamp_ns']}.png").write_bytes(row[col]["bytes"])
        (folder / "calib").mkdir(exist_ok=True)
        (folder / "calib" / f"{row['timestamp_ns']}.json").write_text(row["calibration"])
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
            "sequence": "orfd",
            "timestamp_ns": int(n),
            "frame_index": i,
            "lux": 1.0,
            "illumination": 0,
        }
        return self.decoder.decode_example(row)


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
        "--train-size", default=None, help="WxH for loading (default 640x360; quick 160x90)"
    )
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers (default 2)")
    ap.add_argument("--epochs", type=int, default=3, help="passes over the frames when loading")
    args = ap.parse_args()
    size_text = args.train_size or ("160x90" if args.quick else "640x360")
    w, h = (int(v) for v in size_text.lower().split("x"))

    tmp = Path(tempfile.mkdtemp(prefix="bench-dataset-"))
    try:
        t0 = time.perf_counter()
        frames = synth(tmp / "synth", args.quick)
        print(f"synthesised {frames} frames in {time.perf_counter() - t0:.1f} s ({tmp})")
        rates = {}
        for n in (1, 2):
            dt = timed_convert(tmp / "synth" / "bags", tmp / f"repo{n}", n)
            rates[n] = frames / dt
            print(f"convert --num-proc {n}: {dt:6.1f} s, {rates[n]:6.2f} frames/s")
        print(f"scaling 1 -> 2 processes: x{rates[2] / rates[1]:.2f}")

        rows, per_col = column_bytes(tmp / "repo1")
        total = sum(per_col.values())
        print(f"bytes per frame (sequences config, {rows} frames): {total / 1e6:.2f} MB")
        for k, v in sorted(per_col.items(), key=lambda kv: -kv[1]):
            print(f"  {k:<18} {v / 1e3:10.1f} kB")
        print("depth encoding, bytes per frame:")
        for k, v in depth_encodings(tmp / "repo1").items():
            print(f"  {k:<32} {v / 1e3:10.1f} kB")

        from tomd_datasets.dataset import load

        n = write_orfd(tmp / "repo1", tmp / "orfd")
        ds = load(tmp / "repo1", "annotated", split="train", size=(w, h))
        ds[0]  # warm the Arrow cache
        orfd = OrfdFolder(tmp / "orfd", (w, h))
        r_parquet = loader_rate(ds, args.workers, args.epochs)
        r_folder = loader_rate(orfd, args.workers, args.epochs)
        print(
            f"DataLoader at {w}x{h}, {n} frames x {args.epochs}, {args.workers} workers: "
            f"Parquet {r_parquet:.1f} samples/s, PNG folder {r_folder:.1f} samples/s "
            f"(ratio x{r_parquet / r_folder:.2f})"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
