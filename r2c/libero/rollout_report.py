"""Reporting of `r2c libero rollout`: the summary JSON, the Markdown table, the success plot and the videos."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from r2c.libero.rollout_config import RolloutConfig
from r2c.libero.statistics import wilson_interval


def displacement_key(d: float) -> str:
    """The JSON key of a displacement in metres: one decimal ("0.0", "0.5") as the rollout JSON has always
    written, more digits only where one decimal would merge two displacements (0.05 -> "0.05", not "0.1")."""
    one = f"{d:.1f}"
    return one if abs(float(one) - d) < 1e-9 else f"{d:g}"


def paired_completion(rows_by_mode: dict[str, list[dict[str, Any]]]) -> tuple[dict[str, float], int]:
    """Mean completion time per execution mode over the episodes that every mode completed, and their count.

    Means over each mode's own successes compare different episodes (a mode that fails the slowest episode looks
    faster); pairing keeps the comparison to the same episodes. Modes map to their records of one cell."""
    done = [{r["episode"]: r["completion_s"] for r in rows if r["success"]} for rows in rows_by_mode.values()]
    common = set.intersection(*(set(d) for d in done)) if done else set()
    means = {
        mode: round(float(np.mean([d[e] for e in sorted(common)])), 3)
        for mode, d in zip(rows_by_mode, done, strict=True)
        if common
    }
    return means, len(common)


def summarise(records: list[dict[str, Any]], config: RolloutConfig) -> dict[str, Any]:
    """The rollout JSON: success rates, Wilson intervals and pose figures per condition and displacement."""
    success: dict[str, dict[str, float]] = {}
    interval: dict[str, dict[str, list[float]]] = {}
    counts: dict[str, dict[str, int]] = {}
    pose: dict[str, dict[str, dict[str, float | None]]] = {}
    execution: dict[str, dict[str, dict[str, dict[str, float | int | None]]]] = {}
    for name in config.conditions:
        for d in config.displacements:
            cell = [r for r in records if r["condition"] == name and r["displacement"] == d]
            key = displacement_key(d)
            for latency in sorted({lat for mode, lat in config.modes() if mode != "direct"}):
                by_mode = {
                    mode: [r for r in cell if r.get("mode") == mode and r.get("latency_ms") == latency]
                    for mode, lat in config.modes()
                    if mode != "direct" and lat == latency
                }
                by_mode = {mode: rows for mode, rows in by_mode.items() if rows}
                paired, n_paired = paired_completion(by_mode)
                for mode, rows in by_mode.items():
                    done = [r["completion_s"] for r in rows if r["success"]]
                    entry: dict[str, float | int | None] = {
                        "success": round(sum(bool(r["success"]) for r in rows) / len(rows), 4),
                        "completion_s": round(float(np.mean(done)), 3) if done else None,
                        "completion_paired_s": paired.get(mode),
                        "paired_episodes": n_paired,
                        "idle_s": round(float(np.mean([r["idle_s"] for r in rows])), 3),
                        "rejections": round(float(np.mean([r["rejections"] for r in rows])), 2),
                        "n": len(rows),
                    }
                    if mode != "sync" and "sync" in paired and paired["sync"] > 0:
                        # The figure to quote: the same episodes under both methods.
                        entry["completion_reduction_vs_sync"] = round(1.0 - paired[mode] / paired["sync"], 4)
                    execution.setdefault(name, {}).setdefault(key, {})[f"{mode}@{latency:g}ms"] = entry
            rows = [r for r in cell if r.get("mode", "direct") == "direct"]
            if not rows:
                continue
            hits = sum(bool(r["success"]) for r in rows)
            success.setdefault(name, {})[key] = round(hits / len(rows), 4)
            interval.setdefault(name, {})[key] = [round(x, 4) for x in wilson_interval(hits, len(rows))]
            counts.setdefault(name, {})[key] = len(rows)
            if name.endswith("-est"):
                ok = [r for r in rows if r["pose_frame"] is not None]
                errors = [r["rotation_error_deg"] for r in ok if r["rotation_error_deg"] is not None]
                pose.setdefault(name, {})[key] = {
                    "accepted": round(len(ok) / len(rows), 4),
                    "median_rotation_error_deg": round(float(np.median(errors)), 3) if errors else None,
                    "median_translation_error_m": round(float(np.median([r["translation_error_m"] for r in ok])), 4)
                    if ok else None,
                }  # fmt: skip
    latency: dict[str, dict[str, float | None]] = {}
    for name in config.conditions:
        rows = [r for r in records if r["condition"] == name]
        restore = [r["restore_ms_median"] for r in rows if r.get("restore_ms_median") is not None]
        policy = [r["policy_ms_median"] for r in rows if r.get("policy_ms_median") is not None]
        # Median over episodes of each episode's median step time, all displacements of the condition together
        # (the view's cost does not depend on the displacement; the policy's does not depend on the view).
        latency[name] = {
            "view_ms": round(float(np.median(restore)), 2) if restore else None,
            "policy_ms": round(float(np.median(policy)), 2) if policy else None,
        }
    return {
        "episodes": config.episodes,
        "success": success,
        "latency_ms": latency,
        "interval95": interval,
        "counts": counts,
        "pose": pose,
        "execution": execution,
        "config": asdict(config),
    }


def markdown_table(summary: dict[str, Any], config: RolloutConfig) -> str:
    keys = [displacement_key(d) for d in config.displacements]
    lines = [
        "| condition | " + " | ".join(f"{k} m" for k in keys) + " |",
        "|---|" + "---|" * len(keys),
    ]
    for name, rates in summary["success"].items():
        cells = []
        for k in keys:
            if k in rates:
                lo, hi = summary["interval95"][name][k]
                cells.append(f"{100 * rates[k]:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]")
            else:
                cells.append("-")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    n = summary["episodes"]
    lines.append("")
    lines.append(f"Success rate over {n} episodes per cell (Wilson 95 % interval); same episodes in every condition.")
    if summary.get("execution"):
        lines += ["", "| condition | displacement | execution | success | completion, paired (s) | vs sync "
                  "| completion, own successes (s) | idle (s) | rejected |",
                  "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for name, by_d in summary["execution"].items():
            for d, by_mode in by_d.items():
                for mode, m in by_mode.items():
                    done = "-" if m["completion_s"] is None else f"{m['completion_s']:.2f}"
                    paired = m.get("completion_paired_s")
                    paired_cell = "-" if paired is None else f"{paired:.2f} (n={m['paired_episodes']})"
                    red = m.get("completion_reduction_vs_sync")
                    red_cell = "-" if red is None else f"{100 * red:.1f} % sooner"
                    lines.append(
                        f"| {name} | {d} m | {mode} | {100 * m['success']:.0f} % | {paired_cell} | {red_cell} "
                        f"| {done} | {m['idle_s']:.2f} | {m['rejections']:.1f} |"
                    )
        lines.append(
            "Completion: time to the task's success (simulated clock); paired = mean over the episodes every "
            "execution method completed (the figure to compare), own successes = each method's own mean."
        )
    return "\n".join(lines) + "\n"


def _plot(summary: dict[str, Any], config: RolloutConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.0), dpi=120)
    for i, (name, rates) in enumerate(summary["success"].items()):
        ds = [d for d in config.displacements if displacement_key(d) in rates]
        ys = np.array([rates[displacement_key(d)] for d in ds])
        lo = np.array([summary["interval95"][name][displacement_key(d)][0] for d in ds])
        hi = np.array([summary["interval95"][name][displacement_key(d)][1] for d in ds])
        xs = np.array(ds) + (i - len(summary["success"]) / 2) * 0.004
        style = "--" if name.endswith("-est") else "-"
        ax.errorbar(xs, ys, yerr=[ys - lo, hi - ys], fmt="o" + style, capsize=3, label=name)
    ax.set_xlabel("camera displacement (m)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def _write_video(frames: list[np.ndarray], path: Path, fps: int) -> None:
    import cv2

    if not frames:
        return
    h, w = frames[0].shape[:2]
    tmp = path.with_name(f".{path.stem}.tmp.mp4")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w * 2, h * 2))
    for frame in frames:
        writer.write(cv2.resize(frame[:, :, ::-1], (w * 2, h * 2), interpolation=cv2.INTER_NEAREST))
    writer.release()
    os.replace(tmp, path)
