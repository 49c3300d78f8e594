"""`r2c bench models`: parameters, MACs at 224x224 and 256x256, and CPU latency of each NAFNet preset.

MACs count the convolutions (``torch.utils.flop_counter``, FLOPs / 2), which is where NAFNet's compute is; counters
that also add normalisation and element-wise ops (ptflops) report about 1% more (16.25 G for SIDD width 32).
Latency: batch 1, fp32, PyTorch eager, ``torch.inference_mode``, median of ``--runs`` after one warm-up.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from r2c.atomic import atomic_write_json, check_output_file
from r2c.errors import R2CError
from r2c.model import PRESETS, build_nafnet


def count_macs(model: torch.nn.Module, size: int) -> int:
    """Multiply-accumulates of one forward pass on a (1, 3, size, size) input."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(torch.zeros(1, 3, size, size))
    return int(counter.get_total_flops() // 2)


def latency_ms(model: torch.nn.Module, size: int, runs: int) -> float:
    """Median wall time in ms of a batch-1 forward pass at size x size."""
    x = torch.rand(1, 3, size, size)
    times = []
    with torch.inference_mode():
        model(x)  # warm-up (allocator, kernels)
        for _ in range(runs):
            start = time.perf_counter()
            model(x)
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def measure(presets: Sequence[str], size: int, runs: int) -> dict[str, dict[str, Any]]:
    results: dict[str, dict[str, Any]] = {}
    for name in presets:
        model = build_nafnet(name).eval()
        results[name] = {
            "params_m": sum(p.numel() for p in model.parameters()) / 1e6,
            "gmacs_224": count_macs(model, 224) / 1e9,
            "gmacs_256": count_macs(model, 256) / 1e9,
            f"cpu_ms_{size}": latency_ms(model, size, runs),
            "config": PRESETS[name].to_dict(),
        }
    return results


def check_presets(names: Sequence[str]) -> None:
    """Refuse preset names that ``r2c.model.PRESETS`` does not hold, listing the valid ones."""
    unknown = [p for p in names if p not in PRESETS]
    if unknown:
        raise R2CError(f"unknown preset(s) {', '.join(unknown)}; choose from: {', '.join(PRESETS)}.")


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench models", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), help="presets to measure (default: all)")
    parser.add_argument("--size", type=int, default=256, help="latency input size (default 256)")
    parser.add_argument("--runs", type=int, default=5, help="timed runs per preset (default 5)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    check_presets(args.presets)
    if args.size < 16 or args.runs < 1:
        raise R2CError("--size must be at least 16 and --runs at least 1.")
    if args.threads:
        torch.set_num_threads(args.threads)
    results = measure(args.presets, args.size, args.runs)
    print(f"NAFNet presets: torch {torch.__version__}, {torch.get_num_threads()} CPU threads, fp32 eager, batch 1")
    print(f"{'preset':<10} {'params (M)':>10} {'GMACs@224':>10} {'GMACs@256':>10} {f'CPU ms@{args.size}':>11}")
    for name, r in results.items():
        print(f"{name:<10} {r['params_m']:>10.3f} {r['gmacs_224']:>10.2f} {r['gmacs_256']:>10.2f} "
              f"{r[f'cpu_ms_{args.size}']:>11.1f}")
    if args.json:
        atomic_write_json(args.json, {"threads": torch.get_num_threads(), "torch": torch.__version__,
                                      "size": args.size, "runs": args.runs, "presets": results})
    return 0
