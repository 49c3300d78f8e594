"""`r2c bench restore`: restoration latency per NAFNet preset, ONNX Runtime against PyTorch eager, on the CPU.

Each preset is built with random weights (latency does not depend on them), exported with
``r2c.export.onnx_export.export_network`` (so the graph is the verified one the runtime ships) and timed on
uint8 images through ``Restorer.restore`` (including the uint8 <-> float conversions), next to
``torch.no_grad()`` eager PyTorch on the same float tensor. Threads: ``--threads`` for both (default 2).

    r2c bench restore [--presets r2c-tiny r2c-fast r2c-fast-l r2c-lite r2c-small] [--sizes 224 256]
                      [--repeats 20] [--onnx FILE] [--threads N] [--json FILE]
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.benchmarks.reproject import time_ms
from r2c.errors import R2CError


def bench_preset(preset: str, sizes: Sequence[int], repeats: int, threads: int, workdir: Path) -> dict[str, Any]:
    import torch

    from r2c.export.onnx_export import export_network
    from r2c.model import PRESETS, build_nafnet
    from r2c.runtime import Restorer

    if preset not in PRESETS:
        raise R2CError(f"unknown preset '{preset}'; choose from {', '.join(PRESETS)}.")
    torch.manual_seed(0)
    net = build_nafnet(preset).eval()
    with torch.no_grad():  # non-zero residual branches, like a trained network
        for name, p in net.named_parameters():
            if name.endswith(("beta", "gamma")):
                p.normal_(0.0, 0.1)
    path = workdir / f"{preset}.onnx"
    export_network(net, path)
    restorer = Restorer(path, threads=threads)
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"params_m": sum(p.numel() for p in net.parameters()) / 1e6, "sizes": {}}
    for s in sizes:
        image = rng.integers(0, 256, (s, s, 3), dtype=np.uint8)
        x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0

        def eager(x: torch.Tensor = x) -> None:
            with torch.no_grad():
                net(x)

        out["sizes"][str(s)] = {
            "onnxruntime": time_ms(lambda im=image: restorer.restore(im), repeats),
            "torch_eager": time_ms(eager, repeats),
        }
    return out


def bench_file(path: Path, sizes: Sequence[int], repeats: int, threads: int) -> dict[str, Any]:
    from r2c.runtime import Restorer

    restorer = Restorer(path, threads=threads)
    rng = np.random.default_rng(0)
    sizes_out = {}
    for s in sizes:
        image = rng.integers(0, 256, (s, s, 3), dtype=np.uint8)
        sizes_out[str(s)] = {"onnxruntime": time_ms(lambda im=image: restorer.restore(im), repeats)}
    return {"preset": restorer.info.preset, "sizes": sizes_out}


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench restore", description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", nargs="+", default=["r2c-tiny", "r2c-fast", "r2c-fast-l", "r2c-lite", "r2c-small"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[224, 256], help="square sizes in pixels")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2, help="ORT intra-op and torch threads (default 2)")
    parser.add_argument("--onnx", type=Path, help="time this exported model (ORT only) instead of the presets")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    if args.threads < 1 or args.repeats < 1:
        raise R2CError("--threads and --repeats must be positive.")
    results: dict[str, Any] = {"threads": args.threads, "models": {}}
    if args.onnx:
        results["models"][str(args.onnx)] = bench_file(args.onnx, args.sizes, args.repeats, args.threads)
    else:
        import torch

        torch.set_num_threads(args.threads)
        with tempfile.TemporaryDirectory() as tmp:
            for preset in args.presets:
                results["models"][preset] = bench_preset(preset, args.sizes, args.repeats, args.threads, Path(tmp))
    print(f"{'model':>24} {'size':>5} {'ORT median':>11} {'ORT p90':>8} {'eager median':>13} {'eager p90':>10}")
    for name, model in results["models"].items():
        for size, t in model["sizes"].items():
            ort, eager = t["onnxruntime"], t.get("torch_eager")
            tail = f"{eager['median_ms']:13.1f} {eager['p90_ms']:10.1f}" if eager else f"{'-':>13} {'-':>10}"
            print(f"{name:>24} {size:>5} {ort['median_ms']:11.1f} {ort['p90_ms']:8.1f} {tail}")
    print(f"(milliseconds per image, uint8 in/out for ORT; {args.threads} threads)")
    if args.json:
        atomic_write_json(args.json, results)
    return 0
