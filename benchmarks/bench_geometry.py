"""Benchmark D_s projection and IP_Basic depth completion against their references.

Single core: thread counts are pinned *before* numpy and OpenCV load. Each
variant runs against its straightforward reference in the same process, in
alternating blocks of runs (or single calls with ``--interleave``); the
median of the repeats is reported, with a check that both give the same map.

    python benchmarks/bench_geometry.py            # full size: 128×2048 scan, 1920×1080
    python benchmarks/bench_geometry.py --quick    # small, for a smoke test
    python benchmarks/bench_geometry.py --before REV   # also D_s against REV's project_to_depth
"""

from __future__ import annotations

import os

for _var in (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "support"))

from _util import ouster_scan, peak_memory_mib  # noqa: E402
from ipbasic_reference import fill_in_fast_reference, fill_in_multiscale_reference  # noqa: E402

from tomd_datasets.geometry import completion, projection  # noqa: E402
from tomd_datasets.rig import default_calibration  # noqa: E402


def _timed(
    ref: Callable[[], Any], ours: Callable[[], Any], repeats: int, *, interleave: bool
) -> tuple[float, float]:
    """Median ms of ``ref`` and ``ours`` over ``repeats`` runs each, after a warm-up.

    Default: alternating blocks (a few reference runs, then a few of ours, and
    again), so that each side sees its own allocator state, as in a loop over
    frames. ``interleave`` alternates single calls instead, so that each call
    follows the other's memory churn (fresh pages for its output).
    """
    ref()
    ours()
    t_ref: list[float] = []
    t_ours: list[float] = []
    block = 1 if interleave else max(1, repeats // 3)
    while len(t_ref) < repeats:
        for fn, acc in ((ref, t_ref), (ours, t_ours)):
            for _ in range(min(block, repeats - len(acc))):
                start = time.perf_counter()
                fn()
                acc.append(time.perf_counter() - start)
    return float(np.median(t_ref) * 1e3), float(np.median(t_ours) * 1e3)


def projection_module_of(rev: str) -> Any:
    """``tomd_datasets/geometry/projection.py`` as it was at git revision ``rev``, importable."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(
        ["git", "show", f"{rev}:tomd_datasets/geometry/projection.py"],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = Path(tempfile.mkdtemp(prefix="bench-geometry-")) / f"projection_{rev}.py"
    path.write_text(text, encoding="utf-8")
    spec = importlib.util.spec_from_file_location(f"projection_{rev}", path)
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small scan and image, 3 repeats")
    parser.add_argument("--repeats", type=int, default=None, help="timed runs per variant")
    parser.add_argument(
        "--interleave", action="store_true", help="alternate single calls instead of blocks"
    )
    parser.add_argument("--memory", action="store_true", help="also report peak allocations")
    parser.add_argument(
        "--projection-only", action="store_true", help="time D_s only (no IP_Basic)"
    )
    parser.add_argument(
        "--before",
        metavar="REV",
        help="also time D_s against project_to_depth of this git revision",
    )
    args = parser.parse_args(argv)

    cv2.setNumThreads(1)
    calib = default_calibration()
    if args.quick:
        rows, cols, size = 32, 512, (480, 270)
        calib = calib.scaled(*size)
        repeats = args.repeats or 3
    else:
        rows, cols, size = 128, 2048, calib.image_size
        repeats = args.repeats or 15
    xyz = ouster_scan(rows, cols)
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}, "
        f"cv2 threads {cv2.getNumThreads()}, machine {platform.machine()}"
    )
    mode = "single calls interleaved" if args.interleave else "alternating blocks"
    print(
        f"cloud {rows}x{cols} ({xyz.shape[0]} points), image {size[0]}x{size[1]}, "
        f"median of {repeats} runs each ({mode})\n"
    )

    sparse = projection.project_to_depth(xyz, calib)
    same = np.array_equal(sparse, projection._project_reference(xyz, calib))
    filled = np.count_nonzero(sparse)
    band = np.flatnonzero(sparse.any(axis=1))
    print(f"D_s: {filled} pixels with depth, rows {band.min()}..{band.max()} of {size[1]}\n")

    cases: list[tuple[str, Callable[[], Any], Callable[[], Any]]] = [
        (
            "D_s projection",
            lambda: projection._project_reference(xyz, calib),
            lambda: projection.project_to_depth(xyz, calib),
        )
    ]
    if args.before:
        before = projection_module_of(args.before)
        cases.append(
            (
                f"D_s vs {args.before}"[:34],
                lambda: before.project_to_depth(xyz, calib),
                lambda: projection.project_to_depth(xyz, calib),
            )
        )
    variants = [
        ("fill_in_fast (bilateral)", completion.fill_in_fast, {}),
        (
            "fill_in_fast (gaussian, extrap)",
            completion.fill_in_fast,
            {"blur_type": "gaussian", "extrapolate": True},
        ),
        ("fill_in_multiscale (bilateral)", completion.fill_in_multiscale, {}),
    ]
    refs = {
        completion.fill_in_fast: fill_in_fast_reference,
        completion.fill_in_multiscale: fill_in_multiscale_reference,
    }
    for name, fn, kw in [] if args.projection_only else variants:
        ref_fn = refs[fn]
        cases.append(
            (
                name,
                (lambda r=ref_fn, k=kw: r(sparse, **k)),
                (lambda f=fn, k=kw: f(sparse, **k)),
            )
        )

    print(f"{'variant':34s} {'reference ms':>12s} {'ours ms':>9s} {'speed-up':>9s}  same output")
    ok = same
    for i, (name, ref, ours) in enumerate(cases):
        equal = same if i == 0 else bool(np.array_equal(ref(), ours()))
        ok &= equal
        t_ref, t_ours = _timed(ref, ours, repeats, interleave=args.interleave)
        print(f"{name:34s} {t_ref:12.2f} {t_ours:9.2f} {t_ref / t_ours:8.2f}x  {equal}")
        if args.memory:
            completion.clear_scratch()  # count our scratch buffers as allocated in the call
            print(
                f"{'':34s} peak MiB: reference {peak_memory_mib(ref):.1f}, "
                f"ours {peak_memory_mib(ours):.1f} (incl. scratch)"
            )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
