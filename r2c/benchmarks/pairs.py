"""`r2c bench pairs`: what building pairs costs next to decoding the frames alone, with 1 and 2 workers.

Figures, each the best of ``--repeat`` runs:
- decode: reading the sampled frames of every episode the way build-pairs does (LeRobot's
  ``decode_video_frames`` with PyAV, or the parquet PNGs, plus the resize), in one process;
- build, N workers: ``build_pairs`` into a fresh store; frames per second of work once the workers run
  (``BuildReport.frames_per_s``) and end to end (dataset opening and worker start-up included);
- CPU milliseconds per frame of both, which other jobs on the machine disturb far less than wall time.
Targets (issue 2): building costs at most 2x decoding alone; 2 workers give at least 1.6x of one.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from r2c.atomic import atomic_write_json, check_output_file
from r2c.data.build_pairs import BuildConfig, build_pairs, cpu_count
from r2c.data.build_pairs_cli import DEFAULT_ROOT
from r2c.data.build_runner import single_threaded
from r2c.data.lerobot_source import open_source, read_frames, sample_frame_indices


def decode_only(
    repo_id: str | None,
    root: str | None,
    camera: str | None,
    size: tuple[int, int] | None,
    stride: int,
    max_frames: int | None,
) -> tuple[int, float, float]:
    """Read every sampled frame of every episode (no degradation, no writes): (frames, wall s, CPU s)."""
    source = open_source(repo_id, root)
    cam = source.resolve_camera(camera)
    with single_threaded():  # as in a build worker
        started, cpu_started = time.perf_counter(), time.process_time()
        frames = 0
        for episode in source.episode_indices:
            indices = sample_frame_indices(source.episode_length(episode), stride, max_frames)
            for _ in read_frames(source.episode_source(episode, cam), indices, size):
                frames += 1
        return frames, time.perf_counter() - started, time.process_time() - cpu_started


def _build_once(config: BuildConfig) -> dict[str, float]:
    scratch = Path(tempfile.mkdtemp(prefix="r2c-bench-pairs-"))
    try:
        report = build_pairs(replace(config, out=scratch / "store"))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return {
        "fps": report.frames_per_s,
        "end_to_end_fps": report.frames / report.seconds,
        "cpu_ms_per_frame": 1000 * report.cpu_seconds / max(report.frames, 1),
        "work_s": report.work_seconds,
        "startup_s": report.startup_seconds,
        "total_s": report.seconds,
    }


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench pairs", description=__doc__.split("\n\n")[0])
    parser.add_argument("--repo-id")
    parser.add_argument("--root", help="dataset folder (default: the bundled example datasets/examples/libero-mini)")
    parser.add_argument("--camera")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"))
    parser.add_argument("--stride", type=int, default=1)
    parser.add_argument("--max-frames", type=int)
    parser.add_argument("--degradation", default="appendix", choices=("appendix", "geometric", "mix"))
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to time (1 2)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per figure; the best is kept (3)")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    root = args.root if (args.root or args.repo_id) else DEFAULT_ROOT
    size = (int(args.size[0]), int(args.size[1])) if args.size else None
    repeat = max(1, args.repeat)

    # One untimed pass warms the page cache and the imports.
    decode_only(args.repo_id, root, args.camera, size, args.stride, args.max_frames)
    runs = [decode_only(args.repo_id, root, args.camera, size, args.stride, args.max_frames) for _ in range(repeat)]
    frames = runs[0][0]
    results: dict[str, Any] = {
        "dataset": args.repo_id or str(root),
        "size": list(size) if size else "native",
        "degradation": args.degradation,
        "cpus": cpu_count(),
        "frames": frames,
        "decode_fps": frames / min(r[1] for r in runs),
        "decode_cpu_ms_per_frame": 1000 * min(r[2] for r in runs) / max(frames, 1),
        "build": {},
    }
    base = BuildConfig(
        out=Path("unused"),
        repo_id=args.repo_id,
        root=root,
        camera=args.camera,
        stride=args.stride,
        max_frames=args.max_frames,
        size=size,
        degradation=args.degradation,
        progress=False,
    )
    for workers in args.workers:
        config = replace(base, workers=workers)
        trials = [_build_once(config) for _ in range(repeat)]
        best = max(trials, key=lambda t: t["fps"])
        best["cpu_ms_per_frame"] = min(t["cpu_ms_per_frame"] for t in trials)
        results["build"][str(workers)] = best

    lines = [
        f"dataset {results['dataset']} ({results['size']}, {args.degradation}): {frames} frames, "
        f"{results['cpus']} CPUs; best of {repeat} runs, other load on the machine included",
        f"decode only          {results['decode_fps']:8.1f} frames/s   "
        f"{results['decode_cpu_ms_per_frame']:6.2f} CPU ms/frame",
    ]
    for workers, row in results["build"].items():
        lines.append(
            f"build, {workers} worker(s)  {row['fps']:8.1f} frames/s   {row['cpu_ms_per_frame']:6.2f} CPU ms/frame   "
            f"end to end {row['end_to_end_fps']:.1f} frames/s (start-up {row['startup_s']:.1f} s)"
        )
    one, two = results["build"].get("1"), results["build"].get("2")
    if one:
        results["build_cost_vs_decode"] = results["decode_fps"] / one["fps"]
        results["build_cpu_vs_decode"] = one["cpu_ms_per_frame"] / results["decode_cpu_ms_per_frame"]
        lines.append(
            f"build cost / decode cost: {results['build_cost_vs_decode']:.2f}x wall, "
            f"{results['build_cpu_vs_decode']:.2f}x CPU   (target <= 2x)"
        )
    if one and two:
        results["speedup_2_workers"] = two["fps"] / one["fps"]
        lines.append(f"2 workers / 1 worker: {results['speedup_2_workers']:.2f}x   (target >= 1.6x)")
    print("\n".join(lines))
    if args.json:
        atomic_write_json(args.json, results)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
