"""`r2c libero execution`: a LeRobot LIBERO policy through r2c's executor under inference latency.

`lerobot-eval` runs a policy synchronously with no latency. Here the same policy, the same env
(`--env.type=r2c_libero`: LIBERO's own tasks and success predicate, a moved agentview camera and the view the
policy sees) and the same episodes run through :class:`r2c.runtime.AsyncExecutor` on a simulated clock, with
a fixed inference latency (the paper's CoRe latency is 478 ms): ``sync`` executes ``n_action_steps`` rows of a
chunk and waits for the next, ``skip`` keeps executing while inferring and drops the rows already in the past
(LeRobot's asynchronous client), ``etca`` resumes after the chunk prefix that matches the measured
end-effector path, or rejects the chunk.

LeRobot's LIBERO policies command relative OSC deltas, not states. For ETCA to compare a chunk with what the
robot did, each chunk is given the end-effector path it implies: the position at capture plus the running sum
of the position deltas times robosuite's OSC scale (:data:`r2c.libero.motion.OSC_POS_SCALE` metres per unit)
times a tracking gain. The arm covers far less than the commanded offset in one 50 ms step (about a fifth of
it, fitted on the scripted expert's episodes: :data:`DEFAULT_GAIN`), and the share changes with the motion, so
the gain is re-fitted from the last :data:`GAIN_WINDOW` executed steps (least squares of the measured motion on
the commanded one) whenever the arm moved enough to tell. A chunk row is then ``[x, y, z, a_0..a_6]``: ETCA
matches columns 0-2 against the measured path, the robot executes columns 3-9. Row 0 is the capture state with
a zero delta, because the executor starts a chunk after its row 0.

Each simulated tick is one 20 Hz control step; a tick with no row to execute holds the arm (zero delta, the last
gripper command) and counts as idle. Every method gets the same budget of control steps (``--budget`` times
LeRobot's episode length), so a waiting method is not failed by the clock alone.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from r2c.errors import R2CError

METHODS = ("sync", "skip", "etca")
DEFAULT_GAIN = 0.19  # measured motion per commanded OSC offset, least squares over a scripted expert episode
GAIN_WINDOW = 20  # executed steps the gain is fitted on
MIN_GAIN_MOTION = 0.01  # metres of commanded motion in the window below which the fit keeps the last gain
PATH_COLUMNS = (0, 1, 2)  # chunk columns holding the implied end-effector position (metres)
ACTION_DIM = 7


def chunk_with_path(actions: np.ndarray, eef_at_capture: np.ndarray, pos_scale: float) -> np.ndarray:
    """Relative OSC actions (N, 7) -> executor chunk (N + 1, 10): ``[x, y, z, action]`` rows.

    Row 0 is ``eef_at_capture`` (3,) metres with a zero motion and the first row's gripper command; row ``i >= 1``
    carries ``actions[i - 1]`` and the position it is expected to reach, ``eef + pos_scale * sum(actions[:i, :3])``.
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != ACTION_DIM or actions.shape[0] < 1:
        raise R2CError(f"a LIBERO policy's chunk must be (N, {ACTION_DIM}) relative actions, got {actions.shape}.")
    eef = np.asarray(eef_at_capture, dtype=np.float64).reshape(3)
    path = eef + pos_scale * np.cumsum(actions[:, :3], axis=0)
    first = np.zeros(ACTION_DIM)
    first[6] = actions[0, 6]
    rows = np.concatenate([np.concatenate([eef, first])[None], np.concatenate([path, actions], axis=1)])
    return rows


def _batched(tree: Any) -> Any:
    """A gym observation of one env as a vector env of one returns it: every array with a leading axis of 1."""
    if isinstance(tree, dict):
        return {k: _batched(v) for k, v in tree.items()}
    if isinstance(tree, np.ndarray):
        return tree[None]
    return np.asarray([tree])


class LeRobotChunker:
    """A LeRobot policy folder as the executor's policy: LeRobot's own processors, whole chunks.

    ``prepare(observation, task)`` (main thread) turns one env observation into the policy's batch as
    `lerobot-eval` does (``preprocess_observation``, the env's processor, the policy's preprocessor);
    ``__call__(prepared)`` (the executor's worker thread) predicts the chunk and returns it with its path.
    """

    def __init__(self, policy_path: str | Path, env_cfg: Any, pos_scale: float) -> None:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.envs.factory import make_env_pre_post_processors
        from lerobot.policies import make_policy, make_pre_post_processors

        path = str(policy_path)
        cfg = PreTrainedConfig.from_pretrained(path)
        cfg.pretrained_path = path
        cfg.device = "cpu"
        self.policy = make_policy(cfg=cfg, env_cfg=env_cfg)
        self.policy.eval()
        self.pre, self.post = make_pre_post_processors(
            policy_cfg=cfg, pretrained_path=path, preprocessor_overrides={"device_processor": {"device": "cpu"}}
        )
        self.env_pre, self.env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
        if not hasattr(self.policy, "predict_action_chunk"):
            raise R2CError(f"the policy at {path} has no predict_action_chunk; it cannot run through the executor.")
        self.pos_scale = pos_scale
        self.n_action_steps = int(getattr(cfg, "n_action_steps", 10))

    def prepare(self, observation: dict[str, Any], task: str) -> dict[str, Any]:
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation(_batched(observation))
        batch["task"] = [task]
        batch = self.pre(self.env_pre(batch))
        eef = np.asarray(observation["robot_state"]["eef"]["pos"], dtype=np.float64)
        return {"batch": batch, "eef": eef, "gain": DEFAULT_GAIN}

    def __call__(self, prepared: dict[str, Any]) -> np.ndarray:
        import torch
        from lerobot.utils.constants import ACTION

        with torch.inference_mode():
            chunk = self.policy.predict_action_chunk(prepared["batch"])  # (1, N, 7), normalised
            rows = [self.env_post({ACTION: self.post(chunk[:, i])})[ACTION] for i in range(chunk.shape[1])]
        actions = torch.cat(rows).float().cpu().numpy()
        return chunk_with_path(actions, prepared["eef"], self.pos_scale * float(prepared["gain"]))


class EnvRobot:
    """:class:`~r2c.runtime.executor.Robot` over one ``ShiftedLiberoEnv`` (LeRobot's LIBERO env, camera moved)."""

    def __init__(self, env: Any, chunker: LeRobotChunker, observation: dict[str, Any], max_steps: int) -> None:
        self.env, self.chunker = env, chunker
        self.observation = observation
        self.max_steps = max_steps
        self.steps = 0
        self.success_step: int | None = None
        self._command: np.ndarray | None = None
        self._gripper = -1.0  # LIBERO starts with the gripper open
        self._carry = 0.0
        self.done = False
        self.gain = DEFAULT_GAIN
        self._moves: list[tuple[np.ndarray, np.ndarray]] = []  # (measured, commanded) motion of executed steps

    def observe(self) -> dict[str, Any]:
        prepared = self.chunker.prepare(self.observation, self.env.task_description)
        prepared["gain"] = self.gain
        return prepared

    def _fit_gain(self) -> None:
        """Least-squares gain of the measured end-effector motion on the commanded one, last GAIN_WINDOW steps."""
        moves = self._moves[-GAIN_WINDOW:]
        measured = np.array([m for m, _ in moves])
        commanded = np.array([c for _, c in moves])
        if float(np.linalg.norm(commanded, axis=1).sum()) < MIN_GAIN_MOTION:
            return  # the arm was told to hold still: nothing to fit, keep the last gain
        denom = float((commanded * commanded).sum())
        self.gain = float(np.clip((measured * commanded).sum() / denom, 0.02, 1.0))

    def read_joints(self) -> np.ndarray:
        return np.asarray(self.observation["robot_state"]["eef"]["pos"], dtype=np.float64)

    def send(self, command: np.ndarray) -> None:
        self._command = np.asarray(command, dtype=np.float64)[len(PATH_COLUMNS) :]

    def advance(self, t0: float, t1: float) -> None:
        """Step the env over [t0, t1) at 20 Hz: the row sent this tick, else hold (zero delta, last gripper)."""
        self._carry += (t1 - t0) * 20.0
        steps = int(self._carry + 1e-9)
        self._carry -= steps
        for _ in range(steps):
            if self.done:
                return
            if self._command is None:
                action = np.zeros(ACTION_DIM)
                action[6] = self._gripper
            else:
                action = self._command
                self._gripper = float(action[6])
            self._command = None  # a relative command is one step's motion: never repeated
            before = self.read_joints()
            self.observation, _, terminated, _, info = self.env.step(action.astype(np.float32))
            self._moves.append((self.read_joints() - before, self.chunker.pos_scale * action[:3]))
            if len(self._moves) > GAIN_WINDOW:
                self._moves.pop(0)
            self._fit_gain()
            self.steps += 1
            if info.get("is_success"):
                self.success_step = self.steps
            self.done = bool(info.get("is_success")) or bool(terminated) or self.steps >= self.max_steps


@dataclass(frozen=True)
class ExecutionConfig:
    """One `r2c libero execution` run (the results folder's ``config.json``)."""

    policy: str
    suite: str
    task_ids: tuple[int, ...]
    episodes: int
    shift: float
    view: str
    pose: str
    methods: tuple[str, ...]
    latency_ms: float
    size: int
    budget: float
    camera_seed: int
    seed: int


def run_episode(env: Any, chunker: LeRobotChunker, episode: int, method: str, cfg: ExecutionConfig) -> dict[str, Any]:
    """One episode (initial state ``episode``) under ``method``; the record of the results file."""
    from r2c.runtime.etca import ETCAConfig
    from r2c.runtime.executor import AsyncExecutor, ExecutorConfig, SimClock

    env.init_state_id = episode
    observation, _ = env.reset(seed=cfg.seed + episode)
    max_steps = round(cfg.budget * env._max_episode_steps)
    robot = EnvRobot(env, chunker, observation, max_steps)
    clock = SimClock()
    clock.add_listener(robot.advance)
    chunker.policy.reset()
    executor = AsyncExecutor(
        robot, chunker, clock,
        ExecutorConfig(method=method, fps=20.0, replan_steps=chunker.n_action_steps,
                       etca=ETCAConfig(arm_joints=PATH_COLUMNS)),
        latency=lambda: cfg.latency_ms / 1000.0, done=lambda: robot.done,
    )  # fmt: skip
    log = executor.run(max_steps / 20.0 + 1.0)
    success = robot.success_step is not None
    return {
        "task_id": int(env.task_id), "episode": episode, "method": method, "latency_ms": cfg.latency_ms,
        "success": success, "steps": robot.steps,
        "completion_s": robot.success_step / 20.0 if success else None,
        "idle_s": round(log.idle_s, 3), "rejections": log.rejections, "arrivals": len(log.arrivals),
        "camera_moved_m": round(float(getattr(env, "camera_moved_m", 0.0)), 4),
    }  # fmt: skip


def summarise(records: list[dict[str, Any]], cfg: ExecutionConfig) -> dict[str, Any]:
    """Success, paired completion and idle time per method, over all tasks and per task."""
    from r2c.libero.rollout_report import paired_completion
    from r2c.libero.statistics import wilson_interval

    def cell(rows: list[dict[str, Any]]) -> dict[str, Any]:
        by_method = {m: [r for r in rows if r["method"] == m] for m in cfg.methods}
        # Pair across tasks too: an episode is (task, initial state).
        keyed = {m: [{**r, "episode": (r["task_id"], r["episode"])} for r in rs] for m, rs in by_method.items()}
        paired, n_paired = paired_completion(keyed)
        out: dict[str, Any] = {}
        for m, rs in by_method.items():
            if not rs:
                continue
            hits = sum(bool(r["success"]) for r in rs)
            entry = {
                "n": len(rs), "success": round(hits / len(rs), 4),
                "interval95": [round(x, 4) for x in wilson_interval(hits, len(rs))],
                "completion_paired_s": paired.get(m), "paired_episodes": n_paired,
                "idle_s": round(float(np.mean([r["idle_s"] for r in rs])), 3),
                "rejections": round(float(np.mean([r["rejections"] for r in rs])), 2),
            }  # fmt: skip
            if m != "sync" and paired.get("sync"):
                entry["completion_reduction_vs_sync"] = round(1.0 - paired[m] / paired["sync"], 4)
            out[m] = entry
        return out

    return {
        "overall": cell(records),
        "per_task": {str(t): cell([r for r in records if r["task_id"] == t]) for t in cfg.task_ids},
        "config": asdict(cfg),
    }


def markdown(summary: dict[str, Any]) -> str:
    cfg = summary["config"]
    lines = [
        f"{cfg['suite']} tasks {cfg['task_ids']}, view {cfg['view']} at {cfg['shift']} m, latency "
        f"{cfg['latency_ms']:g} ms, {cfg['episodes']} episodes per task (the same in every method)",
        "",
        "| method | success | completion, paired (s) | vs sync | idle (s) | chunks rejected |",
        "|---|---|---|---|---|---|",
    ]
    for m, e in summary["overall"].items():
        lo, hi = e["interval95"]
        done = e["completion_paired_s"]
        paired = "-" if done is None else f"{done:.2f} (n={e['paired_episodes']})"
        red = e.get("completion_reduction_vs_sync")
        lines.append(
            f"| {m} | {100 * e['success']:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}] | {paired} | "
            f"{'-' if red is None else f'{100 * red:.1f} % sooner'} | {e['idle_s']:.2f} | {e['rejections']:.2f} |"
        )
    lines.append("")
    lines.append("Completion: time to LIBERO's success predicate on the simulated clock, over the episodes every "
                 "method completed.")
    return "\n".join(lines) + "\n"


def run(cfg: ExecutionConfig, out: Path, quiet: bool = False) -> dict[str, Any]:
    """Every (task, episode, method); resumes from ``out/episodes.jsonl``. Writes summary.json and table.md."""
    from tqdm import tqdm

    from r2c.atomic import atomic_write_text
    from r2c.lerobot.libero_config import R2CLiberoEnvConfig
    from r2c.libero.motion import OSC_POS_SCALE

    out.mkdir(parents=True, exist_ok=True)
    config_path = out / "config.json"
    text = json.dumps(asdict(cfg), indent=2)
    if config_path.is_file() and config_path.read_text() != text:
        raise R2CError(f"{out} holds a run with other settings (config.json); choose a new --out.")
    atomic_write_text(config_path, text)
    log = out / "episodes.jsonl"
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.is_file() else []
    have = {(r["task_id"], r["episode"], r["method"]) for r in records}
    todo = [(t, e, m) for t in cfg.task_ids for e in range(cfg.episodes) for m in cfg.methods if (t, e, m) not in have]
    bar = tqdm(total=len(todo), unit="episode", desc="execution", disable=quiet)
    for task in cfg.task_ids:
        jobs = [(e, m) for t, e, m in todo if t == task]
        if not jobs:
            continue
        env_cfg = R2CLiberoEnvConfig(
            task=cfg.suite, task_ids=[task], shift=cfg.shift, view=cfg.view, pose=cfg.pose,
            camera_seed=cfg.camera_seed, observation_height=cfg.size, observation_width=cfg.size,
        )  # fmt: skip
        vec = env_cfg.create_envs(n_envs=1)[cfg.suite][task]
        env = vec.envs[0]
        chunker = LeRobotChunker(cfg.policy, env_cfg, OSC_POS_SCALE)
        try:
            with log.open("a") as handle:
                for episode, method in jobs:
                    record = run_episode(env, chunker, episode, method, cfg)
                    handle.write(json.dumps(record) + "\n")  # one whole line per episode: a kill keeps the rest
                    handle.flush()
                    os.fsync(handle.fileno())
                    records.append(record)
                    bar.update(1)
        finally:
            vec.close()
    bar.close()
    summary = summarise(records, cfg)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "table.md", markdown(summary))
    return summary


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="r2c libero execution", description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="LeRobot LIBERO policy folder (export/policy-libero-object)")
    parser.add_argument("--out", type=Path, required=True, help="results folder (an existing one is resumed)")
    parser.add_argument("--suite", default="libero_object")
    parser.add_argument("--task-ids", type=int, nargs="+", default=[0])
    parser.add_argument("--episodes", type=int, default=5, help="episodes per task (initial states 0..N-1)")
    parser.add_argument("--shift", type=float, default=0.0, help="agentview camera move, metres")
    parser.add_argument("--view", default="nominal", help="the view the policy gets (as --env.view)")
    parser.add_argument("--pose", default="true", choices=("true", "estimated"))
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--latency-ms", type=float, default=478.0, help="inference latency (the paper's: 478)")
    parser.add_argument("--size", type=int, default=128, help="observation height and width (the policy's)")
    parser.add_argument("--budget", type=float, default=2.0,
                        help="control steps allowed per episode, as a multiple of LeRobot's episode length")
    parser.add_argument("--camera-seed", type=int, default=0)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--quiet", action="store_true")
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    from r2c.lerobot.libero_env import VIEWS

    if args.view not in VIEWS:
        raise R2CError(f"unknown --view '{args.view}'; choose one of: {', '.join(VIEWS)}.")
    if args.episodes < 1 or args.latency_ms < 0 or args.budget <= 0 or args.size < 16:
        raise R2CError("--episodes must be >= 1, --latency-ms >= 0, --budget > 0 and --size >= 16.")
    if not (Path(args.policy) / "config.json").is_file():
        raise R2CError(f"--policy {args.policy} is not a LeRobot policy folder (it has no config.json).")
    if args.suite == "libero_90":
        raise R2CError("libero_90 is kept out of everything r2c trains, tunes or reports; choose another suite.")
    cfg = ExecutionConfig(
        policy=str(args.policy), suite=args.suite, task_ids=tuple(args.task_ids), episodes=args.episodes,
        shift=args.shift, view=args.view, pose=args.pose, methods=tuple(args.methods), latency_ms=args.latency_ms,
        size=args.size, budget=args.budget, camera_seed=args.camera_seed, seed=args.seed,
    )  # fmt: skip
    summary = run(cfg, args.out, quiet=args.quiet)
    print(markdown(summary))
    print(f"results: {args.out}/ (episodes.jsonl, summary.json, table.md)")
    return 0
