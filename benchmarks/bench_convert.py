"""``tomd convert`` before and after the plan → shards → publish redesign, one run.

On a full-size ``tomd synth`` set (1920x1080 images, 128x2048 LiDAR; write one
with ``tomd synth OUT --sequences 3 --seconds 1 --size 1920x1080 --lidar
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

    python benchmarks/bench_convert.py --synth DIR [--before b0036f2] [--window 0.5]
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
src, out, window, nproc, engine, address = sys.argv[1:7]
kw = dict(window_s=float(window), num_proc=int(nproc), progress=False)
if engine != "local":
    kw.update(engine=engine, address=address or None)
t = time.perf_counter()
res = convert([src], out, ConvertOptions(**kw))
wall = time.perf_counter() - t
me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime
info = res.info
files = info["files"]
frames = sum(a["kept"] for a in info["accounting"].values())
labelled = sum(a["annotations"]["matched"] for a in info["accounting"].values())
stored = sum(f["rows"] for f in files.values())
size = sum(f["bytes"] for f in files.values())
import tomd_datasets
print(json.dumps({"wall": wall, "cpu": cpu, "frames": frames, "labelled": labelled,
                  "stored_rows": stored, "bytes": size, "code": tomd_datasets.__file__}))
"""


def run(
    code: Path, src: Path, out: Path, window: float, nproc: int, engine: str, address: str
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--synth", type=Path, required=True, help="a full-size tomd synth output")
    ap.add_argument("--before", default="b0036f2", help="git revision of the old converter")
    ap.add_argument("--window", type=float, default=0.5, help="shard window (s)")
    ap.add_argument("--skip-before", action="store_true")
    ap.add_argument("--skip-ray", action="store_true")
    args = ap.parse_args()
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-convert-") as tmp_s:
        tmp = Path(tmp_s)
        old = tmp / "before"
        inputs = {"released": args.synth / "TOMD", "bag": args.synth / "bags"}
        if not args.skip_before:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), args.before],
                check=True,
                capture_output=True,
            )
        try:
            for kind, src in inputs.items():
                if not args.skip_before:
                    results[f"before {kind} num-proc 1"] = r = run(
                        old, src, tmp / f"b-{kind}", args.window, 1, "local", ""
                    )
                    print(_line(f"before {kind} num-proc 1", r), flush=True)
                results[f"after {kind} num-proc 1"] = r = run(
                    ROOT, src, tmp / f"a-{kind}", args.window, 1, "local", ""
                )
                print(_line(f"after {kind} num-proc 1", r), flush=True)
            r = run(ROOT, inputs["bag"], tmp / "a-bag-2", args.window, 2, "local", "")
            results["after bag num-proc 2"] = r
            print(_line("after bag num-proc 2", r), flush=True)
            if not args.skip_ray:
                head, address, startup, extra = _ray_cluster(tmp)
                try:
                    r = run(ROOT, inputs["bag"], tmp / "a-bag-ray", args.window, 2, "ray", address)
                    results["after bag ray 2 cpus"] = r
                    print(_line("after bag ray (2-CPU cluster)", r), flush=True)
                    print(f"(ray cluster start-up: {startup:.1f} s, not counted)")
                finally:
                    os.killpg(head.pid, 15)
                    head.wait(timeout=60)
                    shutil.rmtree(extra["temp"], ignore_errors=True)
        finally:
            if not args.skip_before:
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                    check=False,
                    capture_output=True,
                )
    per_core = {k: v["frames"] / v["cpu"] for k, v in results.items()}
    for kind in ("released", "bag"):
        b, a = per_core.get(f"before {kind} num-proc 1"), per_core.get(f"after {kind} num-proc 1")
        if b and a:
            print(f"{kind}: after / before = {a / b:.2f}x frames per CPU-second")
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
