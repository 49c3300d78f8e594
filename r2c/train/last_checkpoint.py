"""Keep ``last.ckpt`` at the newest validated weights.

Lightning 2.6's ``ModelCheckpoint(save_last=True)`` writes ``last.ckpt`` only when the same validation also saved a
top-k checkpoint, so after the score stops improving ``last.ckpt`` silently stays at the best step: a resume
would repeat steps and an export of "the last weights" would get older ones. This callback writes it after
every validation of a fit, through a temporary file so that a kill mid-write leaves the previous one intact.
"""

from __future__ import annotations

import os
from pathlib import Path

import lightning as L
from lightning.pytorch.trainer.states import TrainerFn


class SaveLastCheckpoint(L.Callback):
    """Write ``dirpath/last.ckpt`` after every validation while fitting (not during the sanity check)."""

    def __init__(self, dirpath: str | os.PathLike[str], filename: str = "last.ckpt") -> None:
        self.path = Path(dirpath) / filename

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or trainer.state.fn != TrainerFn.FITTING:
            return
        save_checkpoint(trainer, self.path)


def save_checkpoint(trainer: L.Trainer, path: Path) -> None:
    """``trainer.save_checkpoint`` (every rank calls it; rank 0 writes) to a temporary name, then a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    trainer.save_checkpoint(tmp)
    if trainer.is_global_zero:
        os.replace(tmp, path)
    trainer.strategy.barrier("r2c.save_last")
