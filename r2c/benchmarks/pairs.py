"""`r2c bench pairs`: what building pairs costs next to decoding the frames alone, with 1 and 2 workers.

Figures (frames per second, the machine's other load included):
- decode: reading the sampled frames of every episode the way build-pairs does (LeRobot's
  ``decode_video_frames`` with PyAV, or the parquet PNGs, plus the resize), in one process;
- build, N workers: ``build_pairs`` into a fresh store, frames per second of work once the workers run
  (``BuildReport.frames_per_s``), and end to end (dataset opening and worker start-up included).
Targets (issue 2): building costs at most 2x decoding alone; 2 workers give at least 1.6x of one.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from r2c.atomic import atomic_write_json
from r2c.data.build_pairs import BuildConfig, build_pairs, cpu_count, single_threaded
from r2c.data.build_pairs_cli import DEFAULT_ROOT
from r2c.data.lerobot_source import open_source, read_frames, sample_frame_indices


def decode_only(
    repo_id: str | None, root: str | None, camera: str | None, size, stride: int, max_frames
) -> tuple[int, float]:
    """Frames read and seconds taken to read every sampled frame of every episode (no degradation, no writes)."""
    source = open_source(repo_id, root)
    cam = source.resolve_camera(camera)
    with single_threaded():  # as in a build worker
        started = time.perf_counter()
        frames = 0
        for episode in source.episode_indices:
            indices = sample_frame_indices(source.episode_length(episode), stride, max_frames)
            for _ in read_frames(source.episode_source(episode, cam), indices, size):
                frames += 1
        return frames, time.perf_counter() - started


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench pairs", description=__doc__.split("\n\n")[0])
    parser.add_argument("--repo-id")
    parser.add_argument("--root", help=f"dataset folder (default {DEFAULT_ROOT})")
    parser.add_argument("--camera")
    parser.add_argument("--size", type=int, nargs=2, metavar=("H", "W"))
    parser.add_argument("--stride", type=int, default=1)
    parser.add_argument("--max-frames", type=int)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to time (1 2)")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    root = args.root if (args.root or args.repo_id) else DEFAULT_ROOT
    size = tuple(args.size) if args.size else None

    # Warm the page cache and the imports once, so the first timed pass is not penalised.
    decode_only(args.repo_id, root, args.camera, size, args.stride, args.max_frames)
    frames, seconds = decode_only(args.repo_id, root, args.camera, size, args.stride, args.max_frames)
    results: dict = {
        "dataset": args.repo_id or str(root),
        "cpus": cpu_count(),
        "frames": frames,
        "decode_fps": frames / seconds,
        "build": {},
    }
    for workers in args.workers:
        scratch = Path(tempfile.mkdtemp(prefix="r2c-bench-pairs-"))
        try:
            config = BuildConfig(
                out=scratch / "store",
                repo_id=args.repo_id,
                root=root,
                camera=args.camera,
                stride=args.stride,
                max_frames=args.max_frames,
                size=size,
                workers=workers,
                progress=False,
            )
            report = build_pairs(config)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        results["build"][str(workers)] = {
            "fps": report.frames_per_s,
            "end_to_end_fps": report.frames / report.seconds,
            "work_s": report.work_seconds,
            "startup_s": report.startup_seconds,
            "total_s": report.seconds,
        }
    one = results["build"].get("1")
    lines = [
        f"dataset {results['dataset']}: {frames} frames, {results['cpus']} CPUs (other load on the machine included)",
        f"decode only           {results['decode_fps']:8.1f} frames/s",
    ]
    for workers, row in results["build"].items():
        lines.append(
            f"build, {workers} worker(s) {row['fps']:8.1f} frames/s of work, {row['end_to_end_fps']:6.1f} end to end "
            f"(start-up {row['startup_s']:.1f} s, total {row['total_s']:.1f} s)"
        )
    if one:
        results["build_cost_vs_decode"] = results["decode_fps"] / one["fps"]
        lines.append(f"build cost / decode cost (1 worker): {results['build_cost_vs_decode']:.2f}x   (target <= 2x)")
        two = results["build"].get("2")
        if two:
            results["speedup_2_workers"] = two["fps"] / one["fps"]
            lines.append(f"2 workers / 1 worker: {results['speedup_2_workers']:.2f}x   (target >= 1.6x)")
    print("\n".join(lines))
    if args.json:
        atomic_write_json(args.json, results)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
