"""``predict.json``: what ``tomd predict`` ran, on what, how fast; one writer, one reader.

Split from :mod:`model_zoo.predict`, which re-exports the public names.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from tomd_datasets import __version__
from tomd_datasets.errors import ConfigError

from ._predict_outputs import atomic_write

__all__ = [
    "LIDAR_HZ",
    "REPORT_FILE",
    "REPORT_FORMAT",
    "REPORT_VERSION",
    "STAGES",
    "PredictReport",
    "SourceSummary",
    "read_report",
]

REPORT_FORMAT: Final = "tomd-predict"
#: Bumped when ``predict.json``'s layout changes.
REPORT_VERSION: Final = 1
REPORT_FILE: Final = "predict.json"
#: The rate the real-time factor is measured against: the OS1's sweep rate, TOMD's frame clock.
LIDAR_HZ: Final = 10.0
#: Per-frame stages, in order: reading and decoding the frame's messages, D_s, D_d, the
#: model's input tensors (resize, rgD), the model (forward, upsampling, argmax), the outputs.
STAGES: Final = ("read", "sparse_depth", "dense_depth", "inputs", "model", "write")


@dataclass
class SourceSummary:
    """One recording in the report."""

    sequence: str
    path: str
    calibration: str
    frames: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    accounting: dict[str, Any] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)
    #: with ``--recording``: source messages copied, masks added
    recording: dict[str, int] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "sequence": self.sequence,
            "path": self.path,
            "calibration": self.calibration,
            "frames": self.frames,
            "first_ns": self.first_ns,
            "last_ns": self.last_ns,
            "accounting": self.accounting,
            "outputs": self.outputs,
            "recording": self.recording,
        }


def _stage_stats(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"median_ms": None, "p95_ms": None, "mean_ms": None}
    a = np.asarray(values, np.float64) * 1e3
    return {
        "median_ms": float(np.median(a)),
        "p95_ms": float(np.percentile(a, 95)),
        "mean_ms": float(a.mean()),
    }


@dataclass
class PredictReport:
    """``predict.json``: what ran, on what, how fast. One writer (:meth:`write`), one
    reader (:func:`read_report`).

    ``fps`` is frames predicted per second of wall time over the whole loop
    (reading, geometry, model, writing; the first frame's warm-up included);
    ``realtime_factor`` is ``fps / LIDAR_HZ``: at 1 or more, ``predict`` keeps up
    with every sweep of a 10 Hz LiDAR.
    """

    model: dict[str, Any]
    settings: dict[str, Any]
    sources: list[SourceSummary] = field(default_factory=list)
    latency_s: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})
    seconds: float = 0.0
    interrupted: bool = False

    @property
    def frames(self) -> int:
        return sum(s.frames for s in self.sources)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        totals = [sum(v) for v in zip(*(self.latency_s[s] for s in STAGES), strict=True)]
        return {
            "format": REPORT_FORMAT,
            "report_version": REPORT_VERSION,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "writer": f"tomd-datasets {__version__}",
            "interrupted": self.interrupted,
            "model": self.model,
            "settings": self.settings,
            "frames": self.frames,
            "seconds": self.seconds,
            "fps": self.fps,
            "lidar_hz": LIDAR_HZ,
            "realtime_factor": self.fps / LIDAR_HZ,
            "latency": {
                **{s: _stage_stats(self.latency_s[s]) for s in STAGES},
                "frame": _stage_stats(totals),
            },
            "sources": [s.to_dict() for s in self.sources],
        }

    def write(self, out: Path) -> Path:
        """Write ``out/predict.json`` whole (temporary file, then rename)."""
        path = out / REPORT_FILE
        atomic_write(path, (json.dumps(self.to_dict(), indent=1) + "\n").encode())
        return path


def read_report(path: str | Path) -> dict[str, Any]:
    """Read a ``predict.json`` (a file or its folder), checking its format and version.

    Raises:
        ConfigError: missing, not JSON, or not a predict report of this version.
    """
    p = Path(path)
    if p.is_dir():
        p = p / REPORT_FILE
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{p}: not a readable predict report ({err})") from err
    if not isinstance(data, dict) or data.get("format") != REPORT_FORMAT:
        raise ConfigError(f"{p}: not a {REPORT_FORMAT} report")
    if data.get("report_version") != REPORT_VERSION:
        raise ConfigError(
            f"{p}: report version {data.get('report_version')!r}, this release reads "
            f"{REPORT_VERSION}"
        )
    return data
