"""A private Slurm cluster on loopback for the Slurm test: munged, slurmctld and one slurmd.

Debian's ``slurm-wlm`` and ``munge`` (``scripts/slurm.sh`` installs them), run as
root with a configuration of their own (:func:`write_config`): ``SlurmUser=root``,
one node ``tomd-node`` at ``127.0.0.1`` with 2 CPUs, a MUNGE key, socket, state
and spool folders and logs, all in one folder that :meth:`SlurmCluster.stop`
removes.

The daemons run in fresh namespaces made with ``unshare`` (as the Ray tests'
cluster does): a network one that holds only ``lo``, so nothing listens
anywhere else and the standard ports are free, and a PID one (with its own
``/proc``), so every process the cluster starts (the daemons, ``slurmstepd``,
the jobs) is found there and dies with it. Each command reaches the cluster
through ``nsenter``. The namespace's first process is the child of an
``unshare --kill-child`` that itself dies with the test process
(``PR_SET_PDEATHSIG``): even a killed test leaves no daemon behind.

Slurm resolves ``127.0.0.1`` with ``AI_ADDRCONFIG``, which glibc answers only
where an IPv4 address other than ``127.0.0.1`` is configured; the namespace's
``lo`` therefore also holds ``127.0.0.2``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

#: the namespaces: network (only lo), PID (with its own /proc, hence the mount one)
UNSHARE = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child"]
#: run first in the namespace (see the module's docstring for 127.0.0.2)
LOOPBACK = "ip link set lo up && ip addr add 127.0.0.2/8 dev lo"
#: what the cluster needs on PATH (and in /usr/sbin)
TOOLS = ("unshare", "nsenter", "ip", "munged", "slurmctld", "slurmd")
TOOLS += ("sbatch", "squeue", "scancel", "scontrol", "sinfo")
INSTALL = "bash scripts/slurm.sh (apt-get install -y slurm-wlm munge)"
NODE = "tomd-node"
#: a job in one of these states is over
DONE = frozenset(
    {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "OUT_OF_MEMORY", "NODE_FAIL", "BOOT_FAIL"}
)
_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
_PR_SET_PDEATHSIG = 1


def missing_tools() -> list[str]:
    """The commands of :data:`TOOLS` that are not installed."""
    return [t for t in TOOLS if shutil.which(t, path=_PATH) is None]


def write_config(root: Path, cpus: int) -> Path:
    """``root/slurm.conf``: the cluster's one configuration (daemons and commands)."""
    mem_mb = int(Path("/proc/meminfo").read_text().split()[1]) // 1024  # MemTotal
    lines = [
        "ClusterName=tomd-test",
        "SlurmctldHost=localhost(127.0.0.1)",
        "SlurmUser=root",
        "SlurmdUser=root",
        "AuthType=auth/munge",
        "CredType=cred/munge",
        f"AuthInfo=socket={root / 'munge' / 'munge.socket'}",
        f"StateSaveLocation={root / 'state'}",
        f"SlurmdSpoolDir={root / 'spool'}",
        f"SlurmctldPidFile={root / 'slurmctld.pid'}",
        f"SlurmdPidFile={root / 'slurmd.pid'}",
        f"SlurmctldLogFile={root / 'log' / 'slurmctld.log'}",
        f"SlurmdLogFile={root / 'log' / 'slurmd.log'}",
        "ProctrackType=proctrack/linuxproc",  # no cgroups: the namespace's /proc
        "TaskPlugin=task/none",
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        "JobCompType=jobcomp/none",
        "MpiDefault=none",
        "MailProg=/bin/true",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_CPU",
        "SchedulerType=sched/backfill",
        "SchedulerParameters=sched_interval=1,bf_interval=1",
        "KillWait=5",
        "ReturnToService=2",
        "SlurmdParameters=config_overrides",  # the node as written here, whatever the machine
        f"NodeName={NODE} NodeAddr=127.0.0.1 NodeHostname=localhost CPUs={cpus} "
        f"RealMemory={mem_mb} State=UNKNOWN",
        f"PartitionName=tomd Nodes={NODE} Default=YES MaxTime=INFINITE State=UP",
    ]
    conf = root / "slurm.conf"
    conf.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return conf


def _die_with_parent() -> None:  # pragma: no cover - runs in the child, before exec
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def _pid_ns(pid: int) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/ns/pid")
    except OSError:
        return None


def _cmdline(pid: int) -> list[str]:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return raw.decode(errors="replace").split("\0")[:-1]


class SlurmCluster:
    """The running cluster (see the module): commands in its namespaces, its jobs, its stop.

    Args:
        root: an empty folder, open to all, for everything the cluster writes (removed
            on stop).
        cpus: the node's CPUs.
    """

    def __init__(self, root: Path, cpus: int) -> None:
        self.root = root
        for sub in ("munge", "state", "spool", "log", "home"):
            (root / sub).mkdir()
        self.conf = write_config(root, cpus)
        self.socket = root / "munge" / "munge.socket"
        self.daemons: dict[str, subprocess.Popen[bytes]] = {}
        self.holder = subprocess.Popen(
            [*UNSHARE, "sh", "-c", f"{LOOPBACK} && echo ready && exec sleep 86400"],
            stdout=subprocess.PIPE,
            preexec_fn=_die_with_parent,  # one prctl between fork and exec
        )
        assert self.holder.stdout is not None
        ready = self.holder.stdout.readline()
        children = Path(f"/proc/{self.holder.pid}/task/{self.holder.pid}/children")
        kids = children.read_text().split() if children.exists() else []
        if ready.strip() != b"ready" or not kids:
            self.holder.kill()
            raise AssertionError(f"the namespaces did not start ({ready!r})")
        self.init_pid = int(kids[0])  # the namespace's PID 1, as seen from here
        self.namespace = _pid_ns(self.init_pid)

    def env(self) -> dict[str, str]:
        """The commands' (and so the jobs') whole environment: no venv, no PYTHONPATH."""
        return {
            "PATH": _PATH,
            "HOME": str(self.root / "home"),
            "LANG": "C.UTF-8",
            "SLURM_CONF": str(self.conf),
        }

    def _nsenter(self, cmd: list[str], cwd: Path | None = None) -> list[str]:
        # entering the mount namespace moves to its root: the folder is named again
        where = f"--wd={cwd or self.root}"
        return ["nsenter", "-t", str(self.init_pid), "--net", "--pid", "--mount", where, "--", *cmd]

    def run(
        self, cmd: list[str], *, cwd: Path | None = None, check: bool = True, timeout: float = 60
    ) -> subprocess.CompletedProcess[str]:
        """``cmd`` in the cluster's namespaces, in ``cwd`` (default: the cluster's folder)."""
        res = subprocess.run(
            self._nsenter(cmd, cwd),
            env=self.env(),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        if check and res.returncode != 0:
            raise AssertionError(f"{cmd} exited {res.returncode}: {res.stderr[-2000:]}")
        return res

    def processes(self) -> dict[int, list[str]]:
        """Every process in the cluster's PID namespace (host pids → command lines)."""
        if self.namespace is None:
            return {}
        found = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit() and _pid_ns(int(entry)) == self.namespace:
                found[int(entry)] = _cmdline(int(entry))
        return found

    def start(self, name: str, cmd: list[str]) -> None:
        """Run daemon ``name`` in the foreground in the namespaces; its output in ``log/``."""
        with (self.root / "log" / f"{name}.out").open("wb") as out:
            self.daemons[name] = subprocess.Popen(
                self._nsenter(cmd), env=self.env(), stdout=out, stderr=subprocess.STDOUT
            )

    def start_daemons(self) -> None:
        """munged, slurmctld and slurmd; returns once the node is idle."""
        key = self.root / "munge" / "munge.key"
        key.write_bytes(os.urandom(128))
        key.chmod(0o600)
        m = self.root / "munge"
        files = [f"--pid-file={m / 'munged.pid'}", f"--log-file={m / 'munged.log'}"]
        files += [f"--seed-file={m / 'munged.seed'}", f"--socket={self.socket}"]
        self.start("munged", ["munged", "-F", f"--key-file={key}", *files])
        self._wait(lambda: self.socket.exists(), "munged's socket")
        self.start("slurmctld", ["slurmctld", "-D", "-f", str(self.conf)])
        self.start("slurmd", ["slurmd", "-D", "-f", str(self.conf), "-N", NODE])
        self._wait(self._idle, f"{NODE} idle")

    def _idle(self) -> bool:
        res = self.run(["sinfo", "-h", "-n", NODE, "-o", "%T"], check=False, timeout=20)
        return res.stdout.strip() == "idle"

    def _wait(self, ready: Callable[[], bool], what: str, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for name, p in self.daemons.items():
                if p.poll() is not None:
                    raise AssertionError(f"{name} exited {p.returncode}:\n{self.logs()}")
            if ready():
                return
            time.sleep(0.2)
        raise AssertionError(f"timed out waiting for {what}:\n{self.logs()}")

    def logs(self, chars: int = 1500) -> str:
        """The end of every log of the cluster, for failure messages."""
        parts = []
        for log in sorted((self.root / "log").glob("*")) + sorted(self.root.glob("munge/*.log")):
            text = log.read_text(errors="replace")
            parts.append(f"== {log.name}\n{text[-chars:]}")
        return "\n".join(parts)

    def stop(self) -> None:
        """Shut the daemons down, end the namespaces (and whatever is left in them), clean up."""
        if self.holder.poll() is None and self.daemons:
            self.run(["scontrol", "shutdown"], check=False, timeout=30)  # slurmctld and slurmd
            self.run(["munged", "--stop", f"--socket={self.socket}"], check=False, timeout=30)
            for p in self.daemons.values():
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=20)
        self.holder.kill()  # its child, the namespace's PID 1, dies with it, and so does the rest
        self.holder.wait(timeout=30)
        for p in self.daemons.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=20)
        deadline = time.monotonic() + 20
        while self.processes() and time.monotonic() < deadline:
            time.sleep(0.1)
        left = self.processes()
        shutil.rmtree(self.root, ignore_errors=True)
        if left:
            raise AssertionError(f"processes left in the cluster's namespace: {left}")

    def jobs(self, workdir: Path | None = None) -> list[dict[str, str]]:
        """The jobs the controller knows (``scontrol show job -o``), as ``Key=Value`` fields.

        Args:
            workdir: only those submitted from this folder.
        """
        res = self.run(["scontrol", "show", "job", "-o"], check=False, timeout=30)
        jobs = [
            dict(re.findall(r"(\w+)=(\S*)", line))
            for line in res.stdout.splitlines()
            if line.startswith("JobId=")
        ]
        return [j for j in jobs if workdir is None or j.get("WorkDir") == str(workdir)]

    def wait_for_jobs(
        self, workdir: Path, *, ignore: set[str] | None = None, timeout: float = 300
    ) -> list[dict[str, str]]:
        """Wait until the jobs submitted from ``workdir`` (less ``ignore``'s ids) are over.

        Returns:
            Their fields, in the controller's order (an array's tasks, then the rest).
        """
        ignore = ignore or set()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            jobs = [j for j in self.jobs(workdir) if j["JobId"] not in ignore]
            if jobs and all(j.get("JobState") in DONE for j in jobs):
                return jobs
            time.sleep(0.5)
        raise AssertionError(f"jobs still running after {timeout} s: {self.jobs()}\n{self.logs()}")


@contextlib.contextmanager
def slurm_cluster(cpus: int = 2) -> Iterator[SlurmCluster]:
    """A started :class:`SlurmCluster`; stopped, and its folder removed, on exit.

    The folder is a fresh one in the system's temporary folder, open to all
    (0755): munged refuses a socket under a folder that not everyone may enter,
    as pytest's ``tmp_path`` is.
    """
    root = Path(tempfile.mkdtemp(prefix="tomd-slurm-"))
    root.chmod(0o755)
    cluster = SlurmCluster(root, cpus)
    try:
        cluster.start_daemons()
        yield cluster
    finally:
        cluster.stop()
