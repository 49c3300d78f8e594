"""`r2c bench pipeline`: the full robot step (reproject + restore) at the policy's view size, per stage.

A synthetic RGB-D scene (see ``r2c bench reproject``) is seen by a shifted camera and restored into the
training view with ``RestorePipeline.step``; the stage latencies come from the step's own timers.
Target for the lightweight preset (r2c-fast): re-render + restore at 224x224 under 30 ms median on a 2-core CPU.

    r2c bench pipeline [--onnx FILE | --preset r2c-fast] [--size 224] [--repeats 50] [--threads 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.benchmarks.reproject import POSES, synthetic_scene
from r2c.errors import R2CError


def _model(preset: str, workdir: Path) -> Path:
    import torch

    from r2c.export.onnx_export import export_network
    from r2c.model import build_nafnet

    torch.manual_seed(0)
    net = build_nafnet(preset).eval()
    path = workdir / f"{preset}.onnx"
    export_network(net, path)
    return path


def run(onnx: Path, size: int, repeats: int, threads: int, pose: str) -> dict[str, Any]:
    from r2c.runtime import Calibration, RestorePipeline

    rgb, depth, k = synthetic_scene(size, size)
    pipe = RestorePipeline(onnx, Calibration(k, k, POSES[pose], (size, size)), threads=threads)
    if "reference" in pipe.restorer.inputs:
        pipe.set_reference(rgb)  # the unshifted view stands in for a training-camera frame (same cost)
    for _ in range(3):
        pipe.step(rgb, depth)
    stages: dict[str, list[float]] = {"reproject": [], "restore": [], "total": []}
    for _ in range(repeats):
        result = pipe.step(rgb, depth)
        for name, ms in result.latency_ms.items():
            stages[name].append(ms)
    return {
        "model": str(onnx.name),
        "preset": pipe.restorer.info.preset,
        "inputs": list(pipe.restorer.inputs),
        "size": size,
        "pose": pose,
        "threads": threads,
        "stages": {
            name: {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90))}
            for name, v in stages.items()
        },
    }


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench pipeline", description=__doc__.split("\n\n")[0])
    parser.add_argument("--onnx", type=Path, help="exported model (default: --preset with random weights)")
    parser.add_argument("--preset", default="r2c-fast", help="preset to export when --onnx is not given")
    parser.add_argument("--size", type=int, default=224, help="square view size in pixels (default 224)")
    parser.add_argument("--pose", choices=sorted(POSES), default="shift")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2, help="ONNX Runtime intra-op threads (default 2)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    if args.size < 8 or args.repeats < 1 or args.threads < 1:
        raise R2CError("--size must be >= 8 and --repeats, --threads positive.")
    if args.onnx is not None:
        result = run(args.onnx, args.size, args.repeats, args.threads, args.pose)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            result = run(_model(args.preset, Path(tmp)), args.size, args.repeats, args.threads, args.pose)
    print(f"{result['preset']} at {args.size}x{args.size}, pose '{args.pose}', {args.threads} ORT threads:")
    for name, t in result["stages"].items():
        print(f"  {name:>9}: median {t['median_ms']:6.1f} ms   p90 {t['p90_ms']:6.1f} ms")
    if args.json:
        atomic_write_json(args.json, result)
    return 0
