"""`r2c bench depth SHIFTSET`: what real depth costs the re-render, and what depth cleaning wins back.

For every view of a shift set the shifted RGB-D is re-rendered into the nominal camera as
:class:`r2c.runtime.RestorePipeline` re-renders it (:func:`r2c.runtime.reproject` with the visibility check and
bilinear colour: ``r2c.runtime.reproject.RUNTIME_*``) and its holes inpainted with OpenCV Telea (``r2c eval``'s
classical baseline; no model needed), then scored against G0 with PSNR, three times: with the set's clean simulator
depth, with that depth corrupted by :mod:`r2c.data.depth_noise` at ``--severity`` (seeded per view), and with the noisy
depth passed through :func:`r2c.runtime.depth_clean.clean_depth` first. Per displacement it prints the three PSNRs
and the share of the noise's cost that cleaning recovers, ``(cleaned - noisy) / (clean - noisy)``, plus the
cleaning time per frame.

    r2c bench depth SHIFTSET [--severity 0.5] [--family shift] [--seed 0] [--edge-fill guided] [--json FILE]

``--splat`` scores the plain z-buffer splat instead (nearest colour, no visibility check: what this bench measured
up to release 0.2.0).
"""

from __future__ import annotations

import argparse
import math
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.data.depth_noise import noisy_depth
from r2c.errors import R2CError
from r2c.evaluation.evaluate import displacement_bin, telea
from r2c.evaluation.shiftset import ShiftSet
from r2c.runtime.depth_clean import EDGE_FILLS, DepthCleanConfig, clean_depth
from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK, reproject

CASES = ("clean", "noisy", "cleaned")

PSNR_CAP_DB = 100.0  # as r2c.evaluation.metrics: identical images would be infinite


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB) of two uint8 images on [0, 1], capped at 100 dB (the evaluation's convention)."""
    mse = float(np.mean((a.astype(np.float64) / 255.0 - b.astype(np.float64) / 255.0) ** 2))
    return PSNR_CAP_DB if mse <= 10 ** (-PSNR_CAP_DB / 10) else -10.0 * math.log10(mse)


def _score(view: Any, depth: np.ndarray, splat: bool) -> tuple[float, float]:
    """(Telea-inpainted re-render PSNR against G0, hole share) for one depth map of the view.

    ``splat``: reproject's plain z-buffer splat instead of the runtime's re-render."""
    h, w = view.nominal_rgb.shape[:2]
    render = reproject(view.shifted_rgb, depth, view.K_src, view.K_dst, view.T_dst_src, (h, w),
        visibility_check=False if splat else RUNTIME_VISIBILITY_CHECK,
        interpolation="nearest" if splat else RUNTIME_INTERPOLATION,
    )  # fmt: skip
    return psnr(telea(render.image, ~render.valid), view.nominal_rgb), float(1.0 - render.valid.mean())


def run(
    shiftset: ShiftSet,
    severity: float,
    seed: int,
    clean_config: DepthCleanConfig,
    splat: bool = False,
) -> dict[str, Any]:
    """Per-view PSNRs of the three cases and the cleaning times (wall-clock and CPU ms)."""
    views: list[dict[str, Any]] = []
    clean_ms: list[float] = []
    clean_cpu_ms: list[float] = []
    for index, view in enumerate(shiftset):
        noisy, drawn = noisy_depth(view.depth, view.shifted_rgb, severity, [seed, index])
        t0, c0 = time.perf_counter(), time.process_time()
        cleaned = clean_depth(noisy, clean_config, view.shifted_rgb)  # the RGB guides edge holes
        clean_ms.append((time.perf_counter() - t0) * 1e3)
        clean_cpu_ms.append((time.process_time() - c0) * 1e3)  # what it costs when the machine is busy
        row: dict[str, Any] = {
            "scene": view.scene, "item": view.item, "family": view.family,
            "displacement": displacement_bin(view.displacement), "noise": drawn,
        }  # fmt: skip
        for case, depth in zip(CASES, (view.depth, noisy, cleaned), strict=True):
            row[case], row[f"{case}_holes"] = _score(view, depth, splat)
        views.append(row)
    return {"views": views, "clean_ms": clean_ms, "clean_cpu_ms": clean_cpu_ms}


def summarise(views: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean PSNR per (family, displacement) and case, the recovered share, and an 'all d > 0' row per family."""
    groups: dict[tuple[str, float], list[dict[str, Any]]] = defaultdict(list)
    for v in views:
        groups[(v["family"], v["displacement"])].append(v)
        if v["displacement"] > 0:
            groups[(v["family"], math.inf)].append(v)
    rows = []
    for (family, disp), items in sorted(groups.items()):
        # The 'all d > 0' row has displacement None (JSON has no infinity).
        entry: dict[str, Any] = {"family": family, "displacement": None if math.isinf(disp) else disp,
                                 "views": len(items)}  # fmt: skip
        for case in CASES:
            entry[case] = float(np.mean([v[case] for v in items]))
            entry[f"{case}_holes"] = float(np.mean([v[f"{case}_holes"] for v in items]))
        cost = entry["clean"] - entry["noisy"]
        entry["recovered"] = (entry["cleaned"] - entry["noisy"]) / cost if cost > 1e-6 else None
        rows.append(entry)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| family | displacement (m) | views | clean depth | noisy | noisy + cleaned | recovered | holes clean / noisy"
        " / cleaned |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        disp = "**all > 0**" if r["displacement"] is None else f"{r['displacement']:.1f}"
        rec = "-" if r["recovered"] is None else f"{100 * r['recovered']:.0f} %"
        holes = " / ".join(f"{100 * r[f'{c}_holes']:.1f}" for c in CASES)
        lines.append(
            f"| {r['family']} | {disp} | {r['views']} | {r['clean']:.2f} | {r['noisy']:.2f} | {r['cleaned']:.2f} "
            f"| {rec} | {holes} % |"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c bench depth",
        description="Re-render + Telea PSNR against G0 per displacement with clean, noisy and noisy + cleaned "
        "depth (the noise model of r2c.data.depth_noise, the cleaning of r2c.runtime.depth_clean).",
    )
    parser.add_argument("shiftset", type=Path, help="shift-set folder (r2c libero shifts)")
    parser.add_argument("--severity", type=float, default=0.5, help="depth noise severity in [0, 1] (default 0.5)")
    parser.add_argument("--family", default=None, help="only this camera family (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (view i uses [seed, i])")
    parser.add_argument(
        "--edge-fill", choices=EDGE_FILLS, default=DepthCleanConfig().edge_fill, help="holes at depth edges"
    )
    parser.add_argument(
        "--max-hole", type=int, default=None, help="largest hole filled, pixels (default 0.5 %% of the image)"
    )
    parser.add_argument("--no-flying", action="store_true", help="skip the flying-pixel pass of the cleaning")
    parser.add_argument(
        "--splat", action="store_true",
        help="score the plain splat (nearest colour, no visibility check; this bench up to 0.2.0) instead of "
        "RestorePipeline's re-render",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="also write per-view figures as JSON")
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    if not 0.0 <= args.severity <= 1.0:
        raise R2CError(f"--severity must be in [0, 1], got {args.severity}.")
    shiftset = ShiftSet(args.shiftset, family=args.family)
    if not len(shiftset):
        raise R2CError(f"{args.shiftset} holds no views of family {args.family!r} ({shiftset.holdings()}).")
    config = DepthCleanConfig(edge_fill=args.edge_fill, max_hole=args.max_hole, remove_flying=not args.no_flying)
    result = run(shiftset, args.severity, args.seed, config, splat=args.splat)
    rows = summarise(result["views"])
    ms, cpu = np.asarray(result["clean_ms"]), np.asarray(result["clean_cpu_ms"])
    h, w = shiftset.size
    print(f"{args.shiftset}: {len(shiftset)} views at {h}x{w}, depth noise severity {args.severity}, seed {args.seed}")
    how = "plain splat" if args.splat else "RestorePipeline's re-render (visibility check, bilinear colour)"
    print(f"{how} + Telea PSNR (dB) against G0; recovered = (cleaned - noisy) / (clean - noisy)\n")
    print(table(rows))
    print(
        f"\nclean_depth per frame: wall median {np.median(ms):.2f} ms (p90 {np.percentile(ms, 90):.2f}), CPU median "
        f"{np.median(cpu):.2f} ms (p90 {np.percentile(cpu, 90):.2f}); {config}"
    )
    if args.json:
        atomic_write_json(args.json, {"argv": list(argv), "summary": rows, **result})
    return 0
