"""Keep ``last.ckpt`` at the newest validated weights.

Lightning 2.6's ``ModelCheckpoint(save_last=True)`` writes ``last.ckpt`` only when the same validation also saved a
top-k checkpoint, so after the score stops improving ``last.ckpt`` silently stays at the best step: a resume
would repeat steps and an export of "the last weights" would get older ones. This callback writes it after
every validation of a fit, through a temporary file so that a kill mid-write leaves the previous one intact.
``check_resumable`` answers a damaged checkpoint given to ``--ckpt_path`` with one sentence.
"""

from __future__ import annotations

import os
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.trainer.states import TrainerFn

from r2c.errors import R2CError

# What Lightning needs to resume a fit (a weights-only export or another tool's file lacks some of these).
_RESUME_KEYS = ("state_dict", "global_step", "optimizer_states", "loops")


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


def check_resumable(path: Path) -> None:
    """Raise R2CError (one sentence naming ``path``) unless it is a readable Lightning training checkpoint.

    Loads the way Lightning will (``weights_only``), memory-mapped so that the tensors are not read: a truncated
    or damaged file then fails here with one sentence instead of a traceback deep inside ``trainer.fit``.
    """
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # truncated zip, damaged pickle, not a torch file at all: the same user error
        raise R2CError(
            f"cannot resume from {path}: it is not a readable checkpoint ({type(err).__name__}; truncated or "
            "damaged?); resume from another checkpoint (e.g. best.ckpt) or start without --ckpt_path."
        ) from None
    missing = [key for key in _RESUME_KEYS if not isinstance(checkpoint, dict) or key not in checkpoint]
    if missing:
        raise R2CError(
            f"cannot resume from {path}: it is not a training checkpoint of r2c train (it has no {missing[0]}); "
            "resume from its last.ckpt or best.ckpt, or start without --ckpt_path."
        )
