"""`r2c bench NAME`: benchmarks that print figures (never timed assertions in tests)."""

from __future__ import annotations

from collections.abc import Sequence

from r2c.cli import dispatch

BENCHES: dict[str, tuple[str, str]] = {
    "pairs": ("r2c.benchmarks.pairs", "decode-only vs build-pairs frames/s, 1 and 2 workers"),
    "models": ("r2c.benchmarks.models", "parameters, MACs and CPU latency of each NAFNet preset"),
    "train": ("r2c.benchmarks.train", "training images/s per preset; Lightning vs plain PyTorch step time"),
    "reproject": ("r2c.benchmarks.reproject", "RGB-D reprojection speed against a numpy baseline"),
    "restore": ("r2c.benchmarks.restore", "restoration latency, ONNX Runtime vs PyTorch eager"),
    "pipeline": ("r2c.benchmarks.pipeline", "the full robot step: re-render plus restore"),
    "etca": ("r2c.benchmarks.etca", "asynchronous-execution benchmark: ETCA against its baselines"),
    "pose": ("r2c.benchmarks.pose", "markerless camera pose against a shift set's ground truth"),
    "depth": ("r2c.benchmarks.depth", "re-render PSNR with clean, noisy and noisy + cleaned depth"),
    "resolution": ("r2c.benchmarks.resolution", "restore at the policy's size, or at the camera's and resize"),
}


def main(argv: Sequence[str]) -> int:
    return dispatch("r2c bench", BENCHES, argv)
