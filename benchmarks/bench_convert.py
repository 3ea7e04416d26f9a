"""``tomd convert`` before and after the plan → shards → publish redesign, one run.

On a full-size ``tomd synth`` set (1920x1080 images, 128x2048 LiDAR; write one
with ``tomd synth OUT --sequences 3 --duration 1 --image-size 1920x1080 --lidar
128x2048``), converts, each in a fresh subprocess:

- *before*: the code of ``--before`` (default ``b0036f2``, main before the
  redesign), checked out with ``git worktree add`` into a temporary folder and
  imported from there (its own code path), from the released layout and from
  the bags, ``--num-proc 1``;
- *after*: this tree, the same inputs, ``--num-proc 1``; then ``--num-proc 2``
  and ``--engine ray`` on a 2-CPU cluster started beforehand (its start-up
  time reported apart).

Reports frames per CPU-second (user + system of the conversion process and its
children: frames/s per core, robust to a shared machine), wall time, and the
bytes on disk per labelled frame with the number of copies of each.

``--before-tree DIR`` runs an existing checkout (e.g. ``git worktree add
../base REV``) as the *before* instead; ``--repeat N`` alternates before and
after N times per input; ``--compare`` decodes every stored D_s, D_d, mask,
left and right image of both outputs and checks they are equal pixel for
pixel, and reports the PNG bytes per column; ``--only-num-proc-1`` skips the
``--num-proc 2`` and Ray runs. ``--empty-splits omit`` lets a recording
without every lux level convert (a short synthetic one is all one level).

    python benchmarks/bench_convert.py --synth DIR [--before b0036f2] [--window 0.5]
    python benchmarks/bench_convert.py --synth DIR --before-tree ../base --repeat 2 \
        --compare --only-num-proc-1 --empty-splits omit
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from tomd_datasets.dataset import ConvertOptions, convert
src, out, window, nproc, engine, address, empty = sys.argv[1:8]
kw = dict(window_s=float(window), num_proc=int(nproc), progress=False)
if empty != "error":
    kw.update(empty_splits=empty)
if engine != "local":
    kw.update(engine=engine, address=address or None)
t = time.perf_counter()
res = convert([src], out, ConvertOptions(**kw))
wall = time.perf_counter() - t
me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime
info = res.info
if isinstance(info, dict):  # a tree from before the typed records: the parsed JSON
    acc, files = info["accounting"].values(), info["files"].values()
    frames = sum(a["kept"] for a in acc)
    labelled = sum(a["annotations"]["matched"] for a in acc)
    stored, size = sum(f["rows"] for f in files), sum(f["bytes"] for f in files)
else:
    acc, files = info.accounting.values(), info.files.values()
    frames = sum(a.kept for a in acc)
    labelled = sum(a.annotations.matched for a in acc)
    stored, size = sum(f.rows for f in files), sum(f.bytes for f in files)
import tomd_datasets
print(json.dumps({"wall": wall, "cpu": cpu, "frames": frames, "labelled": labelled,
                  "stored_rows": stored, "bytes": size, "code": tomd_datasets.__file__}))
"""


def run(
    code: Path,
    src: Path,
    out: Path,
    window: float,
    nproc: int,
    engine: str,
    address: str,
    empty: str = "error",
) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(code), RAY_USAGE_STATS_ENABLED="0")
    res = subprocess.run(
        [
            sys.executable,
            "-c",
            _CHILD,
            str(src),
            str(out),
            str(window),
            str(nproc),
            engine,
            address,
            empty,
        ],
        env=env,
        cwd=str(code),
        capture_output=True,
        text=True,
        check=False,
    )
    if res.returncode != 0:
        raise SystemExit(f"conversion failed ({code}, {src}):\n{res.stderr[-3000:]}")
    out_ = dict(json.loads(res.stdout.strip().splitlines()[-1]))
    assert str(out_.pop("code")).startswith(str(code)), "imported the wrong tomd_datasets"
    return out_


def _line(name: str, r: dict[str, float]) -> str:
    copies = r["stored_rows"] / max(1, r["frames"])
    return (
        f"{name:34s} {r['frames']:4.0f} frames  wall {r['wall']:7.1f} s  cpu {r['cpu']:7.1f} s  "
        f"{r['frames'] / r['cpu']:6.3f} frames/cpu-s  {r['frames'] / r['wall']:6.3f} frames/s  "
        f"{r['bytes'] / max(1, r['labelled']) / 1e6:6.2f} MB/labelled frame  "
        f"rows stored/frame {copies:.2f}"
    )


def _ray_cluster(tmp: Path) -> tuple[subprocess.Popen[bytes], str, float, dict[str, str]]:
    import secrets

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    token = tmp / "ray_token"
    token.write_text(secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    temp = Path(tempfile.mkdtemp(prefix="bray", dir="/tmp"))
    ray_bin = Path(sys.executable).parent / "ray"
    t = time.perf_counter()
    head = subprocess.Popen(
        [
            str(ray_bin),
            "start",
            "--head",
            "--block",
            "--num-cpus",
            "2",
            "--port",
            str(port),
            "--node-ip-address",
            "127.0.0.1",
            "--include-dashboard=false",
            "--disable-usage-stats",
            "--temp-dir",
            str(temp),
        ],
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    address = f"127.0.0.1:{port}"
    while subprocess.run(
        [str(ray_bin), "status", "--address", address], capture_output=True
    ).returncode:
        if head.poll() is not None:
            raise SystemExit("ray start failed")
        time.sleep(0.5)
    return head, address, time.perf_counter() - t, {"temp": str(temp)}


def _stored(repo: Path) -> dict[tuple[str, int], dict[str, bytes | None]]:
    import pyarrow.parquet as pq

    cols = ["sparse_depth", "dense_depth", "mask", "left", "right"]
    out: dict[tuple[str, int], dict[str, bytes | None]] = {}
    for f in sorted((repo / "data").rglob("*.parquet")):
        for r in pq.read_table(f, columns=["sequence", "frame_index", *cols]).to_pylist():
            out[r["sequence"], r["frame_index"]] = {
                c: None if r[c] is None else r[c]["bytes"] for c in cols
            }
    return out


def compare(before: Path, after: Path) -> dict[str, dict[str, float]]:
    """Decode every image column of both repositories; raise if any pixel differs."""
    import cv2
    import numpy as np

    b, a = _stored(before), _stored(after)
    if set(b) != set(a):
        raise SystemExit(f"different frames stored: {sorted(set(b) ^ set(a))[:5]}")
    sizes: dict[str, dict[str, float]] = {}
    for key in sorted(b):
        for col, vb in b[key].items():
            va = a[key][col]
            s = sizes.setdefault(col, {"before": 0.0, "after": 0.0, "n": 0.0})
            if vb is None or va is None:
                if vb is not va:
                    raise SystemExit(f"{key} {col}: stored in one repository only")
                continue
            pb = cv2.imdecode(np.frombuffer(vb, np.uint8), cv2.IMREAD_UNCHANGED)
            pa = cv2.imdecode(np.frombuffer(va, np.uint8), cv2.IMREAD_UNCHANGED)
            if pb.dtype != pa.dtype or not np.array_equal(pb, pa):
                raise SystemExit(f"{key} {col}: decoded values differ")
            s["before"] += len(vb)
            s["after"] += len(va)
            s["n"] += 1
    return sizes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", type=Path, required=True, help="a full-size tomd synth output")
    ap.add_argument("--before", default="b0036f2", help="git revision of the old converter")
    ap.add_argument("--before-tree", type=Path, help="an existing checkout to run as before")
    ap.add_argument("--window", type=float, default=0.5, help="shard window (s)")
    ap.add_argument("--repeat", type=int, default=1, help="before/after runs per input")
    ap.add_argument("--compare", action="store_true", help="check decoded values are equal")
    ap.add_argument("--only-num-proc-1", action="store_true", help="skip num-proc 2 and Ray")
    ap.add_argument("--empty-splits", default="error", choices=["error", "omit"])
    ap.add_argument("--skip-before", action="store_true")
    ap.add_argument("--skip-ray", action="store_true")
    ap.add_argument("--only", choices=["released", "bag"], help="convert only this input")
    args = ap.parse_args()
    results: dict[str, dict[str, float]] = {}
    runs: dict[str, list[dict[str, float]]] = {}
    empty = args.empty_splits
    with tempfile.TemporaryDirectory(prefix="bench-convert-") as tmp_s:
        tmp = Path(tmp_s)
        old = args.before_tree.resolve() if args.before_tree else tmp / "before"
        inputs = {"released": args.synth / "TOMD", "bag": args.synth / "bags"}
        if args.only:
            inputs = {args.only: inputs[args.only]}
        made = not args.skip_before and args.before_tree is None
        if made:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), args.before],
                check=True,
                capture_output=True,
            )
        try:
            for kind, src in inputs.items():
                for k in range(args.repeat):
                    sides = [("after", ROOT)] if args.skip_before else [("before", old)]
                    if not args.skip_before:
                        sides.append(("after", ROOT))
                    for side, code in sides:
                        name = f"{side} {kind} num-proc 1"
                        out = tmp / f"{side[0]}-{kind}-{k}"
                        r = run(code, src, out, args.window, 1, "local", "", empty)
                        runs.setdefault(name, []).append(r)
                        print(_line(f"{name} #{k + 1}", r), flush=True)
                    if args.compare and not args.skip_before and k == 0:
                        sizes = compare(tmp / f"b-{kind}-0", tmp / f"a-{kind}-0")
                        print(f"{kind}: decoded D_s, D_d, masks, left, right equal (all frames)")
                        for col, sz in sizes.items():
                            if sz["n"]:
                                print(
                                    f"  {col:13s} PNG kB per image: before "
                                    f"{sz['before'] / sz['n'] / 1e3:8.1f}  after "
                                    f"{sz['after'] / sz['n'] / 1e3:8.1f}  "
                                    f"({sz['after'] / sz['before']:.3f}x)"
                                )
                    for side in ("before", "after"):
                        shutil.rmtree(tmp / f"{side[0]}-{kind}-{k}", ignore_errors=True)
            for name, rs in runs.items():
                # the run with the most frames per CPU-second (the least disturbed)
                results[name] = max(rs, key=lambda r: r["frames"] / r["cpu"])
            if not args.only_num_proc_1:
                r = run(
                    ROOT, args.synth / "bags", tmp / "a-bag-2", args.window, 2, "local", "", empty
                )
                results["after bag num-proc 2"] = r
                print(_line("after bag num-proc 2", r), flush=True)
            if not args.skip_ray and not args.only_num_proc_1:
                head, address, startup, extra = _ray_cluster(tmp)
                try:
                    r = run(
                        ROOT,
                        args.synth / "bags",
                        tmp / "a-bag-ray",
                        args.window,
                        2,
                        "ray",
                        address,
                        empty,
                    )
                    results["after bag ray 2 cpus"] = r
                    print(_line("after bag ray (2-CPU cluster)", r), flush=True)
                    print(f"(ray cluster start-up: {startup:.1f} s, not counted)")
                finally:
                    os.killpg(head.pid, 15)
                    head.wait(timeout=60)
                    shutil.rmtree(extra["temp"], ignore_errors=True)
        finally:
            if made:
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                    check=False,
                    capture_output=True,
                )
    per_core = {k: v["frames"] / v["cpu"] for k, v in results.items()}
    for kind in ("released", "bag"):
        b, a = per_core.get(f"before {kind} num-proc 1"), per_core.get(f"after {kind} num-proc 1")
        if b and a:
            print(f"{kind}: after / before = {a / b:.2f}x frames per CPU-second (best of each)")
    if "after bag ray 2 cpus" in results:
        ray_fps = (
            results["after bag ray 2 cpus"]["frames"] / results["after bag ray 2 cpus"]["wall"]
        )
        loc_fps = (
            results["after bag num-proc 2"]["frames"] / results["after bag num-proc 2"]["wall"]
        )
        print(f"ray / local processes (2 CPUs, wall): {ray_fps / loc_fps:.2f}x")
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
