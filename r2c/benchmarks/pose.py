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

Two paths: ``--method appearance`` (SIFT + PnP + photometric alignment on the RGB references) and ``--method
geometric`` (the same beside geometric registration against the references' depth: ``reference_<k>_depth.png``
beside each ``reference_<k>_rgb.png``, uint16 millimetres; ``--add-reference-depths`` renders them into a set
made without them, with the LIBERO simulator, from each reference's recorded initial state, seed and arm path,
and checks the re-rendered RGB against the stored one). The default is geometric where the set holds reference
depths.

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
from r2c.evaluation.shiftset import ShiftSet, read_depth_png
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


def _depth_name(entry: dict[str, Any]) -> str:
    return str(entry["file"]).replace("_rgb.png", "_depth.png")


def _rgbd_name(entry: dict[str, Any]) -> str:
    return str(entry["file"]).replace("_rgb.png", "_rgbd.png")


def reference_depths(shiftset: ShiftSet, scene: str) -> tuple[list[np.ndarray], list[np.ndarray]] | None:
    """The scene's references with depth: (RGB uint8 (H, W, 3) each, depth float32 (H, W) metres each, 0 =
    invalid), the RGB of the same render as the depth where the set holds it; None when a depth is missing."""
    from r2c.evaluation.shiftset import read_rgb_png

    entries = shiftset.scenes[scene].get("references") or []
    folder = shiftset.root / "scenes" / scene
    paths = [folder / _depth_name(e) for e in entries]
    if not paths or not all(p.is_file() for p in paths):
        return None
    rgbs = [
        read_rgb_png(folder / (_rgbd_name(e) if (folder / _rgbd_name(e)).is_file() else e["file"])) for e in entries
    ]
    return rgbs, [read_depth_png(p) for p in paths]


def has_reference_depths(shiftset: ShiftSet) -> bool:
    """Whether every scene with references has their depths too."""
    scenes = [s for s, meta in shiftset.scenes.items() if meta.get("references")]
    return bool(scenes) and all(
        (shiftset.root / "scenes" / s / _depth_name(e)).is_file()
        for s in scenes
        for e in shiftset.scenes[s]["references"]
    )


def add_reference_depths(root: Path, progress: bool = False) -> int:
    """Render the missing ``reference_<k>_depth.png`` of a shift set with the LIBERO simulator (the ``sim``
    extra): each reference's scene rebuilt at its recorded initial state and build seed, the arm moved along its
    recorded scripted path, the nominal camera rendered. The simulator does not replay the arm's path bit for
    bit after another scene state (2-4 % of pixels, the arm's, differ from the stored reference), so the RGB of
    the same render is written beside the depth (``reference_<k>_rgbd.png``) and the geometric path uses that
    pair; more than 40 % of pixels off means another simulator or set, and is refused. Returns the number
    written."""
    from r2c.atomic import atomic_write_bytes
    from r2c.data.pair_store import encode_png
    from r2c.libero.env import AGENTVIEW, LiberoScene, resolve_task
    from r2c.libero.shifts import _move_arm, encode_depth_png

    shiftset = ShiftSet(root)
    h, w = (int(x) for x in shiftset.manifest["size"])
    written = 0
    scene_sim: LiberoScene | None = None
    try:
        for scene_id, meta in shiftset.scenes.items():
            entries = meta.get("references") or []
            todo = [e for e in entries if not (root / "scenes" / scene_id / _depth_name(e)).is_file()]
            if not todo:
                continue
            task = resolve_task(meta["suite"], int(meta["task_index"]), allow_heldout=True)
            if scene_sim is None or scene_sim.task != task:
                if scene_sim is not None:
                    scene_sim.close()
                scene_sim = LiberoScene(task, h, w)
            for entry in todo:
                # build_seed: the simulator's build (fixture placement), where the set recorded one apart from seed
                scene_sim.reset(int(entry["init_state"]), seed=int(entry.get("build_seed", entry["seed"])))
                _move_arm(scene_sim, int(meta.get("arm_steps", 0)), np.random.default_rng(int(entry["seed"])))
                view = scene_sim.render_rgbd(AGENTVIEW)
                stored = cv2.cvtColor(cv2.imread(str(root / "scenes" / scene_id / entry["file"])), cv2.COLOR_BGR2RGB)
                off = np.mean(np.abs(stored.astype(np.int16) - view.rgb.astype(np.int16)).max(axis=2) > 8)
                if off > 0.4:
                    raise R2CError(
                        f"re-rendering reference {entry['file']} of {scene_id} gave another image ({off:.0%} of pixels "
                        "differ): the simulator or its version differs from the one that made the set."
                    )
                folder = root / "scenes" / scene_id
                atomic_write_bytes(folder / _rgbd_name(entry), encode_png(view.rgb))
                atomic_write_bytes(folder / _depth_name(entry), encode_depth_png(view.depth))
                written += 1
                if progress:
                    print(f"  {scene_id}/{_depth_name(entry)} ({off:.2%} of pixels off)", flush=True)
    finally:
        if scene_sim is not None:
            scene_sim.close()
    return written


def run(
    shiftset: ShiftSet,
    config: PoseConfig,
    references: str = "own",
    limit: int | None = None,
    psnr: bool = True,
    progress: bool = False,
    every: int = 1,
    method: str = "appearance",
) -> list[dict[str, Any]]:
    """One record per view (every ``every``-th, at most ``limit``): displacement, ok, confidence, errors
    (deg, m), ms, agreement, PSNRs; ``method`` ``"geometric"`` gives the estimator the references' depths."""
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
            depths = None
            if method == "geometric":
                scene = item.scene if references == "own" else shiftset.unrelated_scene(item.scene)
                pair = None if scene is None else reference_depths(shiftset, scene)
                if pair is None:
                    raise R2CError(f"{shiftset.root} has no reference depths for {scene}; add them with "
                                   "r2c bench pose SHIFTSET --add-reference-depths.")  # fmt: skip
                refs, depths = (pair[0], pair[1]) if references == "own" else (pair[0][:1], pair[1][:1])
            estimators[key] = PoseEstimator(refs, item.K_dst, config, reference_depths=depths)
        t0 = time.perf_counter()
        est = estimators[key].estimate(item.shifted_rgb, item.depth, item.K_src)
        ms = (time.perf_counter() - t0) * 1e3
        rot, trans = pose_error(est.T_dst_src, item.T_dst_src)
        row = {
            "scene": item.scene,
            "item": item.item,
            "family": item.family,
            "displacement": item.displacement,
            "ok": bool(est.ok),
            "confidence": est.confidence,
            "rot_deg": rot,
            "trans_m": trans,
            "ms": ms,
            "agreement": est.agreement,
            "inliers": est.inliers,
            "coverage": est.coverage,
            "reason": est.reason,
            "first_inliers": est.details.get("first_inliers"),
            "reachable": any(_within(pose_error(T, item.T_dst_src)) for T, _ in est.details.get("refined", [])),
        }
        for name in ("share", "depth_share", "correlation", "consistency", "constraint", "origin", "rival", "support"):
            if name in est.details:
                row[name] = est.details[name]
        if "appearance" in est.details:
            app = est.details["appearance"]
            a_rot, a_trans = pose_error(app["T_dst_src"], item.T_dst_src)
            row["appearance"] = {"ok": bool(app["ok"]), "confidence": app["confidence"], "rot_deg": a_rot,
                                 "trans_m": a_trans, "ms": app["ms"].get("total")}  # fmt: skip
            row["geometry_ok"] = bool(est.details["geometry"]["ok"])
            row["ms_stages"] = {k: v for k, v in est.details.get("ms", {}).items() if isinstance(v, float)}
            row["degenerate"] = bool(est.details["geometry"]["degenerate"])
        if psnr:
            row["psnr_true"] = restored_psnr(item, item.T_dst_src)
            row["psnr_est"] = restored_psnr(item, est.T_dst_src) if est.ok else None
        rows.append(row)
        if progress:
            print(
                f"  {len(rows)}/{n} {item.item} d={item.displacement:.2f} ok={est.ok} conf={est.confidence:.2f} "
                f"{rot:.2f} deg {trans * 1e3:.1f} mm {ms:.0f} ms",
                flush=True,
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
        out.append(
            {
                "displacement": name,
                "views": len(group),
                "accepted": len(acc) / len(group),
                "median_rot_deg": float(np.median([r["rot_deg"] for r in acc])) if acc else None,
                "median_trans_mm": float(np.median([r["trans_m"] for r in acc]) * 1e3) if acc else None,
                "within_1deg_2cm": len(right) / len(group),
                "accepted_wrong": len(wrong) / len(group),
                "reachable": (
                    sum(bool(r.get("reachable")) for r in group) / len(group)
                    if any("reachable" in r for r in group)
                    else None
                ),
                "median_ms": float(np.median([r["ms"] for r in group])),
                "psnr_est": float(np.mean([p[0] for p in pairs])) if pairs else None,
                "psnr_true": float(np.mean([p[1] for p in pairs])) if pairs else None,
            }
        )
    return out


def appearance_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The appearance path's own records inside geometric-path rows (``row["appearance"]``), as rows that
    :func:`summarise` reads."""
    out = []
    for r in rows:
        a = r.get("appearance")
        if a is None:
            continue
        out.append({"displacement": r["displacement"], "ok": a["ok"], "confidence": a["confidence"],
                    "rot_deg": a["rot_deg"], "trans_m": a["trans_m"], "ms": a.get("ms") or 0.0})  # fmt: skip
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
            f"{_fmt(s['reachable'], '.0%')} | "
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
    p.add_argument(
        "--references",
        choices=("own", "unrelated"),
        default="own",
        help="the scene's references (default) or another task's (everything should be refused)",
    )
    p.add_argument("--min-confidence", type=float, default=None, help="acceptance threshold (default: PoseConfig's)")
    p.add_argument("--no-psnr", action="store_true", help="skip the restored-PSNR columns")
    p.add_argument("--progress", action="store_true", help="print each view as it is estimated")
    p.add_argument("--method", choices=("auto", "appearance", "geometric"), default="auto",
                   help="appearance only, or geometry beside it (needs reference depths); auto: geometric where the "
                   "set holds reference depths")  # fmt: skip
    p.add_argument(
        "--add-reference-depths",
        action="store_true",
        help="first render the set's missing reference depths with the LIBERO simulator (sim extra)",
    )
    return p


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    shiftset = ShiftSet(args.shiftset, family=args.family)
    if args.add_reference_depths and shiftset.has_references:
        written = add_reference_depths(args.shiftset, args.progress)
        print(f"wrote {written} reference depth maps into {args.shiftset}")
    if not shiftset.has_references:
        raise R2CError(f"{args.shiftset} holds no reference frames; make it with r2c libero shifts --references 2.")
    if len(shiftset) == 0:
        raise R2CError(f"{args.shiftset} has no views of family {args.family}; it holds {shiftset.holdings()}.")
    config = PoseConfig() if args.min_confidence is None else PoseConfig(min_confidence=args.min_confidence)
    method = args.method
    if method == "auto":
        method = "geometric" if has_reference_depths(shiftset) else "appearance"
    elif method == "geometric" and not has_reference_depths(shiftset):
        raise R2CError(f"{args.shiftset} holds no reference depths for --method geometric; add them with "
                       "--add-reference-depths.")  # fmt: skip
    rows = run(shiftset, config, args.references, args.limit, not args.no_psnr, args.progress, args.every, method)
    summary = summarise(rows)
    appearance = summarise(appearance_rows(rows)) if method == "geometric" else None
    # Where the references' fixtures stand (r2c libero shifts --reference-fixtures): sets made before say nothing.
    fixtures = str(shiftset.manifest.get("reference_fixtures", "own"))
    print(
        f"pose: {args.shiftset} ({len(rows)} views, {args.references} references (fixtures: {fixtures}), "
        f"{method} path, accept at confidence >= {config.min_confidence:.2f})"
    )
    print(markdown(summary))
    if appearance is not None:
        print("\nthe appearance path alone on the same references (its own verdict):")
        print(markdown(appearance))
    if args.json is not None:
        atomic_write_json(
            args.json,
            {
                "shiftset": str(args.shiftset),
                "references": args.references,
                "reference_fixtures": fixtures,
                "method": method,
                "min_confidence": config.min_confidence,
                "summary": summary,
                "appearance_summary": appearance,
                "views": rows,
            },
        )
    return 0
