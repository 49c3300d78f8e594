"""`r2c demo`: the main job on the bundled example data, end to end and offline.

Stages (each one is the public command a user would run, called in-process):

1. ``r2c build-pairs`` on ``datasets/examples/libero-mini`` -> ``datasets/examples-pairs``
2. ``r2c train recipes/smoke.yaml`` -> ``checkpoints/demo-smoke`` (validation figures and a grid image)
3. ``r2c export onnx`` of the run's ``last.ckpt`` -> ``export/demo-smoke.onnx``
4. ``r2c eval datasets/examples/shifts-mini`` with the fresh model and with the shipped models
   ``export/r2c-{lite,fast,fast-mask,fast-ref}-libero.onnx`` -> tables and plots under ``outputs/demo/``
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from r2c.cli import COMMANDS, dispatch
from r2c.errors import R2CError

REPO_ROOT = Path(__file__).resolve().parents[1]
# The shipped models: r2c-lite and r2c-fast (0.1.0's image-only models), r2c-fast-mask (image-only, told where
# the holes are) and r2c-fast-ref (reference-guided; evaluated with the set's references), both of 0.2.0.
SHIPPED_MODELS = tuple(
    REPO_ROOT / "export" / f"{name}.onnx"
    for name in ("r2c-lite-libero", "r2c-fast-libero", "r2c-fast-mask-libero", "r2c-fast-ref-libero")
)


def _run(argv: list[str]) -> None:
    print(f"\n$ r2c {' '.join(argv)}", flush=True)
    code = dispatch("r2c", COMMANDS, argv)
    if code != 0:
        raise R2CError(f"'r2c {' '.join(argv)}' failed with exit status {code}.")


def _find_last_checkpoint(run_dir: Path) -> Path:
    found = sorted(run_dir.rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise R2CError(f"training finished but wrote no last.ckpt under {run_dir}.")
    return found[-1]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c demo", description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--dataset", type=Path, default=REPO_ROOT / "datasets/examples/libero-mini")
    parser.add_argument("--shifts", type=Path, default=REPO_ROOT / "datasets/examples/shifts-mini")
    parser.add_argument("--pairs", type=Path, default=REPO_ROOT / "datasets/examples-pairs")
    parser.add_argument("--run-dir", type=Path, default=REPO_ROOT / "checkpoints/demo-smoke")
    parser.add_argument("--onnx", type=Path, default=REPO_ROOT / "export/demo-smoke.onnx")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "outputs/demo", help="tables, plots and grids")
    parser.add_argument("--workers", type=int, default=2, help="build-pairs worker processes")
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    # Before a minute of building and training: inputs the later stages need must exist now.
    if not (args.dataset / "meta" / "info.json").is_file():
        raise R2CError(f"--dataset {args.dataset} is not a LeRobot dataset (it has no meta/info.json).")
    from r2c.evaluation.shiftset import ShiftSet

    ShiftSet(args.shifts)  # reads the manifest only: a missing or broken shift set is one sentence now
    if args.workers < 1:
        raise R2CError(f"--workers must be at least 1, got {args.workers}.")
    timings: dict[str, float] = {}

    def stage(name: str, fn: Callable[[], None]) -> None:
        start = time.perf_counter()
        fn()
        timings[name] = time.perf_counter() - start

    stage(
        "build-pairs",
        lambda: _run(
            ["build-pairs", "--root", str(args.dataset), "--out", str(args.pairs), "--seed", str(args.seed),
             "--workers", str(args.workers)]
        ),
    )
    stage(
        "train",
        lambda: _run(
            ["train", str(REPO_ROOT / "recipes/smoke.yaml"), f"--data.root={args.pairs}",
             f"--trainer.default_root_dir={args.run_dir}", f"--seed_everything={args.seed}"]
        ),
    )
    val_metrics = args.run_dir / "val_metrics.json"
    if val_metrics.is_file():
        print("\nvalidation figures of the smoke run:", json.dumps(json.loads(val_metrics.read_text()), indent=2))
    stage(
        "export",
        lambda: _run(["export", "onnx", str(_find_last_checkpoint(args.run_dir)), "--out", str(args.onnx)]),
    )
    models = [("demo-smoke", args.onnx)]
    models += [(path.stem, path) for path in SHIPPED_MODELS if path.is_file()]
    for name, model in models:
        stage(f"eval {name}", lambda m=model, n=name: _run(["eval", str(args.shifts), "--model", str(m),
                                                            "--out", str(args.out / f"eval-{n}"), "--no-table"]))
    from r2c.demo_summary import summary_table

    print(
        f"\nr2c demo: PSNR dB / SSIM against the nominal view on {args.shifts.name}, mean over its views and"
        " camera-shift families per displacement group (a reference-guided model with the scene's reference):\n"
    )
    print(summary_table([(name, args.out / f"eval-{name}") for name, _ in models]))
    print(
        "\nPer-family tables (summary.md, summary.csv), plots (metrics.png) and image grids (grids/):"
        f" {args.out}/eval-<model>/. The smoke model trained for a minute; the shipped models are the"
        " ones to compare."
    )
    print("stage times:", ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
    print(f"outputs: pairs {args.pairs}, run {args.run_dir}, model {args.onnx}, evaluation {args.out}")
    return 0
