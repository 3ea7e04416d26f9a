"""Engines give the same bytes: local processes, a real Ray cluster, ``--shard I/N`` + ``--publish``."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from repo_hashes import repo_hashes

from tomd_datasets.dataset import ConvertOptions, convert, schema

pytestmark = pytest.mark.slow

WINDOW = 1.0
#: 3 sequences x 3 s in 1 s windows
SHARDS = 9
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def reference(synth_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "tomd"
    res = convert([synth_dir / "bags"], out, ConvertOptions(window_s=WINDOW, progress=False))
    assert res.shards_run == SHARDS
    return out


def _tomd(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from tomd_datasets.cli import main; sys.exit(main())",
            *args,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_shards_as_separate_processes_then_publish(synth_dir, reference, tmp_path):
    out = tmp_path / "tomd"
    common = [str(synth_dir / "bags"), "--out", str(out), "--window", str(WINDOW), "--quiet"]
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                "import sys; from tomd_datasets.cli import main; sys.exit(main())",
                "convert",
                *common,
                "--shard",
                f"{i}/3",
            ],
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in (0, 2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    # two of three slices ran: nothing is readable and publish refuses, naming what is missing
    assert not (out / schema.CARD_FILE).exists()
    early = _tomd("convert", "--publish", str(out))
    assert early.returncode == 2
    assert "3 of 9 shards are not finished" in early.stderr
    last = _tomd("convert", *common, "--shard", "1/3")
    assert last.returncode == 0, last.stderr[-2000:]
    assert "ran 3 shards (0 were already done)" in last.stdout
    assert not (out / schema.CARD_FILE).exists()
    pub = _tomd("convert", "--publish", str(out))
    assert pub.returncode == 0, pub.stderr[-2000:]
    assert repo_hashes(out) == repo_hashes(reference)
    # a slice run again finds its shards done
    again = _tomd("convert", *common, "--shard", "1/3")
    assert again.returncode == 0, again.stderr[-2000:]
    assert "up to date" in again.stdout or "ran 0 shards" in again.stdout


def test_local_processes(synth_dir, reference, tmp_path):
    out = tmp_path / "tomd"
    res = convert(
        [synth_dir / "bags"], out, ConvertOptions(window_s=WINDOW, num_proc=2, progress=False)
    )
    assert res.shards_run == SHARDS
    assert repo_hashes(out) == repo_hashes(reference)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for_ray(ray_bin: Path, address: str, proc: subprocess.Popen[bytes], log: Path) -> None:
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"ray start exited: {log.read_text()[-3000:]}")
        st = subprocess.run(
            [str(ray_bin), "status", "--address", address],
            capture_output=True,
            text=True,
            timeout=60,
            env=dict(os.environ),
        )
        if st.returncode == 0 and "CPU" in st.stdout:
            return
        time.sleep(1.0)
    raise AssertionError(f"Ray cluster did not come up: {log.read_text()[-3000:]}")


def test_ray_cluster_gives_the_same_bytes(synth_dir, reference, tmp_path, monkeypatch):
    pytest.importorskip("ray", reason="Ray is the optional extra tomd-datasets[ray]")
    import secrets

    # Ray's token authentication, as on a real cluster: head, workers and driver share it
    token = tmp_path / "ray_auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    ray_bin = Path(sys.executable).parent / "ray"
    port = _free_port()
    address = f"127.0.0.1:{port}"
    # Ray's socket paths must stay short: its temp folder lives directly under /tmp
    temp = Path(tempfile.mkdtemp(prefix="tray", dir="/tmp"))
    log = tmp_path / "ray.log"
    env = dict(
        os.environ,
        PYTHONPATH=str(ROOT),
        RAY_USAGE_STATS_ENABLED="0",
        RAY_AUTH_TOKEN_PATH=str(token),
    )
    with log.open("wb") as lf:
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
                "--object-store-memory",
                str(100 * 1024 * 1024),
                "--temp-dir",
                str(temp),
            ],
            env=env,
            stdout=lf,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stopped by its id below
        )
    try:
        _wait_for_ray(ray_bin, address, head, log)
        out = tmp_path / "tomd"
        res = convert(
            [synth_dir / "bags"],
            out,
            ConvertOptions(window_s=WINDOW, engine="ray", address=address, progress=False),
        )
        assert res.shards_run == SHARDS
        assert repo_hashes(out) == repo_hashes(reference)
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(timeout=30)
        time.sleep(1.0)
        # workers the head started join its group; any left over go the same way
        with contextlib.suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)
