"""A conversion killed with SIGKILL and rerun redoes only the unfinished shards, same bytes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from repo_hashes import repo_hashes

from tomd_datasets.dataset import ConvertOptions, convert, schema

pytestmark = pytest.mark.slow

_SCRIPT = """
import sys
from tomd_datasets.dataset import ConvertOptions, convert
convert([sys.argv[1]], sys.argv[2], ConvertOptions(window_s=0.5, progress=False))
"""

#: 3 sequences x 3 s in 0.5 s windows
SHARDS = 18


def test_sigkill_then_rerun(synth_dir, tmp_path):
    out = tmp_path / "tomd"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[3]))
    proc = subprocess.Popen(
        [sys.executable, "-c", _SCRIPT, str(synth_dir / "bags"), str(out)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    killed = False
    deadline = time.monotonic() + 180
    reports = f"{schema.WORK_DIR}/*/reports/shard-*.json"
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            # mid-way: some, not all, of the 18 shards are done
            if len(list(out.glob(reports))) >= 3:
                os.kill(proc.pid, signal.SIGKILL)
                killed = True
                break
            time.sleep(0.005)
    finally:
        if proc.poll() is None and not killed:
            proc.kill()
        proc.wait()
    assert killed, "conversion finished before it could be killed"
    done_before = len(list(out.glob(reports)))
    assert 3 <= done_before < SHARDS
    # nothing load_dataset would read: no card, no data/
    assert not (out / schema.CARD_FILE).exists()
    assert not (out / schema.DATA_DIR).exists()
    # the rerun (with 2 workers this time) does only the shards without a report...
    res = convert(
        [synth_dir / "bags"], out, ConvertOptions(window_s=0.5, num_proc=2, progress=False)
    )
    assert not res.up_to_date
    assert res.shards_skipped == done_before
    assert res.shards_run == SHARDS - done_before
    assert not (out / schema.WORK_DIR).exists()
    # ...and ends with the same bytes as a clean run in one process
    clean = tmp_path / "clean"
    convert([synth_dir / "bags"], clean, ConvertOptions(window_s=0.5, progress=False))
    assert repo_hashes(out) == repo_hashes(clean)
    assert len(repo_hashes(out)) > 10
