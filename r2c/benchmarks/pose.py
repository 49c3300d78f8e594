"""``r2c bench pose SHIFTSET``: the markerless pose estimate against the ground truth of a camera-shift set.

Every view of the set is estimated from its own RGB-D and the scene's reference frames (nominal camera, other
initial states: objects and arm elsewhere; ``--references unrelated`` uses another task's instead, where every
estimate should be refused). Printed per displacement (0.1 m bins): share accepted, median rotation /
translation error of the accepted, share of *all* views accepted and within 1 deg and 2 cm, share of all views
accepted but wrong (more than 2 deg or 5 cm off: the outcome that must stay rare), share of all views where
at least one refined first pose was within 1 deg and 2 cm, accepted or not ("reachable": what a perfect
choice and confidence could accept; below it, the first poses are what fails), median time per estimate;
and the restored PSNR (re-render + Telea inpainting against G0) with the estimated pose (accepted views) and
with the true pose, on the same views.

Tune on the development set only (shifts-dev224, training tasks); report the held-out set untouched.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.errors import R2CError
from r2c.evaluation.shiftset import ShiftSet
from r2c.runtime.pose import PoseConfig, PoseEstimator, pose_error
from r2c.runtime.reproject import reproject

WITHIN = (1.0, 0.02)  # deg, m: "right"
WRONG = (2.0, 0.05)  # deg, m: accepted beyond either is "accepted but wrong"


def _within(error: tuple[float, float]) -> bool:
    return error[0] <= WITHIN[0] and error[1] <= WITHIN[1]


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 100.0 if mse < 1e-10 else float(10 * np.log10(255.0**2 / mse))


def restored_psnr(item: Any, T: np.ndarray) -> float:
    """PSNR (dB) of the re-render with pose ``T`` inpainted by OpenCV Telea, against the view's G0."""
    r = reproject(item.shifted_rgb, item.depth, item.K_src, item.K_dst, T, item.nominal_rgb.shape[:2])
    image = cv2.inpaint(r.image, (~r.valid).astype(np.uint8), 3, cv2.INPAINT_TELEA)
    return _psnr(image, item.nominal_rgb)


def run(
    shiftset: ShiftSet, config: PoseConfig, references: str = "own", limit: int | None = None, psnr: bool = True,
    progress: bool = False, every: int = 1,
) -> list[dict[str, Any]]:
    """One record per view (every ``every``-th, at most ``limit``): displacement, ok, confidence, errors
    (deg, m), ms, agreement, PSNRs."""
    rows: list[dict[str, Any]] = []
    estimators: dict[str, PoseEstimator] = {}
    indices = list(range(0, len(shiftset), max(1, every)))[:limit]
    n = len(indices)
    for i in indices:
        item = shiftset[i]
        refs = item.references if references == "own" else [item.unrelated_reference]
        if not refs or refs[0] is None:
            raise R2CError(f"{shiftset.root} has no {references} reference frames for {item.scene}.")
        key = item.scene if references == "own" else f"unrelated:{item.scene}"
        if key not in estimators:
            estimators.clear()  # scenes come grouped: keep one estimator (its features) at a time
            estimators[key] = PoseEstimator(refs, item.K_dst, config)
        t0 = time.perf_counter()
        est = estimators[key].estimate(item.shifted_rgb, item.depth, item.K_src)
        ms = (time.perf_counter() - t0) * 1e3
        rot, trans = pose_error(est.T_dst_src, item.T_dst_src)
        row = {
            "scene": item.scene, "item": item.item, "family": item.family, "displacement": item.displacement,
            "ok": bool(est.ok), "confidence": est.confidence, "rot_deg": rot, "trans_m": trans, "ms": ms,
            "agreement": est.agreement, "inliers": est.inliers, "coverage": est.coverage, "reason": est.reason,
            "first_inliers": est.details.get("first_inliers"),
            "reachable": any(_within(pose_error(T, item.T_dst_src)) for T, _ in est.details.get("refined", [])),
        }
        if psnr:
            row["psnr_true"] = restored_psnr(item, item.T_dst_src)
            row["psnr_est"] = restored_psnr(item, est.T_dst_src) if est.ok else None
        rows.append(row)
        if progress:
            print(
                f"  {len(rows)}/{n} {item.item} d={item.displacement:.2f} ok={est.ok} conf={est.confidence:.2f} "
                f"{rot:.2f} deg {trans * 1e3:.1f} mm {ms:.0f} ms", flush=True,
            )
    return rows


def summarise(rows: list[dict[str, Any]], min_confidence: float | None = None) -> list[dict[str, Any]]:
    """Per 0.1 m displacement bin (and "all"): the figures of the module docstring. ``min_confidence``
    re-decides acceptance from the recorded confidence (threshold studies) instead of each row's ``ok``."""
    def accepted(r: dict[str, Any]) -> bool:
        return r["ok"] if min_confidence is None else r["confidence"] >= min_confidence

    bins: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        bins.setdefault(f"{round(round(r['displacement'] * 10) / 10, 1):.1f}", []).append(r)
    out = []
    for name, group in [*sorted(bins.items()), ("all", rows)]:
        acc = [r for r in group if accepted(r)]
        right = [r for r in acc if _within((r["rot_deg"], r["trans_m"]))]
        wrong = [r for r in acc if r["rot_deg"] > WRONG[0] or r["trans_m"] > WRONG[1]]
        pairs = [(r["psnr_est"], r["psnr_true"]) for r in acc if r.get("psnr_est") is not None]
        out.append({
            "displacement": name, "views": len(group), "accepted": len(acc) / len(group),
            "median_rot_deg": float(np.median([r["rot_deg"] for r in acc])) if acc else None,
            "median_trans_mm": float(np.median([r["trans_m"] for r in acc]) * 1e3) if acc else None,
            "within_1deg_2cm": len(right) / len(group), "accepted_wrong": len(wrong) / len(group),
            "reachable": sum(bool(r.get("reachable")) for r in group) / len(group),
            "median_ms": float(np.median([r["ms"] for r in group])),
            "psnr_est": float(np.mean([p[0] for p in pairs])) if pairs else None,
            "psnr_true": float(np.mean([p[1] for p in pairs])) if pairs else None,
        })
    return out


def _fmt(v: Any, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def markdown(summary: list[dict[str, Any]]) -> str:
    lines = [
        "| m | views | accepted | median rot / trans (accepted) | within 1 deg & 2 cm | accepted, wrong | "
        "reachable | PSNR est / true pose | ms |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['displacement']} | {s['views']} | {s['accepted']:.0%} | {_fmt(s['median_rot_deg'], '.2f')} deg / "
            f"{_fmt(s['median_trans_mm'], '.1f')} mm | {s['within_1deg_2cm']:.0%} | {s['accepted_wrong']:.1%} | "
            f"{s['reachable']:.0%} | "
            f"{_fmt(s['psnr_est'], '.2f')} / {_fmt(s['psnr_true'], '.2f')} | {s['median_ms']:.0f} |"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="r2c bench pose", description=__doc__.split("\n\n")[0])
    p.add_argument("shiftset", type=Path, help="camera-shift set folder (r2c libero shifts, with --references)")
    p.add_argument("--json", type=Path, default=None, help="write the summary and every view's record here")
    p.add_argument("--limit", type=int, default=None, help="at most N views")
    p.add_argument("--every", type=int, default=1, help="every N-th view only (a quick look at a large set)")
    p.add_argument("--family", default=None, help="only views of this family (shift, orbit, distance, yawpitch)")
    p.add_argument("--references", choices=("own", "unrelated"), default="own",
                   help="the scene's references (default) or another task's (everything should be refused)")
    p.add_argument("--min-confidence", type=float, default=None, help="acceptance threshold (default: PoseConfig's)")
    p.add_argument("--no-psnr", action="store_true", help="skip the restored-PSNR columns")
    p.add_argument("--progress", action="store_true", help="print each view as it is estimated")
    return p


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    shiftset = ShiftSet(args.shiftset, family=args.family)
    if not shiftset.has_references:
        raise R2CError(f"{args.shiftset} holds no reference frames; make it with r2c libero shifts --references 2.")
    if len(shiftset) == 0:
        raise R2CError(f"{args.shiftset} has no views of family {args.family}; it holds {shiftset.holdings()}.")
    config = PoseConfig() if args.min_confidence is None else PoseConfig(min_confidence=args.min_confidence)
    rows = run(shiftset, config, args.references, args.limit, not args.no_psnr, args.progress, args.every)
    summary = summarise(rows)
    print(f"pose: {args.shiftset} ({len(rows)} views, {args.references} references, "
          f"accept at confidence >= {config.min_confidence:.2f})")
    print(markdown(summary))
    if args.json is not None:
        atomic_write_json(args.json, {"shiftset": str(args.shiftset), "references": args.references,
                                      "min_confidence": config.min_confidence, "summary": summary, "views": rows})
    return 0
