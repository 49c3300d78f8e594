"""r2c.data: LeRobot reading, degradation, the pair store and the training datamodule.

``PairStore`` and ``Pair`` are re-exported lazily (the datamodule pulls in torch and Lightning).
"""

from __future__ import annotations

from r2c.lazy import lazy_getattr

_EXPORTS: dict[str, str] = {
    "PairStore": "r2c.data.pair_store",
    "Pair": "r2c.data.pair_store",
    "R2CDataModule": "r2c.data.datamodule",
}

__all__ = list(_EXPORTS)

__getattr__ = lazy_getattr(__name__, _EXPORTS)
