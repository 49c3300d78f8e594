"""``r2c bench etca``: ETCA against synchronous execution and the asynchronous baselines, on a simulated arm.

Each episode is one via-point task (:mod:`r2c.benchmarks.arm_sim`) run by :class:`r2c.runtime.AsyncExecutor`
on a simulated clock, once per method with the same seed (same task, latency draws, encoder noise and
policy randomness stream), so differences between methods are paired.

Metrics per episode: completion time (s; capped at ``--max-duration`` when the task is not finished), idle
time (s, control steps with no command), the largest per-step command change (rad, max over arm joints) in
the first ``blend_steps + 1`` steps after each switch, backtracking events (switches after which the true arm
moves back against its previous direction by more than 5 mrad within 0.5 s), and chunk rejections.

Seeds: ETCA's defaults were chosen on the tuning seed (:data:`TUNE_SEED`); figures are reported on the
report seed (:data:`REPORT_SEED`, the default), whose episodes were never looked at while tuning. An
episode is the stream ``SeedSequence([seed, episode])``, so the two seeds share no episode.

``--grid`` runs every method under each condition of :data:`GRID` (latency x jitter x tracking lag x
bimodality) and prints one row per condition, so where each method wins can be read off one table.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_bytes, atomic_write_json, check_output_file
from r2c.benchmarks.arm_sim import (
    ArmConfig,
    FixedLatency,
    JitteredLatency,
    PolicyConfig,
    SimArm,
    SimRobot,
    TaskConfig,
    TaskTracker,
    ViaPointPolicy,
    make_task,
)
from r2c.errors import R2CError
from r2c.runtime.etca import ETCAConfig
from r2c.runtime.executor import METHODS, AsyncExecutor, ExecutorConfig, SimClock

DEFAULT_METHODS = ("sync", "naive", "skip", "skip_merge", "skip_blend", "rtc", "rollout", "etca")
TUNE_SEED = 0  # ETCA's defaults were chosen on episodes of this seed only
REPORT_SEED = 1  # figures in docs/etca.md: episodes never used for tuning
GRID: dict[str, tuple[float, ...]] = {
    "latency_ms": (244.0, 478.0),
    "jitter": (0.0, 0.5),
    "lag_s": (0.03, 0.1, 0.2),
    "mode_prob": (0.5, 0.0),
}
"""Conditions of ``--grid`` (every combination): the paper's two latencies, fixed or lognormal with stalls,
a stiff / default / soft arm, a bimodal or a unimodal policy."""
BACKTRACK_TOL = 0.005  # rad
BACKTRACK_HORIZON_S = 0.5
MIN_SPEED = 0.05  # rad/s: slower arms have no direction to backtrack against


@dataclass(frozen=True)
class BenchConfig:
    """One benchmark setting (all methods run under it)."""

    latency_ms: float = 478.0
    jitter: float = 0.0
    tail_prob: float = 0.05
    tail_scale: float = 2.5
    episodes: int = 20
    seed: int = REPORT_SEED
    max_duration_s: float = 60.0
    replan_steps: int = 10
    mode_prob: float = 0.5
    arm: ArmConfig = field(default_factory=ArmConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    etca: ETCAConfig = field(default_factory=ETCAConfig)


@dataclass
class EpisodeResult:
    completion_s: float
    idle_s: float
    max_jump: float
    backtracks: int
    rejections: int
    arrivals: int
    done: bool


def _rngs(seed: int, episode: int) -> list[np.random.Generator]:
    """Independent streams for task, encoder noise, latency and policy; same for every method."""
    children = np.random.SeedSequence([seed, episode]).spawn(4)
    return [np.random.default_rng(c) for c in children]


def run_episode(method: str, episode: int, cfg: BenchConfig) -> EpisodeResult:
    """Run one episode of ``method`` and measure it."""
    task_rng, noise_rng, lat_rng, pol_rng = _rngs(cfg.seed, episode)
    task = make_task(task_rng, cfg.arm, cfg.task)
    arm = SimArm(cfg.arm, task.start, noise_rng)
    robot = SimRobot(arm, TaskTracker(task))
    policy = ViaPointPolicy(task, replace(cfg.policy, mode_prob=cfg.mode_prob, fps=cfg.arm.fps), pol_rng)
    if cfg.jitter > 0:
        latency: Any = JitteredLatency(cfg.latency_ms / 1000.0, cfg.jitter, lat_rng, cfg.tail_prob, cfg.tail_scale)
    else:
        latency = FixedLatency(cfg.latency_ms / 1000.0)
    clock = SimClock()
    clock.add_listener(robot.advance)
    ex_cfg = ExecutorConfig(method=method, fps=cfg.arm.fps, replan_steps=cfg.replan_steps, etca=cfg.etca)
    log = AsyncExecutor(robot, policy, clock, ex_cfg, latency=latency, done=lambda: robot.tracker.done).run(
        cfg.max_duration_s
    )
    n_arm = cfg.arm.n_joints
    cmd = log.commands[:, :n_arm]
    step = np.abs(np.diff(cmd, axis=0, prepend=cmd[:1]))
    step = np.where(np.isnan(step), 0.0, step).max(axis=1)
    window = ex_cfg.etca.blend_steps + 1
    jumps = [float(step[s : s + window].max()) for s in log.switches if s < step.size]
    true = np.asarray(robot.true_states)
    return EpisodeResult(
        completion_s=log.duration_s,
        idle_s=log.idle_s,
        max_jump=max(jumps, default=0.0),
        backtracks=_backtracks(true, log.switches, cfg.arm.fps),
        rejections=log.rejections,
        arrivals=len(log.arrivals),
        done=log.done,
    )


def _backtracks(true: np.ndarray, switches: Sequence[int], fps: float) -> int:
    """Switches after which the true arm moves back along its pre-switch direction by > BACKTRACK_TOL."""
    count = 0
    horizon = round(BACKTRACK_HORIZON_S * fps)
    for s in switches:
        if s < 3 or s + 1 >= true.shape[0]:
            continue
        v = (true[s] - true[s - 3]) * fps / 3.0
        speed = float(np.linalg.norm(v))
        if speed < MIN_SPEED:
            continue
        ahead = (true[s + 1 : s + 1 + horizon] - true[s]) @ (v / speed)
        if ahead.min() < -BACKTRACK_TOL:
            count += 1
    return count


def _bootstrap_ci(x: np.ndarray, rng: np.random.Generator, n: int = 2000) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean."""
    if x.size < 2:
        return float(x.mean()), float(x.mean())
    means = x[rng.integers(0, x.size, (n, x.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def _reduction_ci(base: np.ndarray, new: np.ndarray, rng: np.random.Generator, n: int = 2000) -> list[float]:
    """Paired bootstrap of ``1 - mean(new) / mean(base)`` (a fraction), [point, lo, hi]."""
    point = 1.0 - new.mean() / max(base.mean(), 1e-12)
    idx = rng.integers(0, base.size, (n, base.size))
    boots = 1.0 - new[idx].mean(axis=1) / np.maximum(base[idx].mean(axis=1), 1e-12)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return [float(point), float(lo), float(hi)]


def run_benchmark(cfg: BenchConfig, methods: Sequence[str] = DEFAULT_METHODS) -> dict[str, Any]:
    """All methods x episodes; returns the JSON-ready report (``{"methods": {...}, ...}``)."""
    per: dict[str, list[EpisodeResult]] = {m: [run_episode(m, e, cfg) for e in range(cfg.episodes)] for m in methods}
    rng = np.random.default_rng(cfg.seed + 12345)
    report: dict[str, Any] = {"methods": {}}
    base = per.get("sync")
    for m, results in per.items():
        comp = np.array([r.completion_s for r in results])
        idle = np.array([r.idle_s for r in results])
        jumps = np.array([r.max_jump for r in results])
        back = np.array([r.backtracks for r in results], dtype=float)
        rej = np.array([r.rejections for r in results], dtype=float)
        arr = np.array([r.arrivals for r in results], dtype=float)
        entry: dict[str, Any] = {
            "completion_s": float(comp.mean()),
            "completion_ci95": _bootstrap_ci(comp, rng),
            "idle_s": float(idle.mean()),
            "idle_ci95": _bootstrap_ci(idle, rng),
            "max_jump": float(jumps.max()),
            "max_jump_p50": float(np.median(jumps)),
            "jumps_over_tol": int((jumps > cfg.arm.jump_tolerance).sum()),
            "backtracks": float(back.mean()),
            "backtracks_ci95": _bootstrap_ci(back, rng),
            "rejections": float(rej.mean()),
            "rejection_rate": float(rej.sum() / max(arr.sum(), 1.0)),
            "success_rate": float(np.mean([r.done for r in results])),
        }
        if base is not None and m != "sync":
            entry["completion_reduction_vs_sync"] = _reduction_ci(np.array([r.completion_s for r in base]), comp, rng)
            entry["idle_reduction_vs_sync"] = _reduction_ci(np.array([r.idle_s for r in base]), idle, rng)
        report["methods"][m] = entry
    report["setting"] = {
        "latency_ms": cfg.latency_ms,
        "jitter_sigma": cfg.jitter,
        "tail_prob": cfg.tail_prob if cfg.jitter > 0 else 0.0,
        "tail_scale": cfg.tail_scale,
        "episodes": cfg.episodes,
        "seed": cfg.seed,
        "fps": cfg.arm.fps,
        "chunk_len": cfg.policy.chunk_len,
        "replan_steps": cfg.replan_steps,
        "mode_prob": cfg.mode_prob,
        "jump_tolerance_rad": cfg.arm.jump_tolerance,
        "tracking_lag_s": 1.0 / cfg.arm.kp,
        "max_duration_s": cfg.max_duration_s,
        "etca": asdict(cfg.etca),
    }
    return report


def format_table(report: dict[str, Any]) -> str:
    s = report["setting"]
    seed_note = " (the tuning seed)" if s["seed"] == TUNE_SEED else ""
    head = (
        f"latency {s['latency_ms']:.0f} ms, jitter sigma {s['jitter_sigma']}, tracking lag {s['tracking_lag_s']} s, "
        f"{s['episodes']} episodes, seed {s['seed']}{seed_note}, mode_prob {s['mode_prob']}; "
        f"jump tolerance {s['jump_tolerance_rad']:.3f} rad"
    )
    cols = f"{'method':<11} {'complete s':>16} {'idle s':>15} {'vs sync':>14} {'max jump':>9} {'>tol':>5} "
    cols += f"{'backtr.':>7} {'reject':>7} {'success':>7}"
    lines = [head, cols, "-" * len(cols)]
    for name, e in report["methods"].items():
        red = e.get("completion_reduction_vs_sync")
        ired = e.get("idle_reduction_vs_sync")
        vs = f"{100 * red[0]:5.1f}%/{100 * ired[0]:5.1f}%" if red else "-"
        lines.append(
            f"{name:<11} {e['completion_s']:6.2f} [{e['completion_ci95'][0]:.1f},{e['completion_ci95'][1]:.1f}]"
            f" {e['idle_s']:5.2f} [{e['idle_ci95'][0]:.1f},{e['idle_ci95'][1]:.1f}] {vs:>14}"
            f" {e['max_jump']:9.3f} {e['jumps_over_tol']:5d} {e['backtracks']:7.2f} {e['rejection_rate']:7.1%}"
            f" {e['success_rate']:7.0%}"
        )
    lines.append("vs sync = completion / idle time reduction against sync (paired episodes).")
    return "\n".join(lines)


def grid_configs(base: BenchConfig, grid: dict[str, tuple[float, ...]] = GRID) -> list[BenchConfig]:
    """Every combination of the ``grid`` axes (see :data:`GRID`) applied to ``base``."""
    out = []
    for mode_prob in grid["mode_prob"]:
        for latency in grid["latency_ms"]:
            for jitter in grid["jitter"]:
                for lag in grid["lag_s"]:
                    arm = replace(base.arm, kp=1.0 / lag)
                    out.append(replace(base, latency_ms=latency, jitter=jitter, mode_prob=mode_prob, arm=arm))
    return out


def run_grid(
    base: BenchConfig, methods: Sequence[str] = DEFAULT_METHODS, grid: dict[str, tuple[float, ...]] = GRID
) -> dict[str, Any]:
    """:func:`run_benchmark` under every condition of :func:`grid_configs` (``grid``: its axes).

    Returns ``{"methods": ..., "conditions": [report, ...]}`` where ``methods`` is the condition closest to
    ``base`` (same latency, jitter, lag and bimodality if the grid holds it, else the first).
    """
    reports = [run_benchmark(cfg, methods) for cfg in grid_configs(base, grid)]
    key = (base.latency_ms, base.jitter, round(1.0 / base.arm.kp, 6), base.mode_prob)
    main_report = next(
        (r for r in reports if _condition_key(r["setting"]) == key),
        reports[0],
    )
    return {"methods": main_report["methods"], "setting": main_report["setting"], "conditions": reports}


def _condition_key(s: dict[str, Any]) -> tuple[float, float, float, float]:
    return (s["latency_ms"], s["jitter_sigma"], round(s["tracking_lag_s"], 6), s["mode_prob"])


def format_grid(grid: dict[str, Any]) -> str:
    """One row per condition: completion s and largest jump per method, ETCA's rejection rate, and the winners.

    ``smooth`` is the fastest method with no episode over the jump tolerance (``-`` if none).
    """
    reports = grid["conditions"]
    methods = list(reports[0]["methods"])
    s0 = reports[0]["setting"]
    cond_w = 24
    head = f"{'latency/jitter/lag/modes':<{cond_w}}" + "".join(f" {m:>13}" for m in methods)
    head += f" {'etca rej':>8} {'fastest':>10} {'smooth':>10}"
    lines = [
        f"r2c bench etca --grid: {s0['episodes']} episodes per cell, seed {s0['seed']}; cell = completion s / "
        f"largest jump rad (* = some episode over the {s0['jump_tolerance_rad']:.3f} rad tolerance)",
        head,
        "-" * len(head),
    ]
    for r in reports:
        s, e = r["setting"], r["methods"]
        cond = (
            f"{s['latency_ms']:.0f}ms {'fixed' if s['jitter_sigma'] == 0 else 'jit' + str(s['jitter_sigma'])} "
            f"{s['tracking_lag_s']:g}s {'bimodal' if s['mode_prob'] > 0 else 'unimodal'}"
        )
        cells = "".join(
            f" {e[m]['completion_s']:6.2f}/{e[m]['max_jump']:.3f}{'*' if e[m]['jumps_over_tol'] else ' '}"
            for m in methods
        )
        asyncs = [m for m in methods if m != "sync"] or methods
        fastest = min(asyncs, key=lambda m: e[m]["completion_s"])
        smooth = [m for m in methods if e[m]["jumps_over_tol"] == 0]
        best_smooth = min(smooth, key=lambda m: e[m]["completion_s"]) if smooth else "-"
        rej = f"{e['etca']['rejection_rate']:8.1%}" if "etca" in e else f"{'-':>8}"
        lines.append(f"{cond:<{cond_w}}{cells} {rej} {fastest:>10} {best_smooth:>10}")
    return "\n".join(lines)


def write_plot(report: dict[str, Any], path: Path) -> None:
    """Bar charts of completion, idle (95% CIs) and max jump per method, as a PNG."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(report["methods"])
    e = report["methods"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, title in ((axes[0], "completion", "completion (s)"), (axes[1], "idle", "idle (s)")):
        vals = np.array([e[n][f"{key}_s"] for n in names])
        ci = np.array([e[n][f"{key}_ci95"] for n in names])
        ax.bar(names, vals, yerr=[vals - ci[:, 0], ci[:, 1] - vals], capsize=3, color="tab:blue")
        ax.set_title(title)
    axes[2].bar(names, [e[n]["max_jump"] for n in names], color="tab:orange")
    axes[2].axhline(report["setting"]["jump_tolerance_rad"], color="k", ls="--", lw=1, label="tolerance")
    axes[2].set_title("largest command jump at switches (rad)")
    axes[2].legend()
    for ax in axes:
        ax.tick_params(axis="x", rotation=45)
    s = report["setting"]
    fig.suptitle(f"r2c bench etca: latency {s['latency_ms']:.0f} ms, jitter {s['jitter_sigma']}, n={s['episodes']}")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="r2c bench etca",
        description="Asynchronous chunk execution on a simulated 7-joint arm: ETCA vs sync and baselines.",
    )
    p.add_argument("--latency-ms", type=float, default=478.0, help="mean inference latency (paper: 244, 478)")
    p.add_argument("--jitter", type=float, default=0.0, help="lognormal log-sd of the latency (0 = fixed)")
    p.add_argument("--tail-prob", type=float, default=0.05, help="with --jitter: chance of a stall")
    p.add_argument("--tail-scale", type=float, default=2.5, help="with --jitter: latency multiplier of a stall")
    p.add_argument("--episodes", type=int, default=20, help="paired episodes per method")
    p.add_argument(
        "--seed",
        type=int,
        default=REPORT_SEED,
        help=f"episode seed: {REPORT_SEED} = the report seed (default), {TUNE_SEED} = the seed ETCA was tuned on",
    )
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS), help=f"comma list of: {', '.join(METHODS)}")
    p.add_argument("--mode-prob", type=float, default=0.5, help="chance an uncommitted plan picks the 2nd side")
    p.add_argument("--replan-steps", type=int, default=10, help="commands per chunk before the next observation")
    p.add_argument("--max-duration", type=float, default=60.0, help="episode time limit (s)")
    p.add_argument("--lag-s", type=float, default=0.1, help="tracking lag time constant of the arm (s)")
    p.add_argument(
        "--grid",
        action="store_true",
        help="run every condition of latency (244, 478 ms) x jitter (0, 0.5) x lag (0.03, 0.1, 0.2 s) x "
        "mode-prob (0.5, 0) and print one row per condition (the other options still apply)",
    )
    d = ETCAConfig()
    g = p.add_argument_group("ETCA settings (defaults: ETCAConfig)")
    g.add_argument("--lambda-time", type=float, default=d.lambda_time, help="time-prior weight per index")
    g.add_argument("--lambda-dir", type=float, default=d.lambda_dir, help="direction-term weight")
    g.add_argument("--max-path-error", type=float, default=d.max_path_error, help="rad")
    g.add_argument("--max-end-error", type=float, default=d.max_end_error, help="rad")
    g.add_argument("--margin", type=float, default=d.margin, help="distinctness margin (cost units, rad)")
    g.add_argument("--blend-steps", type=int, default=d.blend_steps, help="blend length (also skip_blend)")
    p.add_argument("--json", type=Path, help="write the report here")
    p.add_argument("--plot", type=Path, help="write a PNG plot here")
    return p


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    check_output_file(args.plot, "--plot")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise R2CError(f"unknown method(s) {', '.join(bad) or '(none)'}; choose from: {', '.join(METHODS)}.")
    if args.latency_ms <= 0 or args.jitter < 0 or args.episodes < 1 or not 0 <= args.mode_prob <= 1:
        raise R2CError("--latency-ms must be > 0, --jitter >= 0, --episodes >= 1 and --mode-prob in [0, 1].")
    if args.lag_s <= 0:
        raise R2CError(f"--lag-s must be > 0, got {args.lag_s}.")
    if args.replan_steps < 1 or args.max_duration <= 0 or not 0 <= args.tail_prob <= 1 or args.tail_scale < 1:
        raise R2CError("--replan-steps >= 1, --max-duration > 0, --tail-prob in [0, 1], --tail-scale >= 1 needed.")
    cfg = BenchConfig(
        latency_ms=args.latency_ms,
        jitter=args.jitter,
        tail_prob=args.tail_prob,
        tail_scale=args.tail_scale,
        episodes=args.episodes,
        seed=args.seed,
        max_duration_s=args.max_duration,
        replan_steps=args.replan_steps,
        mode_prob=args.mode_prob,
        arm=ArmConfig(kp=1.0 / args.lag_s),
        etca=ETCAConfig(
            lambda_time=args.lambda_time,
            lambda_dir=args.lambda_dir,
            max_path_error=args.max_path_error,
            max_end_error=args.max_end_error,
            margin=args.margin,
            blend_steps=args.blend_steps,
        ),
    )
    if args.grid:
        report = run_grid(cfg, methods)
        print(format_grid(report))
    else:
        report = run_benchmark(cfg, methods)
        print(format_table(report))
    if args.json:
        atomic_write_json(args.json, report)
        print(f"wrote {args.json}")
    if args.plot:
        write_plot(report, args.plot)  # with --grid: the condition closest to the other options
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))


__all__ = [
    "GRID",
    "REPORT_SEED",
    "TUNE_SEED",
    "BenchConfig",
    "EpisodeResult",
    "format_grid",
    "format_table",
    "grid_configs",
    "main",
    "run_benchmark",
    "run_episode",
    "run_grid",
]
