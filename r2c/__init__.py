"""r2c: train and ship the R2C restorer of CoRe-VLA.

The public names are loaded lazily, so ``import r2c`` stays cheap and the torch-free runtime
(``r2c.runtime``) never pulls torch in through the package root.
"""

from __future__ import annotations

from r2c.lazy import lazy_getattr

__version__ = "0.4.0"

_EXPORTS: dict[str, str] = {
    "PairStore": "r2c.data.pair_store",
    "Pair": "r2c.data.pair_store",
    "R2CError": "r2c.errors",
    "NAFNet": "r2c.model.nafnet",
    "R2CModule": "r2c.train.module",
    "R2CLoss": "r2c.losses.r2c_loss",
    "ShiftSet": "r2c.evaluation.shiftset",
    "LeRobotPolicy": "r2c.libero.policy",
}

__all__ = ["__version__", *_EXPORTS]

__getattr__ = lazy_getattr(__name__, _EXPORTS)
