"""`r2c libero rollout`: closed-loop success of a nominal-camera policy under camera shifts, with and without CoRe.

For every displacement and episode index the scene (initial state, object placement) and the moved camera
(a seeded position ``d`` metres from the nominal one, aimed at the table centre as in `r2c libero shifts`) are
fixed; every condition then runs the same episode from the same simulator state, so conditions are compared
on identical episodes. Each finished episode is appended to ``episodes.jsonl`` at once: an interrupted run
resumes where it stopped. The summary (success rate and Wilson 95 % interval per condition and displacement)
goes to ``rollout.json`` (`--json`), ``table.md`` and ``success.png``; a few episodes are saved as videos of
what the policy saw under each condition. See docs/policy.md.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_json, atomic_write_text
from r2c.errors import R2CError
from r2c.libero.env import AGENTVIEW, LiberoScene, resolve_task
from r2c.libero.selection import parse_index_list
from r2c.libero.statistics import wilson_interval

DEFAULT_POLICY = Path("export/policy-libero")
DEFAULT_DISPLACEMENTS = (0.0, 0.1, 0.2, 0.3, 0.5)
DEFAULT_CONDITIONS = ("raw", "telea", "r2c", "r2c-ref", "telea-est", "r2c-est", "r2c-ref-est")
DEFAULT_MODELS = {"r2c": Path("export/r2c-fast-mask-libero.onnx"), "r2c-ref": Path("export/r2c-fast-ref-libero.onnx")}
EPISODES_FILE = "episodes.jsonl"
CAMERA_TRIES = 60


@dataclass(frozen=True)
class RolloutConfig:
    """Everything that fixes the episodes (a resumed run must match it)."""

    policy: str
    suite: str
    task: int
    init_states: tuple[int, ...]
    episodes: int
    displacements: tuple[float, ...]
    conditions: tuple[str, ...]
    max_frames: int
    fps: int
    control_freq: int
    seed: int
    models: dict[str, str]
    references: str
    execution: tuple[str, ...] = ()
    latency_ms: tuple[float, ...] = ()
    pose_references: int = 2

    def modes(self) -> list[tuple[str, float]]:
        """(execution method, latency ms) pairs; ("direct", 0) = LeRobot's own action queue, no latency."""
        if not self.execution:
            return [("direct", 0.0)]
        return [(m, lat) for m in self.execution for lat in self.latency_ms]

    def key(self) -> str:
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: displacement index/value and episode index (its state, placement and camera follow)."""

    displacement: float
    index: int


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def load_references(source: str | Path, size: tuple[int, int], count: int = 24) -> list[np.ndarray]:
    """Training-camera frames: PNGs in a folder, or the first frames of ``count`` episodes of a LeRobot dataset."""
    import cv2

    source = Path(source)
    if not source.exists():
        raise R2CError(f"reference source {source} does not exist.")
    frames: list[np.ndarray] = []
    if (source / "meta" / "info.json").is_file():
        from r2c.data.lerobot_source import open_source, read_frames

        dataset = open_source(None, source)
        camera = dataset.resolve_camera("observation.images.agentview")
        episodes = list(dataset.episode_indices)
        picked = [episodes[i] for i in np.linspace(0, len(episodes) - 1, min(count, len(episodes))).astype(int)]
        for episode in dict.fromkeys(picked):
            frames += [image for _, image in read_frames(dataset.episode_source(episode, camera), [0], size)]
    else:
        for png in sorted(source.glob("*.png"))[:count]:
            image = cv2.imread(str(png), cv2.IMREAD_COLOR)
            if image is None:
                raise R2CError(f"cannot read reference image {png}.")
            frames.append(np.ascontiguousarray(image[:, :, ::-1]))
    if not frames:
        raise R2CError(f"no reference frames found in {source}.")
    bad = [f.shape for f in frames if f.shape != (*size, 3)]
    if bad:
        raise R2CError(f"reference frames are {bad[0][:2]}, the policy's camera is {size}.")
    return frames


# ------------------------------------------------------------------------------------------------ one worker
class _Worker:
    """A simulator, the policy and every condition's view transform, in one process."""

    def __init__(self, config: RolloutConfig, threads: int = 1) -> None:
        from r2c.libero.policy import LeRobotPolicy
        from r2c.libero.views import ViewCondition, parse_condition
        from r2c.runtime.restorer import Restorer

        self.config = config
        self.policy = LeRobotPolicy(config.policy, threads=threads)
        _, h, w = self.policy.image_shape
        self.size = (h, w)
        self.scene = LiberoScene(resolve_task(config.suite, config.task), h, w, config.control_freq)
        K = self.scene.intrinsics(AGENTVIEW)
        needs_refs = any(c.startswith("r2c-ref") or c.endswith("-est") for c in config.conditions)
        references = load_references(config.references, self.size) if needs_refs else []
        restorers = {m: Restorer(p, threads=threads) for m, p in config.models.items()}
        self.views = {}
        for name in config.conditions:
            method, _ = parse_condition(name)
            self.views[name] = ViewCondition(
                name, K, self.size, restorers.get(method), references, pose_references=config.pose_references
            )

    def _camera(self, spec: EpisodeSpec) -> np.ndarray:
        """The moved camera's T_world_cam for this episode (nominal for 0 m), views the scene blocks skipped."""
        from r2c.libero.shifts import shifted_pose, table_target, view_is_usable

        T_nom = self.scene.pose(AGENTVIEW)
        if spec.displacement == 0:
            return T_nom
        target = table_target(T_nom, self.scene.surface_height)
        rng = np.random.default_rng(_seed(self.config.seed, spec.index, round(spec.displacement * 1000), 2))
        for _ in range(CAMERA_TRIES):
            T, _ = shifted_pose(T_nom, target, spec.displacement, rng, self.scene.surface_height)
            self.scene.set_pose(AGENTVIEW, T)
            view = self.scene.render_rgbd(AGENTVIEW)
            if view_is_usable(view.depth, float(np.linalg.norm(target - T[:3, 3]))):
                return T
        raise R2CError(f"found no unblocked camera {spec.displacement} m from the nominal one.")

    def _direct(
        self, task: Any, view_fn: Any, T_dst_src: np.ndarray, frames: list[np.ndarray] | None
    ) -> dict[str, Any]:
        """One episode with LeRobot's own action queue (``select_action`` every frame, no added latency)."""
        from r2c.libero.expert import osc_from_target

        cfg = self.config
        steps_per_frame = cfg.control_freq // cfg.fps
        self.policy.reset()
        for frame in range(cfg.max_frames):
            view = self.scene.render_rgbd(AGENTVIEW)
            if frame == 0:
                view_fn.start(view, T_dst_src)
            image = view_fn(view)
            if frames is not None:
                frames.append(image)
            action = self.policy.act(image, self.scene.joint_state())
            for _ in range(steps_per_frame):
                self.scene.step(osc_from_target(self.scene, action))
            if task.touched():
                return {"success": True, "frames": frame + 1, "completion_s": (frame + 1) / cfg.fps}
        return {"success": False, "frames": cfg.max_frames, "completion_s": None}

    def _executed(
        self, task: Any, view_fn: Any, T_dst_src: np.ndarray, method: str, latency_ms: float
    ) -> dict[str, Any]:
        """One episode through r2c's asynchronous executor with ``method`` and a fixed inference latency."""
        from r2c.libero.execution import run_execution

        cfg = self.config
        result = run_execution(
            self.scene, task, view_fn, self.policy, T_dst_src, method, latency_ms / 1000.0,
            cfg.max_frames / cfg.fps, cfg.fps, cfg.control_freq,
        )  # fmt: skip
        return {
            "success": result.success, "frames": round(result.completion_s * cfg.fps),
            "completion_s": result.completion_s if result.success else None, "idle_s": result.idle_s,
            "rejections": result.rejections, "arrivals": result.arrivals,
        }  # fmt: skip

    def run(self, spec: EpisodeSpec, video_conditions: Sequence[str] = ()) -> list[dict[str, Any]]:
        """Run every condition on the episode ``spec``; returns one record per condition."""
        from r2c.libero.expert import start_touch_episode

        cfg = self.config
        state = cfg.init_states[spec.index % len(cfg.init_states)]
        task, _ = start_touch_episode(self.scene, state, _seed(cfg.seed, spec.index, 1))
        sim_state = self.scene.get_state()
        T_nom = self.scene.pose(AGENTVIEW)
        T_cam = self._camera(spec)
        T_dst_src = np.linalg.inv(T_nom) @ T_cam
        records = []
        for name, view_fn in self.views.items():
            for mode, latency_ms in cfg.modes():
                self.scene.set_state(sim_state)
                self.scene.set_pose(AGENTVIEW, T_cam)
                started = time.perf_counter()
                self.policy.inference_ms.clear()
                frames: list[np.ndarray] = []
                if mode == "direct":
                    outcome = self._direct(task, view_fn, T_dst_src, frames if name in video_conditions else None)
                else:
                    outcome = self._executed(task, view_fn, T_dst_src, mode, latency_ms)
                records.append({
                    "condition": name, "mode": mode, "latency_ms": latency_ms, "displacement": spec.displacement,
                    "episode": spec.index, "init_state": state, **outcome,
                    "seconds": round(time.perf_counter() - started, 2),
                    "policy_ms_median": round(float(np.median(self.policy.inference_ms)), 2)
                    if self.policy.inference_ms else None,
                    "camera_moved_m": round(float(np.linalg.norm(T_cam[:3, 3] - T_nom[:3, 3])), 4),
                    **view_fn.summary(), "_video": frames,
                })  # fmt: skip
        return records


_WORKER: _Worker | None = None


def _init_worker(config: RolloutConfig) -> None:
    global _WORKER
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER = _Worker(config, threads=1)


def _run_spec(args: tuple[EpisodeSpec, tuple[str, ...]]) -> list[dict[str, Any]]:
    assert _WORKER is not None
    return _WORKER.run(*args)


# ------------------------------------------------------------------------------------------------ reporting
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


# ------------------------------------------------------------------------------------------------ the command
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c libero rollout",
        description="Closed-loop success of a policy trained at the nominal camera when the camera is moved: raw "
        "view, re-render + Telea, re-render + R2C, re-render + reference-guided R2C, with the true or the estimated "
        "camera pose.",
    )
    parser.add_argument("--policy", type=Path, default=DEFAULT_POLICY, help="saved LeRobot policy folder")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per displacement (default %(default)s)")
    parser.add_argument(
        "--displacements", nargs="+", type=float, default=list(DEFAULT_DISPLACEMENTS), metavar="M",
        help="camera displacements in metres (default 0.0 0.1 0.2 0.3 0.5)",
    )  # fmt: skip
    parser.add_argument(
        "--conditions", nargs="+", default=list(DEFAULT_CONDITIONS),
        help="conditions (default: all); '-est' = with the estimated camera pose",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="also write the summary JSON here")
    parser.add_argument("--out", type=Path, default=Path("outputs/rollout"), help="results folder (resumable)")
    parser.add_argument("--suite", default="libero_object", help="LIBERO suite of the touch task")
    parser.add_argument("--task", type=int, default=0, help="task index (default %(default)s)")
    parser.add_argument(
        "--init-states", nargs="+", default=["40-49"],
        help="initial states (default 40-49: never used by the demonstrations, which use 0-39)",
    )  # fmt: skip
    parser.add_argument("--max-frames", type=int, default=50, help="frames before an episode fails (default 50)")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODELS["r2c"], help="image-only R2C model")
    parser.add_argument("--ref-model", type=Path, default=DEFAULT_MODELS["r2c-ref"], help="reference-guided model")
    parser.add_argument(
        "--references", type=Path, default=None,
        help="training-camera frames (PNG folder or LeRobot dataset); default: the policy's references/ folder",
    )  # fmt: skip
    parser.add_argument(
        "--execution", nargs="+", default=[], metavar="METHOD",
        help="run through r2c's asynchronous executor instead: sync, skip and/or etca (needs --latency-ms)",
    )  # fmt: skip
    parser.add_argument("--latency-ms", nargs="+", type=float, default=[], help="inference latencies to inject (ms)")
    parser.add_argument(
        "--pose-references", type=int, default=2, help="reference frames the pose estimator matches (default 2)"
    )
    parser.add_argument("--videos", type=int, default=2, help="episodes saved as videos per displacement")
    parser.add_argument("--workers", type=int, default=1, help="simulator processes (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of placements and camera positions")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _validate(args: argparse.Namespace) -> RolloutConfig:
    from r2c.libero.views import parse_condition

    if not args.policy.is_dir():
        raise R2CError(f"policy folder {args.policy} does not exist.")
    if min(args.episodes, args.max_frames, args.workers, args.pose_references) < 1:
        raise R2CError("--episodes, --max-frames, --workers and --pose-references must be at least 1.")
    if any(not 0 <= d <= 2 for d in args.displacements):
        raise R2CError("--displacements must be between 0 and 2 metres.")
    methods = {parse_condition(c)[0] for c in args.conditions}
    models = {}
    for method, path in (("r2c", args.model), ("r2c-ref", args.ref_model)):
        if method in methods:
            if not path.is_file():
                raise R2CError(f"R2C model {path} does not exist (needed by condition '{method}').")
            models[method] = str(path)
    from r2c.libero.execution import EXECUTION_METHODS

    bad = [m for m in args.execution if m not in EXECUTION_METHODS]
    if bad:
        raise R2CError(f"unknown execution method '{bad[0]}'; choose from: {', '.join(EXECUTION_METHODS)}.")
    if bool(args.execution) != bool(args.latency_ms) or any(not 0 <= lat <= 10000 for lat in args.latency_ms):
        raise R2CError("--execution and --latency-ms go together; latencies are 0..10000 ms.")
    references = args.references or args.policy / "references"
    resolve_task(args.suite, args.task)
    states = tuple(parse_index_list(args.init_states, "initial state"))
    return RolloutConfig(
        policy=str(args.policy), suite=args.suite, task=args.task, init_states=states, episodes=args.episodes,
        displacements=tuple(round(float(d), 3) for d in args.displacements),
        conditions=tuple(dict.fromkeys(args.conditions)), max_frames=args.max_frames, fps=10, control_freq=20,
        seed=args.seed, models=models, references=str(references), execution=tuple(dict.fromkeys(args.execution)),
        latency_ms=tuple(dict.fromkeys(float(x) for x in args.latency_ms)), pose_references=args.pose_references,
    )  # fmt: skip


def _done(path: Path, key: str) -> list[dict[str, Any]]:
    """Records of an earlier run of the same configuration (a torn last line is dropped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):
            row = json.loads(line)
            if row.get("config") == key:
                out.append(row)
    return out


def run(config: RolloutConfig, out: Path, workers: int = 1, videos: int = 2, quiet: bool = False) -> dict[str, Any]:
    """Run (or finish) the rollout into ``out``; returns the summary."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    key = config.key()
    atomic_write_json(out / "config.json", {"key": key, **asdict(config)})
    log = out / EPISODES_FILE
    records = _done(log, key)
    have = {(r["displacement"], r["episode"]) for r in records}
    per_spec = len(config.conditions) * len(config.modes())
    have = {k for k in have if sum((r["displacement"], r["episode"]) == k for r in records) >= per_spec}
    records = [r for r in records if (r["displacement"], r["episode"]) in have]
    specs = [EpisodeSpec(d, k) for d in config.displacements for k in range(config.episodes) if (d, k) not in have]
    jobs = [(s, config.conditions if s.index < videos else ()) for s in specs]
    (out / "videos").mkdir(exist_ok=True)
    bar = tqdm(total=len(specs), unit="episode", disable=quiet, desc="rollout")

    def results() -> Iterator[list[dict[str, Any]]]:
        if workers == 1:
            _init_worker(config)
            try:
                for job in jobs:
                    yield _run_spec(job)
            finally:
                if _WORKER is not None:
                    _WORKER.scene.close()
        else:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(workers, _init_worker, (config,)) as pool:
                yield from pool.imap_unordered(_run_spec, jobs)

    with log.open("a") as handle:
        for rows in results():
            for row in rows:
                frames = row.pop("_video")
                if frames:
                    name = f"{row['condition']}_{row['displacement']:.1f}m_ep{row['episode']}.mp4"
                    _write_video(frames, out / "videos" / name, config.fps)
                row["config"] = key
                handle.write(json.dumps(row) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
            records += rows
            bar.update(1)
    bar.close()
    summary = summarise(records, config)
    atomic_write_json(out / "rollout.json", summary)
    atomic_write_text(out / "table.md", markdown_table(summary, config))
    if summary["success"]:
        _plot(summary, config, out / "success.png")
    return summary


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    config = _validate(args)
    summary = run(config, args.out, workers=args.workers, videos=args.videos, quiet=args.quiet)
    if args.json is not None:
        atomic_write_json(args.json, summary)
    print(markdown_table(summary, config), end="")
    print(f"results: {args.out}/ (rollout.json, table.md, success.png, videos/)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
