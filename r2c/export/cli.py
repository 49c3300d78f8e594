"""`r2c export FORMAT`: export a trained checkpoint."""

from __future__ import annotations

from collections.abc import Sequence

from r2c.cli import dispatch

FORMATS: dict[str, tuple[str, str]] = {
    "onnx": ("r2c.export.onnx_export", "export to ONNX, verified against PyTorch, metadata embedded"),
    "optimize": ("r2c.export.optimize", "a faster graph of an exported model, verified against it (optionally int8)"),
    "policy": ("r2c.export.policy_export", "ship a lerobot-train policy (float16 weights, reference frames)"),
}


def main(argv: Sequence[str]) -> int:
    return dispatch("r2c export", FORMATS, argv)
