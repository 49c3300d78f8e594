"""Two-process DDP on the CPU (gloo) through `r2c train`: the processes train on different samples.

The test runs this file as a script (``python tests/test_ddp.py OUT STORE``): Lightning's DDP launcher re-runs
the same command for rank 1, exactly as it re-runs ``r2c train`` for a user, and each rank records the pair
indices of its training batches.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from lightning.pytorch import Callback

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


class RecordSamples(Callback):
    """Write ``OUT/seen_rank<R>.json``: [[epoch, pair index], ...] of every training sample this rank used."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.seen: list[list[int]] = []

    def on_train_batch_start(self, trainer: Any, pl_module: Any, batch: Any, batch_idx: int) -> None:
        self.seen += [[trainer.current_epoch, int(i)] for i in batch["index"]]

    def on_train_end(self, trainer: Any, pl_module: Any) -> None:
        (self.out / f"seen_rank{trainer.global_rank}.json").write_text(json.dumps(
            {"world_size": trainer.world_size, "seen": self.seen}))


def _worker(out: Path, store: Path) -> None:
    from r2c.train.cli import run

    run([str(REPO / "recipes" / "smoke.yaml"), f"--data.root={store}", f"--trainer.default_root_dir={out / 'run'}",
         "--trainer.accelerator=cpu", "--trainer.devices=2", "--trainer.strategy=ddp", "--trainer.max_steps=4",
         "--trainer.val_check_interval=2", "--data.crop_size=32", "--data.batch_size=2", "--data.num_workers=0",
         "--log=csv"], extra_callbacks=[RecordSamples(out)])


def test_two_process_ddp_sees_different_samples(tmp_path: Path) -> None:
    from test_train import make_pair_store

    store = make_pair_store(tmp_path / "store", episodes=3, frames=6, size=(32, 40))
    out = tmp_path / "out"
    out.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), str(out), str(store)], env=env,
                          capture_output=True, text=True, timeout=240, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [json.loads((out / f"seen_rank{r}.json").read_text()) for r in (0, 1)]
    assert all(r["world_size"] == 2 for r in ranks)
    seen = [{tuple(s) for s in r["seen"]} for r in ranks]
    # 4 steps of batch 2 on each rank, each epoch's samples split between the ranks with no overlap.
    assert all(len(r["seen"]) == 8 for r in ranks)
    assert not seen[0] & seen[1]
    metrics = json.loads((out / "run" / "val_metrics.json").read_text())
    assert metrics["step"] == 4 and metrics["num_val_images"] == 6  # val frames split over ranks, summed back
    assert (out / "run" / "last.ckpt").is_file() and (out / "run" / "best.ckpt").is_file()


if __name__ == "__main__":
    _worker(Path(sys.argv[1]), Path(sys.argv[2]))
