"""`r2c bench train`: training images/s per preset at 256x256 crops, and Lightning's step time against a plain loop.

Both loops train the same network with the same objective (Charbonnier + colour loss; no VGG), AdamW, gradient-norm
clipping at 0.01 and a per-step cosine schedule, on the same in-memory uint8 batches (no PNG decoding, so the
figure is the training compute, not the loader). The Lightning side is ``R2CModule`` under a ``Trainer`` with logging,
checkpointing and validation off; the plain side is a hand-written PyTorch loop. A step's time is the interval
between the starts of consecutive steps, so it includes everything either loop does between two batches.
The two are run alternately ``--repeats`` times; the figure is the median over all timed steps. Both wall time and
this process's CPU time are recorded: on a machine shared with other jobs, wall time swings with their load while
CPU time (use ``--threads 1`` so no thread spins waiting for a busy core) still compares the two loops fairly.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from collections.abc import Sequence
from typing import Any

import torch
from torch.utils.data import DataLoader, Dataset

from r2c.atomic import atomic_write_json, check_output_file
from r2c.benchmarks.models import check_presets
from r2c.errors import R2CError
from r2c.losses import R2CLoss
from r2c.model import build_nafnet

DEFAULT_PRESETS = ("r2c-tiny", "r2c-lite", "r2c-small")


class RandomCrops(Dataset):
    """``count`` fixed random uint8 crops (3, size, size) with targets, as the datamodule yields them."""

    def __init__(self, count: int, size: int, seed: int = 0) -> None:
        gen = torch.Generator().manual_seed(seed)
        self.inputs = torch.randint(0, 256, (count, 3, size, size), dtype=torch.uint8, generator=gen)
        self.targets = torch.randint(0, 256, (count, 3, size, size), dtype=torch.uint8, generator=gen)

    def __len__(self) -> int:
        return len(self.inputs)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return {"input": self.inputs[i], "target": self.targets[i], "mask": torch.zeros(1, 1, 1, dtype=torch.bool),
                "index": i}


def _loader(size: int, batch: int, steps: int) -> DataLoader:
    return DataLoader(RandomCrops(batch * min(steps, 8), size), batch_size=batch, shuffle=True, drop_last=True,
                      num_workers=0)


def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _intervals(stamps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """(wall s, CPU s) between consecutive stamps."""
    return [(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(stamps)]


def plain_step_times(preset: str, size: int, batch: int, steps: int) -> list[tuple[float, float]]:
    """(wall, CPU) seconds per step of a hand-written loop (R2CModule.training_step's maths, same clipping)."""
    torch.manual_seed(0)
    net = build_nafnet(preset).train()
    criterion = R2CLoss(lambda_per=0.0, lambda_col=0.5, lambda_pix=1.0, rho=0.5)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, betas=(0.9, 0.9), weight_decay=0.0)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=1e-7)
    stamps, done = [], 0
    while done < steps:
        for b in _loader(size, batch, steps):
            stamps.append(_now())
            x, y = b["input"].float() / 255.0, b["target"].float() / 255.0
            loss = criterion(net(x), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 0.01)
            opt.step()
            sched.step()
            done += 1
            if done == steps:
                break
    stamps.append(_now())
    return _intervals(stamps)


def lightning_step_times(preset: str, size: int, batch: int, steps: int) -> list[tuple[float, float]]:
    """(wall, CPU) seconds per step of R2CModule under a Trainer (CPU, fp32, no logger/checkpoints/validation)."""
    import lightning as L

    from r2c.train.module import R2CModule

    class Stamps(L.Callback):
        def __init__(self) -> None:
            self.stamps: list[tuple[float, float]] = []

        def on_train_batch_start(self, *args: Any) -> None:
            self.stamps.append(_now())

        def on_train_end(self, *args: Any) -> None:
            self.stamps.append(_now())

    torch.manual_seed(0)
    stamps = Stamps()
    module = R2CModule(net=preset, lambda_per=0.0)
    trainer = L.Trainer(
        accelerator="cpu", devices=1, max_steps=steps, logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0,
        gradient_clip_val=0.01, gradient_clip_algorithm="norm", callbacks=[stamps],
    )
    trainer.fit(module, train_dataloaders=_loader(size, batch, steps))
    return _intervals(stamps.stamps)


def measure(presets: Sequence[str], size: int, batch: int, steps: int, warmup: int, repeats: int
            ) -> dict[str, dict[str, Any]]:
    results: dict[str, dict[str, Any]] = {}
    for name in presets:
        plain: list[tuple[float, float]] = []
        light: list[tuple[float, float]] = []
        for _ in range(repeats):
            plain += plain_step_times(name, size, batch, steps + warmup)[warmup:]
            light += lightning_step_times(name, size, batch, steps + warmup)[warmup:]
        p, q = (statistics.median(t[0] for t in plain), statistics.median(t[0] for t in light))
        pc, qc = (statistics.median(t[1] for t in plain), statistics.median(t[1] for t in light))
        results[name] = {
            "plain_ms": p * 1e3, "lightning_ms": q * 1e3, "overhead_pct": (q - p) / p * 100.0,
            "plain_cpu_ms": pc * 1e3, "lightning_cpu_ms": qc * 1e3, "cpu_overhead_pct": (qc - pc) / pc * 100.0,
            "images_per_s": batch / q, "plain_images_per_s": batch / p, "timed_steps": len(plain),
        }
    return results


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=list(DEFAULT_PRESETS),
                        help=f"presets to train (default: {' '.join(DEFAULT_PRESETS)})")
    parser.add_argument("--crop", type=int, default=256, help="square crop side in pixels (default 256)")
    parser.add_argument("--batch", type=int, default=4, help="batch size (default 4)")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per run (default 8)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps at the start of each run (default 2)")
    parser.add_argument("--repeats", type=int, default=2, help="alternating plain/Lightning runs (default 2)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    check_presets(args.presets)
    if args.crop < 16 or args.batch < 1 or args.steps < 1 or args.warmup < 0 or args.repeats < 1:
        raise R2CError("--crop must be >= 16, --batch, --steps and --repeats >= 1 and --warmup >= 0.")
    if args.threads:
        torch.set_num_threads(args.threads)
    results = measure(args.presets, args.crop, args.batch, args.steps, args.warmup, args.repeats)
    print(f"training on the CPU: torch {torch.__version__}, {torch.get_num_threads()} threads, fp32, "
          f"batch {args.batch}, {args.crop}x{args.crop} crops, median of {args.steps}x{args.repeats} steps")
    print(f"{'':<10} {'':>9} {'wall ms/step':^32} {'CPU ms/step':^32}")
    print(f"{'preset':<10} {'images/s':>9} {'Lightning':>10} {'plain':>10} {'overhead':>10} "
          f"{'Lightning':>10} {'plain':>10} {'overhead':>10}")
    for name, r in results.items():
        print(f"{name:<10} {r['images_per_s']:>9.2f} {r['lightning_ms']:>10.1f} {r['plain_ms']:>10.1f} "
              f"{r['overhead_pct']:>+9.1f}% {r['lightning_cpu_ms']:>10.1f} {r['plain_cpu_ms']:>10.1f} "
              f"{r['cpu_overhead_pct']:>+9.1f}%")
    if args.json:
        atomic_write_json(args.json, {"threads": torch.get_num_threads(), "torch": torch.__version__,
                                      "crop": args.crop, "batch": args.batch, "steps": args.steps,
                                      "repeats": args.repeats, "presets": results})
    return 0
