"""The Hub, end to end with no network: push, download, load (streaming too) via a loopback server."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hubserver import LoopbackHub, use_hub

from tomd_datasets.dataset import download, push, read_info, schema, validate_repository

pytestmark = pytest.mark.slow

_LOAD = """
import json, sys, datasets
repo = sys.argv[1]
d = datasets.load_dataset(repo, "annotated", split="test_low")
s = datasets.load_dataset(repo, "sequences", split="TOMD_06_14_24_part2", streaming=True)
first = next(iter(s))
dd = datasets.load_dataset(repo)
print(json.dumps({"test_low": len(d), "stream_frame": first["frame_index"],
                  "default": sorted(dd), "train": len(dd["train"])}))
"""


def test_push_download_load(converted, tmp_path):
    info = json.loads((converted / schema.INFO_FILE).read_text())
    with LoopbackHub() as hub, use_hub(hub.url, cache_dir=tmp_path / "hub-cache"):
        oid = push(converted, "tomd-lab/tomd-mini")
        files = hub.files("tomd-lab/tomd-mini", repo_type="dataset")
        assert hub.head("tomd-lab/tomd-mini", repo_type="dataset") == oid
        # the Hub creates .gitattributes with every repository
        assert set(files) - {".gitattributes"} == {
            schema.CARD_FILE,
            schema.INFO_FILE,
            schema.CROISSANT_FILE,
            *info["files"],
        }
        assert not any(f.startswith(schema.WORK_DIR) for f in files)
        # a second push of the same folder replaces, never accumulates, shards
        push(converted, "tomd-lab/tomd-mini")
        assert set(hub.files("tomd-lab/tomd-mini", repo_type="dataset")) == set(files)

        # the format check of tomd_datasets.dataset.load reads tomd_info.json from the Hub
        assert read_info("tomd-lab/tomd-mini")["fingerprint"] == info["fingerprint"]
        local = download("tomd-lab/tomd-mini", tmp_path / "snapshot")
        rep = validate_repository(local, decode=False)
        assert rep.ok, rep.render()

        env = dict(
            os.environ,
            HF_ENDPOINT=hub.url,
            HF_HOME=str(tmp_path / "hf-home"),
            HF_TOKEN="hf_loopback_token",
            HF_HUB_DISABLE_TELEMETRY="1",
            PYTHONPATH=str(Path(__file__).resolve().parents[3]),
        )
        run = subprocess.run(
            [sys.executable, "-c", _LOAD, "tomd-lab/tomd-mini"],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr[-3000:]
        got = json.loads(run.stdout.strip().splitlines()[-1])
    splits = info["configs"]["annotated"]["splits"]
    assert got["test_low"] == splits["test_low"]["num_examples"]
    assert got["train"] == splits["train"]["num_examples"] == 72
    # streaming reads the split's files in name order (window, then group)
    import pyarrow.parquet as pq

    first = info["configs"]["sequences"]["splits"]["TOMD_06_14_24_part2"]["files"][0]
    want = pq.read_table(converted / first, columns=[schema.FRAME_INDEX])[0][0].as_py()
    assert got["stream_frame"] == want
    assert got["default"] == sorted(splits)
