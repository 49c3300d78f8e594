"""Reporting of `r2c libero rollout`: the summary JSON, the Markdown table, the success plot and the videos."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from r2c.libero.rollout_config import RolloutConfig
from r2c.libero.statistics import wilson_interval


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
            for mode, latency in config.modes():
                if mode == "direct":
                    continue
                rows = [r for r in cell if r.get("mode") == mode and r.get("latency_ms") == latency]
                if rows:
                    done = [r["completion_s"] for r in rows if r["success"]]
                    execution.setdefault(name, {}).setdefault(f"{d:.1f}", {})[f"{mode}@{latency:g}ms"] = {
                        "success": round(sum(bool(r["success"]) for r in rows) / len(rows), 4),
                        "completion_s": round(float(np.mean(done)), 3) if done else None,
                        "idle_s": round(float(np.mean([r["idle_s"] for r in rows])), 3),
                        "rejections": round(float(np.mean([r["rejections"] for r in rows])), 2),
                        "n": len(rows),
                    }
            rows = [r for r in cell if r.get("mode", "direct") == "direct"]
            if not rows:
                continue
            key = f"{d:.1f}"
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
    keys = [f"{d:.1f}" for d in config.displacements]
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
        lines += ["", "| condition | displacement | execution | success | completion (s) | idle (s) | rejected |",
                  "|---|---|---|---|---|---|---|"]  # fmt: skip
        for name, by_d in summary["execution"].items():
            for d, by_mode in by_d.items():
                for mode, m in by_mode.items():
                    done = "-" if m["completion_s"] is None else f"{m['completion_s']:.2f}"
                    lines.append(
                        f"| {name} | {d} m | {mode} | {100 * m['success']:.0f} % | {done} | {m['idle_s']:.2f} "
                        f"| {m['rejections']:.1f} |"
                    )
        lines.append("Completion: mean over successful episodes of the time to the touch (simulated clock).")
    return "\n".join(lines) + "\n"


def _plot(summary: dict[str, Any], config: RolloutConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.0), dpi=120)
    for i, (name, rates) in enumerate(summary["success"].items()):
        ds = [d for d in config.displacements if f"{d:.1f}" in rates]
        ys = np.array([rates[f"{d:.1f}"] for d in ds])
        lo = np.array([summary["interval95"][name][f"{d:.1f}"][0] for d in ds])
        hi = np.array([summary["interval95"][name][f"{d:.1f}"][1] for d in ds])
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
