"""A conversion killed with SIGKILL and rerun gives the same Parquet bytes as a clean run."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tomd_datasets.dataset import ConvertOptions, convert, schema

pytestmark = pytest.mark.slow

_SCRIPT = """
import sys
from tomd_datasets.dataset import ConvertOptions, convert
convert([sys.argv[1]], sys.argv[2], ConvertOptions(window_s=0.5, progress=False))
"""


def _hashes(repo: Path) -> dict[str, str]:
    return {
        p.relative_to(repo).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((repo / schema.DATA_DIR).rglob("*.parquet"))
    }


def test_sigkill_then_rerun(synth_dir, converted, tmp_path):
    out = tmp_path / "tomd"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[3]))
    proc = subprocess.Popen(
        [sys.executable, "-c", _SCRIPT, str(synth_dir / "bags"), str(out)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    killed = False
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            # mid-way: some, not all, of the 18 shards of work are done
            if len(list(out.glob(f"{schema.WORK_DIR}/*/reports/shard-*.json"))) >= 3:
                os.kill(proc.pid, signal.SIGKILL)
                killed = True
                break
            time.sleep(0.005)
    finally:
        if proc.poll() is None and not killed:
            proc.kill()
        proc.wait()
    assert killed, "conversion finished before it could be killed"
    # nothing load_dataset would read: no card, no data/
    assert not (out / schema.CARD_FILE).exists()
    assert not (out / schema.DATA_DIR).exists()
    # the rerun (with 2 workers this time) completes it...
    res = convert(
        [synth_dir / "bags"], out, ConvertOptions(window_s=0.5, num_proc=2, progress=False)
    )
    assert not res.up_to_date
    assert not (out / schema.WORK_DIR).exists()
    # ...with the same bytes as the clean run (30 s windows, 1 worker)
    assert _hashes(out) == _hashes(converted)
    assert len(_hashes(out)) > 10
