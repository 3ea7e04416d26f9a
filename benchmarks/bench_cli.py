"""``tomd --help``: wall time and peak memory, before (a git revision) and now.

"Before" is the package as it was at ``--before`` (default b0036f2, the main
branch before the command line was made light), checked out with ``git worktree
add`` into a temporary folder and run from there through ``PYTHONPATH``; "now"
is this checkout, run the same way. Both run in the same interpreter and
virtual environment, alternating, on the same machine in one invocation, so the
only difference is the code. Each run is a fresh child process; its peak
resident memory is the child's ``ru_maxrss``.

    .venv/bin/python benchmarks/bench_cli.py [--runs 7] [--before b0036f2]

Prints one line per side (median and min wall seconds, median peak RSS MiB,
whether torch was imported) and the ratios before/now.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# what the console script does, plus a report of whether torch got imported
_CHILD = """
import sys
sys.argv = ["tomd", "--help"]
try:
    from {module} import main
    main()
except SystemExit:
    pass
sys.stderr.write("torch imported: %s\\n" % ("torch" in sys.modules))
"""


def _one(tree: Path, module: str) -> tuple[float, float, bool]:
    """(wall s, peak RSS MiB, torch imported) of one ``tomd --help`` run from ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    t0 = time.perf_counter()
    # a fresh process per run: wait4 gives that child's own ru_maxrss
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD.format(module=module)],
        cwd=tree,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode() if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0 or "torch imported" not in err:
        raise SystemExit(f"tomd --help failed in {tree}:\n{err}")
    return wall, usage.ru_maxrss / 1024, "torch imported: True" in err


def _entry_point(tree: Path) -> str:
    """The module of the ``tomd`` console script in ``tree``'s pyproject.toml."""
    import tomllib

    script = tomllib.loads((tree / "pyproject.toml").read_text())["project"]["scripts"]["tomd"]
    return str(script.split(":")[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7, help="runs per side (default 7)")
    ap.add_argument("--before", default="b0036f2", help="git revision of 'before'")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="tomd-bench-cli-") as tmp:
        before = Path(tmp) / "before"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(before), args.before],
            check=True,
        )
        try:
            sides = {"before": (before, _entry_point(before)), "now": (ROOT, _entry_point(ROOT))}
            results: dict[str, list[tuple[float, float, bool]]] = {k: [] for k in sides}
            for tree, module in sides.values():  # warm the page cache, not measured
                _one(tree, module)
            for _ in range(args.runs):
                for name, (tree, module) in sides.items():
                    results[name].append(_one(tree, module))
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(before)], check=True
            )
    print(
        f"tomd --help, {args.runs} runs per side, python {sys.version.split()[0]}, "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}"
    )
    med: dict[str, tuple[float, float]] = {}
    for name, rows in results.items():
        walls = [r[0] for r in rows]
        rss = [r[1] for r in rows]
        med[name] = (statistics.median(walls), statistics.median(rss))
        rev = args.before if name == "before" else "this checkout"
        print(
            f"  {name:6} ({rev}, {sides[name][1]}): wall median {med[name][0]:.3f} s "
            f"(min {min(walls):.3f}), peak RSS median {med[name][1]:.1f} MiB, "
            f"torch imported: {rows[0][2]}"
        )
    print(
        f"  before/now: wall {med['before'][0] / med['now'][0]:.1f}x, "
        f"peak RSS {med['before'][1] / med['now'][1]:.1f}x"
    )


if __name__ == "__main__":
    main()
