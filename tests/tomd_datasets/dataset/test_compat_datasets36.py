"""A converted repository loads with datasets 3.6 (many projects still pin it).

Creates a virtualenv under tmp and installs ``datasets==3.6.*`` from PyPI
(~35 s); skipped with the reason when pip cannot install it. Set
``TOMD_DATASETS36_VENV`` to an existing venv with datasets 3.6 and Pillow to
reuse it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

_LOAD = """
import json, sys
import datasets, numpy as np
repo = sys.argv[1]
out = {"version": datasets.__version__}
dd = datasets.load_dataset(repo)
out["default"] = {k: len(v) for k, v in dd.items()}
row = datasets.load_dataset(repo, "annotated", split="test_low")[0]
out["depth_mode"] = row["dense_depth"].mode
out["depth_max_m"] = float(np.asarray(row["dense_depth"], np.float32).max() / 256)
out["mask_values"] = sorted(np.unique(np.asarray(row["mask"])).tolist())
out["illumination"] = row["illumination"]
it = datasets.load_dataset(repo, "sequences", split="TOMD_06_14_24_part3", streaming=True)
out["streamed"] = sum(1 for _ in it)
print(json.dumps(out))
"""


def _venv(tmp: Path) -> Path:
    given = os.environ.get("TOMD_DATASETS36_VENV")
    if given:
        return Path(given) / "bin" / "python"
    env_dir = tmp / "venv36"
    subprocess.run([sys.executable, "-m", "venv", str(env_dir)], check=True, timeout=120)
    py = env_dir / "bin" / "python"
    pip = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "datasets==3.6.*", "pillow"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if pip.returncode != 0:
        pytest.skip(f"pip cannot install datasets==3.6.* here: {pip.stderr.strip()[-300:]}")
    return py


def test_loads_with_datasets_36(converted, tmp_path):
    py = _venv(tmp_path)
    run = subprocess.run(
        [str(py), "-c", _LOAD, str(converted)],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, HF_HUB_OFFLINE="1", HF_HOME=str(tmp_path / "hf")),
    )
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    info = json.loads((converted / "tomd_info.json").read_text())
    assert got["version"].startswith("3.6")
    want = {s: v["num_examples"] for s, v in info["configs"]["annotated"]["splits"].items()}
    assert got["default"] == want
    assert got["depth_mode"] in ("I;16", "I")  # 16-bit: metres x 256 survive
    assert 0 < got["depth_max_m"] <= 100
    assert set(got["mask_values"]) <= {0, 1}
    assert got["illumination"] == 0
    assert got["streamed"] == 30
