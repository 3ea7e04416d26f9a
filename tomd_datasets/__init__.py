"""tomd-datasets: read, convert and benchmark TOMD, the Trail-based Off-road Multimodal Dataset.

The public API, by stage of the data's way::

    sources   discover_sources, open_source, Stream, load_topic_map
    frames    assemble_frames, FrameTolerances, FrameReport
    rig       Calibration, default_calibration, load_calibration
    errors    TomdError (and one subclass per stage)

Names are imported on first use, so ``import tomd_datasets`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    "discover_sources": "tomd_datasets.sources",
    "open_source": "tomd_datasets.sources",
    "Stream": "tomd_datasets.sources",
    "load_topic_map": "tomd_datasets.sources",
    "default_topic_map": "tomd_datasets.sources",
    "assemble_frames": "tomd_datasets.frames",
    "Frame": "tomd_datasets.frames",
    "FrameReport": "tomd_datasets.frames",
    "FrameTolerances": "tomd_datasets.frames",
    "Calibration": "tomd_datasets.rig",
    "default_calibration": "tomd_datasets.rig",
    "load_calibration": "tomd_datasets.rig",
    "TomdError": "tomd_datasets.errors",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'tomd_datasets' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
