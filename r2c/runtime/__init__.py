"""r2c.runtime: what a robot computer installs. numpy, OpenCV and ONNX Runtime only; never torch.

Names are loaded lazily from their modules (one job each).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "reproject": "r2c.runtime.reproject",
    "Reprojection": "r2c.runtime.reproject",
    "Restorer": "r2c.runtime.restorer",
    "ETCA": "r2c.runtime.etca",
    "ETCAConfig": "r2c.runtime.etca",
    "Alignment": "r2c.runtime.etca",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'r2c.runtime' has no attribute {name!r}")
