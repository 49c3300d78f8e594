"""`r2c bench pipeline`: the full robot step (reproject + restore) at the policy's view size, per stage.

A synthetic RGB-D scene (see ``r2c bench reproject``) is seen by a shifted camera and restored into the
training view with ``RestorePipeline.step``; the stage latencies come from the step's own timers.
Target for the lightweight preset (r2c-fast): re-render + restore at 224x224 under 30 ms median on a 2-core CPU.

    r2c bench pipeline [--onnx FILE | --preset r2c-fast] [--compare FILE] [--size 224] [--repeats 50]
                       [--threads 2] [--spinning] [--serial | --compare-serial] [--json FILE]

``--compare FILE`` times a second model in the same run, its steps interleaved with the first's, and prints the
ratio of the medians: on a loaded machine only such a same-run ratio compares two models fairly.
``--compare-serial`` times the compared model (the same one when ``--compare`` is not given) with every stage on
the calling thread, so the ratio is what running the independent stages beside each other gains.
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


def _pipeline(
    onnx: Path, size: int, threads: int, pose: str, spinning: bool = False, parallel: bool = True
) -> tuple[Any, np.ndarray, np.ndarray]:
    from r2c.runtime import Calibration, RestorePipeline, Restorer

    rgb, depth, k = synthetic_scene(size, size)
    restorer = Restorer(onnx, threads=threads, spinning=spinning)
    pipe = RestorePipeline(restorer, Calibration(k, k, POSES[pose], (size, size)), parallel=parallel)
    if "reference" in pipe.restorer.inputs:
        pipe.set_reference(rgb)  # the unshifted view stands in for a training-camera frame (same cost)
    for _ in range(3):
        pipe.step(rgb, depth)
    return pipe, rgb, depth


def run(
    onnx: Path,
    size: int,
    repeats: int,
    threads: int,
    pose: str,
    compare: Path | None = None,
    spinning: bool = False,
    parallel: bool = True,
    compare_parallel: bool | None = None,
) -> dict[str, Any]:
    """Median and p90 stage latencies (ms) of ``repeats`` pipeline steps; with ``compare``, the same for that
    model, its steps interleaved with ``onnx``'s, under ``"compare"`` (with ``"ratio"``: compare / onnx medians).
    ``compare_parallel``: the compared pipeline's ``parallel`` (None = ``parallel``)."""
    models = [onnx] if compare is None else [onnx, compare]
    modes = [parallel, parallel if compare_parallel is None else compare_parallel]
    runs = [_pipeline(m, size, threads, pose, spinning, p) for m, p in zip(models, modes, strict=False)]
    stages: list[dict[str, list[float]]] = [{"reproject": [], "restore": [], "total": []} for _ in models]
    for _ in range(repeats):
        for (pipe, rgb, depth), times in zip(runs, stages, strict=True):
            for name, ms in pipe.step(rgb, depth).latency_ms.items():
                times[name].append(ms)
    results = []
    for model, (pipe, _, _), times in zip(models, runs, stages, strict=True):
        results.append({
            "model": str(model.name),
            "preset": pipe.restorer.info.preset,
            "precision": pipe.restorer.info.precision,
            "provider": pipe.restorer.provider,
            "inputs": list(pipe.restorer.inputs),
            "size": size,
            "pose": pose,
            "threads": threads,
            "spinning": spinning,
            "parallel": bool(pipe.parallel),
            "stages": {
                name: {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90))}
                for name, v in times.items()
            },
        })  # fmt: skip
    result = results[0]
    if compare is not None:
        result["compare"] = results[1]
        result["ratio"] = {
            name: results[1]["stages"][name]["median_ms"] / max(t["median_ms"], 1e-9)
            for name, t in result["stages"].items()
        }
    return result


def _print(result: dict[str, Any]) -> None:
    print(
        f"{result['model']} ({result['preset']}, {result['precision']}) at {result['size']}x{result['size']}, "
        f"pose '{result['pose']}', {result['threads']} ORT threads"
        f"{' (spinning)' if result['spinning'] else ''}{'' if result.get('parallel', True) else ', serial'}, "
        f"{result['provider']}:"
    )
    for name, t in result["stages"].items():
        print(f"  {name:>9}: median {t['median_ms']:6.1f} ms   p90 {t['p90_ms']:6.1f} ms")


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench pipeline", description=__doc__.split("\n\n")[0])
    parser.add_argument("--onnx", type=Path, help="exported model (default: --preset with random weights)")
    parser.add_argument("--preset", default="r2c-fast", help="preset to export when --onnx is not given")
    parser.add_argument("--compare", type=Path, help="a second model, timed in the same run (steps interleaved)")
    parser.add_argument("--size", type=int, default=224, help="square view size in pixels (default 224)")
    parser.add_argument("--pose", choices=sorted(POSES), default="shift")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2, help="ONNX Runtime intra-op threads (default 2)")
    parser.add_argument(
        "--spinning",
        action="store_true",
        help="ORT's worker threads busy-wait when idle (its default; Restorer(spinning=True)) instead of sleeping",
    )
    serial = parser.add_mutually_exclusive_group()
    serial.add_argument(
        "--serial",
        action="store_true",
        help="run every stage on the calling thread (RestorePipeline(parallel=False)) instead of overlapping the "
        "independent ones on a second thread",
    )
    serial.add_argument(
        "--compare-serial",
        action="store_true",
        help="time the --compare model (default: the same model) with every stage on the calling thread",
    )
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    if args.size < 8 or args.repeats < 1 or args.threads < 1:
        raise R2CError("--size must be >= 8 and --repeats, --threads positive.")
    for path, flag in ((args.onnx, "--onnx"), (args.compare, "--compare")):
        if path is not None and not path.is_file():
            raise R2CError(f"{flag} {path} is not a file; give an .onnx model (r2c export onnx writes one).")
    def timed(model: Path) -> dict[str, Any]:
        compare = args.compare or (model if args.compare_serial else None)
        other = False if args.compare_serial else None
        return run(model, args.size, args.repeats, args.threads, args.pose, compare, args.spinning, not args.serial,
                   other)  # fmt: skip

    if args.onnx is not None:
        result = timed(args.onnx)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            result = timed(_model(args.preset, Path(tmp)))
    _print(result)
    if "compare" in result:
        _print(result["compare"])
        ratios = ", ".join(f"{name} {r:.2f}" for name, r in result["ratio"].items())
        print(f"ratio of medians ({result['compare']['model']} / {result['model']}, same run): {ratios}")
    if args.json:
        atomic_write_json(args.json, result)
    return 0
