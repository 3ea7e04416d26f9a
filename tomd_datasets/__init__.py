"""tomd-datasets: read, convert and benchmark TOMD, the Trail-based Off-road Multimodal Dataset."""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
