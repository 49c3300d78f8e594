"""r2c.data: LeRobot reading, degradation, the pair store and the training datamodule.

``PairStore`` and ``Pair`` are re-exported lazily (the datamodule pulls in torch and Lightning).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "PairStore": "r2c.data.pair_store",
    "Pair": "r2c.data.pair_store",
    "R2CDataModule": "r2c.data.datamodule",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'r2c.data' has no attribute {name!r}")
