"""Keep ``last.ckpt`` at the newest validated weights.

Lightning 2.6's ``ModelCheckpoint(save_last=True)`` writes ``last.ckpt`` only when the same validation also saved a
top-k checkpoint, so after the score stops improving ``last.ckpt`` silently stays at the best step: a resume
would repeat steps and an export of "the last weights" would get older ones. This callback writes it after
every validation of a fit, through a temporary file so that a kill mid-write leaves the previous one intact.
``check_resumable`` answers a damaged checkpoint given to ``--ckpt_path`` with one sentence. ``AtomicCheckpointIO``
writes every checkpoint (best.ckpt too) beside its target and renames it into place.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.trainer.states import TrainerFn

from r2c.atomic import atomic_write_bytes, write_error
from r2c.errors import R2CError

# What Lightning needs to resume a fit (a weights-only export or another tool's file lacks some of these).
_RESUME_KEYS = ("state_dict", "global_step", "optimizer_states", "loops")


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's TorchCheckpointIO with a write that a full disk cannot half-do.

    Lightning 2.6 writes a checkpoint to a temporary file in the system's temp folder and moves it into place;
    where that folder is on another file system the move is a copy over the old file, so a full disk truncates
    best.ckpt and leaves the temporary file behind. Here the temporary file lies beside the target and is renamed
    (r2c.atomic), so the old checkpoint stays whole, and a failure names the checkpoint.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError("storage_options is not supported by r2c's AtomicCheckpointIO.")
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        atomic_write_bytes(path, buffer.getvalue())


class SaveLastCheckpoint(L.Callback):
    """Write ``dirpath/last.ckpt`` after every validation while fitting (not during the sanity check)."""

    def __init__(self, dirpath: str | os.PathLike[str], filename: str = "last.ckpt") -> None:
        self.path = Path(dirpath) / filename

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or trainer.state.fn != TrainerFn.FITTING:
            return
        save_checkpoint(trainer, self.path)


def save_checkpoint(trainer: L.Trainer, path: Path) -> None:
    """``trainer.save_checkpoint`` (every rank calls it; rank 0 writes) to a temporary name, then a rename.

    A failed write (full or read-only disk) removes the temporary file, leaves ``path`` as it was and raises
    R2CError naming ``path``: a traceback deep in Lightning and a ``.last.ckpt.tmp`` the size of the disk's
    remaining space help nobody.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        trainer.save_checkpoint(tmp)
        if trainer.is_global_zero:
            os.replace(tmp, path)
    except OSError as err:
        if trainer.is_global_zero:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
        raise write_error(path, err) from err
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
