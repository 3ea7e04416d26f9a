"""The README's Slurm recipe, run as printed, on a private Slurm cluster (issue 27, part 3).

The sbatch script and the submit lines are read from README.md, their paths
(and the slice count, 16 there) filled in, and submitted to munged, slurmctld
and one slurmd with 2 CPUs on loopback (:mod:`slurmcluster`; Debian's
``slurm-wlm`` and ``munge``, which ``scripts/slurm.sh`` installs). The jobs
get no venv and no ``PYTHONPATH`` from here: only what the recipe says.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from repo_hashes import repo_hashes
from slurmcluster import INSTALL, SlurmCluster, missing_tools, slurm_cluster

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[3]
SLICES = 4
#: the one variation of the submit lines that the README gives: slice 1 alone
RESUBMIT = ("sbatch --parsable convert.sbatch", "sbatch --parsable --array=1 convert.sbatch")
TOMD = Path(sys.prefix) / "bin" / "tomd"


def _require_slurm() -> None:
    missing = missing_tools()
    if missing:  # a failure, not a skip: the test command installs them
        pytest.fail(f"{', '.join(missing)} missing: {INSTALL}")
    if os.geteuid() != 0:
        pytest.fail("the Slurm test runs slurmd as root (SlurmUser=root), as CI does")
    if not TOMD.is_file():
        pytest.fail(f"{TOMD} is missing: the recipe calls the venv's tomd by path")


def _readme_recipe() -> tuple[str, str]:
    """The README's sbatch script and its submit lines, as printed."""
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text("utf-8"), re.S)
    script = [b for b in blocks if b.startswith("#!/bin/bash") and "#SBATCH --array=" in b]
    submit = [b for b in blocks if RESUBMIT[0] in b]
    assert len(script) == 1, "the README's sbatch script (#!/bin/bash, #SBATCH --array=)"
    assert len(submit) == 1, f"the README's submit lines ({RESUBMIT[0]})"
    assert RESUBMIT[1] in (ROOT / "README.md").read_text("utf-8")  # the resubmission it gives
    return script[0], submit[0]


def _recipe(src: Path, out: Path, logs: Path) -> tuple[str, str]:
    """The recipe with this test's paths and slice count: every placeholder must be there."""
    values = {
        "/shared/TOMD": str(src),
        "/shared/tomd": str(out),
        "/shared/logs": str(logs),
        "/shared/venv": sys.prefix,
        "--array=0-15": f"--array=0-{SLICES - 1}",
        "${SLURM_ARRAY_TASK_ID}/16": f"${{SLURM_ARRAY_TASK_ID}}/{SLICES}",
    }
    script, submit = _readme_recipe()
    for old, new in values.items():
        assert old in script + submit, f"the README's recipe no longer holds {old!r}"
        script, submit = script.replace(old, new), submit.replace(old, new)
    assert "/shared" not in script + submit, "a path of the README's recipe is not filled in"
    return script, submit


def _submit(cluster: SlurmCluster, folder: Path, script: str, submit: str) -> None:
    """Write ``convert.sbatch`` into ``folder`` and run the submit lines there, with bash."""
    (folder / "convert.sbatch").write_text(script, encoding="utf-8")
    cluster.run(["bash", "-euo", "pipefail", "-c", submit], cwd=folder)


def _states(jobs: list[dict[str, str]]) -> dict[str, str]:
    """``{slice: state}`` of the array's tasks and ``{"publish": state}``."""
    return {
        j["ArrayTaskId"] if j.get("JobName") == "tomd-convert" else "publish": j["JobState"]
        for j in jobs
    }


def _array_id(jobs: list[dict[str, str]]) -> str:
    return next(j["ArrayJobId"] for j in jobs if j.get("JobName") == "tomd-convert")


def _logs(folder: Path) -> str:
    return "\n".join(f"== {p.name}\n{p.read_text()[-1500:]}" for p in sorted(folder.glob("*")))


@pytest.fixture(scope="module")
def cluster():
    _require_slurm()
    with slurm_cluster(cpus=2) as c:
        yield c


@pytest.fixture(scope="module")
def reference(synth_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same input converted by ``tomd convert --num-proc 1`` (the command's defaults)."""
    out = tmp_path_factory.mktemp("slurm-ref") / "tomd"
    cmd = [str(TOMD), "convert", str(synth_dir / "bags"), "--out", str(out)]
    res = subprocess.run(
        [*cmd, "--num-proc", "1", "--quiet"], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr[-2000:]
    return out


def test_readme_array_job_and_publish_give_the_bytes_of_one_process(
    cluster, synth_dir, reference, tmp_path
):
    out, logs = tmp_path / "tomd", tmp_path / "logs"
    script, submit = _recipe(synth_dir / "bags", out, logs)
    _submit(cluster, tmp_path, script, submit)
    jobs = cluster.wait_for_jobs(tmp_path)
    states = {str(i): "COMPLETED" for i in range(SLICES)} | {"publish": "COMPLETED"}
    assert _states(jobs) == states, _logs(logs)
    hashes = repo_hashes(out)
    assert any(k.startswith("data/") for k in hashes)
    assert hashes == repo_hashes(reference)
    ran = [
        re.findall(
            r"ran (\d+) shards", (logs / f"tomd-convert-{_array_id(jobs)}_{i}.out").read_text()
        )
        for i in range(SLICES)
    ]
    # 3 sequences, one 30 s window each: slices 0-2 run one shard, slice 3 none
    assert ran == [["1"], ["1"], ["1"], ["0"]], _logs(logs)


def _slice_process(cluster: SlurmCluster, i: int, timeout: float = 120) -> int:
    """The pid of slice ``i``'s ``tomd convert`` (the venv's python), once it runs."""
    shard = f"{i}/{SLICES}"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid, cmd in cluster.processes().items():
            python = bool(cmd) and Path(cmd[0]).name.startswith("python")
            if python and "--shard" in cmd and cmd[cmd.index("--shard") + 1] == shard:
                return pid
        time.sleep(0.02)
    raise AssertionError(f"slice {i} did not start:\n{cluster.logs()}")


def _staged(out: Path) -> dict[str, tuple[int, int]]:
    """Every staged data file of the work folder: ``{path under data/: (inode, mtime_ns)}``."""
    found = {}
    for data in out.glob(".tomd-work/*/data"):
        for p in sorted(data.rglob("*")):
            if p.is_file():
                found[p.relative_to(data).as_posix()] = (p.stat().st_ino, p.stat().st_mtime_ns)
    return found


def test_a_slice_killed_with_scancel_and_resubmitted_redoes_only_its_own_shards(
    cluster, synth_dir, reference, tmp_path
):
    out, logs = tmp_path / "tomd", tmp_path / "logs"
    script, submit = _recipe(synth_dir / "bags", out, logs)
    _submit(cluster, tmp_path, script, submit)
    # slice 1 is frozen as soon as its process runs, so it cannot finish before the scancel
    pid = _slice_process(cluster, 1)
    os.kill(pid, signal.SIGSTOP)
    assert not list(out.glob(".tomd-work/*/reports/shard-00001.json"))
    cluster.run(["scancel", f"{_array_id(cluster.jobs(tmp_path))}_1"])
    first = cluster.wait_for_jobs(tmp_path)
    states = {"0": "COMPLETED", "1": "CANCELLED", "2": "COMPLETED", "3": "COMPLETED"}
    assert _states(first) == states | {"publish": "CANCELLED"}, _logs(logs)
    publish = next(j for j in first if j.get("JobName") != "tomd-convert")
    assert publish["Reason"] == "DependencyNeverSatisfied"
    assert not (out / "README.md").exists()  # nothing published
    assert not list(out.glob(".tomd-work/*/reports/shard-00001.json"))
    staged = _staged(out)  # slices 0 and 2: one sequence each
    assert len({k.split("/")[0] for k in staged}) == 2
    # the README's resubmission: slice 1 alone, then the publish step
    _submit(cluster, tmp_path, script, submit.replace(*RESUBMIT))
    again = cluster.wait_for_jobs(tmp_path, ignore={j["JobId"] for j in first})
    assert _states(again) == {"1": "COMPLETED", "publish": "COMPLETED"}, _logs(logs)
    rerun = logs / f"tomd-convert-{_array_id(again)}_1.out"
    assert "ran 1 shards (0 were already done)" in rerun.read_text(), _logs(logs)
    # the other slices' files were published as they were staged (moved, not rewritten)
    for rel, (ino, mtime) in staged.items():
        st = (out / "data" / rel).stat()
        assert (st.st_ino, st.st_mtime_ns) == (ino, mtime), rel
    assert repo_hashes(out) == repo_hashes(reference)


def _fail_inside_a_cluster(seen: list[SlurmCluster]) -> None:
    with slurm_cluster() as c:
        seen.append(c)
        names = {Path(cmd[0]).name for cmd in c.processes().values() if cmd}
        assert {"munged", "slurmctld", "slurmd"} <= names
        assert (c.root / "state").is_dir()
        raise RuntimeError("a failing test")


def test_the_cluster_stops_every_daemon_and_leaves_nothing_even_when_a_test_fails():
    _require_slurm()
    seen: list[SlurmCluster] = []
    with pytest.raises(RuntimeError, match="a failing test"):
        _fail_inside_a_cluster(seen)
    assert seen[0].processes() == {}  # its namespace is gone, and every process in it
    assert not seen[0].root.exists()  # munge key and socket, state, spool, logs
