"""`r2c libero pick-place`: scripted pick-and-place demonstrations in LeRobot's LIBERO layout.

The episodes run in LeRobot's own LIBERO environment (:class:`r2c.lerobot.libero_env.ShiftedLiberoEnv` with the
nominal camera, which is ``lerobot.envs.libero.LiberoEnv`` plus an agentview depth render), and each frame is
stored as ``lerobot-eval --env.type=libero`` hands it to a policy: the observation goes through LeRobot's
``preprocess_observation`` and ``LiberoProcessorStep`` (images rotated 180 degrees, 8-dim state: end-effector
position, axis-angle, two gripper finger positions), the action is the 7-dim relative OSC_POSE command in
[-1, 1]. A policy trained on these features therefore runs unchanged under LeRobot's LIBERO evaluation.

r2c's own features ride along so the demonstrations also feed `r2c build-pairs`, the reference frames and the
pose estimator: the upright agentview RGB (``observation.images.agentview``), its depth in metres, intrinsics and
pose (the keys of `r2c libero record`). Only successful episodes are kept (LIBERO's task predicate ends them);
the expert's success rate per task goes to ``meta/r2c_recording.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.libero.record import DEPTH_KEY, K_KEY, K_NAMES, POSE_KEY, POSE_NAMES, RGB_KEY, publish_recording
from r2c.libero.selection import check_size, new_output_dir, parse_index_list

# LeRobot's LIBERO feature keys (what `lerobot-eval --env.type=libero` gives a policy).
IMAGE_KEY = "observation.images.image"
WRIST_IMAGE_KEY = "observation.images.image2"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_ax", "eef_ay", "eef_az", "gripper_left", "gripper_right"]
ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]
# Features a policy does not read; `lerobot-train` runs faster on a copy without them (remove_feature).
R2C_ONLY_KEYS = (RGB_KEY, DEPTH_KEY, K_KEY, POSE_KEY)

CONVENTIONS: dict[str, str] = {
    IMAGE_KEY: "agentview RGB as LeRobot's LIBERO processor gives it (the render rotated 180 degrees)",
    WRIST_IMAGE_KEY: "wrist RGB, same orientation",
    STATE_KEY: "end-effector position (m), axis-angle (rad), gripper finger positions (m): LiberoProcessorStep",
    ACTION_KEY: "relative OSC_POSE command in [-1, 1] (5 cm and 0.5 rad per unit); gripper -1 open, +1 close",
    RGB_KEY: "agentview RGB upright (rows top to bottom, as the intrinsics and pose describe it)",
    DEPTH_KEY: "agentview z-depth, float32 metres, upright",
    K_KEY: "row-major 3x3 OpenCV K of the upright agentview image",
    POSE_KEY: "row-major 4x4 T_world_cam of the agentview camera (OpenCV axes)",
}


def demo_features(height: int, width: int) -> dict[str, dict[str, Any]]:
    """LeRobot feature dictionary of a pick-and-place recording at H x W."""
    hwc = ["height", "width", "channels"]
    return {
        IMAGE_KEY: {"dtype": "video", "shape": (height, width, 3), "names": hwc},
        WRIST_IMAGE_KEY: {"dtype": "video", "shape": (height, width, 3), "names": hwc},
        STATE_KEY: {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        ACTION_KEY: {"dtype": "float32", "shape": (7,), "names": ACTION_NAMES},
        RGB_KEY: {"dtype": "video", "shape": (height, width, 3), "names": hwc},
        DEPTH_KEY: {"dtype": "video", "shape": (height, width, 1), "names": hwc, "info": {"is_depth_map": True}},
        K_KEY: {"dtype": "float32", "shape": (9,), "names": K_NAMES},
        POSE_KEY: {"dtype": "float32", "shape": (16,), "names": POSE_NAMES},
    }


@dataclass(frozen=True)
class PickPlaceDemoConfig:
    """What `r2c libero pick-place` records."""

    out: Path
    suite: str
    tasks: tuple[int, ...]
    init_states: tuple[int, ...]
    repeats: int
    height: int
    width: int
    seed: int
    max_steps: int
    repo_id: str
    crf: int


def episode_seed(seed: int, task: int, init_state: int, repeat: int) -> int:
    """Seed of one demonstration's timing and jitter, independent of the other episodes."""
    return int(np.random.SeedSequence([seed, task, init_state, repeat, 11]).generate_state(1)[0])


def lerobot_frame(observation: dict[str, Any], processor: Any) -> dict[str, np.ndarray]:
    """The policy features of one env observation, exactly as lerobot-eval computes them (uint8 HWC images)."""
    import torch
    from lerobot.envs.utils import preprocess_observation

    batch = {k: v for k, v in observation.items() if k != "robot_state"}
    batch["pixels"] = {k: v[None] for k, v in observation["pixels"].items()}
    batch["robot_state"] = _batched(observation["robot_state"])
    processed = processor.observation(preprocess_observation(batch))
    out: dict[str, np.ndarray] = {STATE_KEY: processed[STATE_KEY][0].to(torch.float32).numpy()}
    for key in (IMAGE_KEY, WRIST_IMAGE_KEY):
        image = processed[key][0].clamp(0, 1).mul(255).round().to(torch.uint8)
        out[key] = image.permute(1, 2, 0).contiguous().numpy()
    return out


def _batched(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _batched(v) for k, v in tree.items()}
    return np.asarray(tree)[None]


def run_demo(env: Any, init_state: int, seed: int, max_steps: int, processor: Any) -> tuple[list[dict], bool]:
    """One expert episode from ``init_state``; returns its frames (features + action + task) and success."""
    from r2c.libero.pick_place import PickPlaceExpert

    env.init_state_id = init_state
    observation, _ = env.reset(seed=seed)
    expert = PickPlaceExpert(env._env.env, np.random.default_rng(seed), env.control_freq)
    frames: list[dict[str, Any]] = []
    for _ in range(max_steps):
        view = env.last_rgbd
        features = lerobot_frame(observation, processor)
        action = np.clip(expert.action(), -1.0, 1.0).astype(np.float32)
        frames.append({
            **features, ACTION_KEY: action, RGB_KEY: view.rgb, DEPTH_KEY: view.depth[:, :, None],
            K_KEY: view.K.astype(np.float32).reshape(9), POSE_KEY: view.T_world_cam.astype(np.float32).reshape(16),
            "task": env.task_description,
        })  # fmt: skip
        observation, _, terminated, _, info = env.step(action)
        if info.get("is_success"):
            return frames, True
        if terminated:
            break
    return frames, False


def record(config: PickPlaceDemoConfig, argv: Sequence[str] = (), quiet: bool = False) -> dict[str, Any]:
    """Record every (task, initial state, repeat) of ``config`` into ``config.out`` (written in a temporary
    folder, renamed at the end); returns the provenance written to ``meta/r2c_recording.json``."""
    from tqdm import tqdm

    logging.getLogger("lerobot").setLevel(logging.ERROR)
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.envs.libero import _get_suite
    from lerobot.processor.env_processor import LiberoProcessorStep

    from r2c.lerobot.libero_env import ShiftedLiberoEnv

    processor = LiberoProcessorStep()
    tmp = config.out.parent / f".{config.out.name}.partial-{os.getpid()}"
    config.out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    episodes: list[dict[str, Any]] = []
    env = None
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            suite = _get_suite(config.suite)
        dataset = LeRobotDataset.create(
            config.repo_id, 20, demo_features(config.height, config.width), root=tmp, robot_type="panda",
            use_videos=True, rgb_encoder=RGBEncoderConfig(crf=config.crf),
        )  # fmt: skip
        plan = [(t, s, r) for t in config.tasks for s in config.init_states for r in range(config.repeats)]
        bar = tqdm(plan, unit="episode", disable=quiet, desc="pick-place demos")
        for task, state, repeat in bar:
            if env is None or env.task_id != task:
                if env is not None:
                    env.close()
                env = ShiftedLiberoEnv(
                    suite, task, config.suite, view="nominal", depth=True, obs_type="pixels_agent_pos",
                    observation_height=config.height, observation_width=config.width,
                    # A soft reset (no model rebuild) halves an episode's time; the initial state is set anyway.
                    hard_reset=False,
                )  # fmt: skip
            seed = episode_seed(config.seed, task, state, repeat)
            frames, success = run_demo(env, state, seed, config.max_steps, processor)
            record_row = {"task": task, "init_state": state, "repeat": repeat, "seed": seed, "success": success,
                          "frames": len(frames)}  # fmt: skip
            if success:
                for frame in frames:
                    dataset.add_frame(frame)
                dataset.save_episode()
                record_row["episode_index"] = sum(1 for e in episodes if e["success"])
            episodes.append(record_row)
            bar.set_postfix(success=f"{np.mean([e['success'] for e in episodes]):.0%}")
        bar.close()
        if not any(e["success"] for e in episodes):
            raise R2CError("the expert succeeded in no episode, so there is nothing to record.")
        dataset.finalize()
        per_task = {
            str(t): float(np.mean([e["success"] for e in episodes if e["task"] == t])) for t in config.tasks
        }
        provenance = {
            "tool": "r2c libero pick-place", "argv": list(argv), "suite": config.suite, "seed": config.seed,
            "size": [config.height, config.width], "fps": 20, "expert_success": per_task, "episodes": episodes,
            "conventions": CONVENTIONS, "seconds": round(time.perf_counter() - started, 1),
        }  # fmt: skip
        publish_recording(tmp, config.out, provenance)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if env is not None:
            env.close()
    if not quiet:
        kept = sum(e["success"] for e in episodes)
        print(f"recorded {kept} of {len(episodes)} episodes in {time.perf_counter() - started:.0f} s -> {config.out}")
        for task, rate in provenance["expert_success"].items():
            print(f"  task {task}: expert success {rate:.0%}")
    return provenance


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c libero pick-place",
        description="Record scripted pick-and-place demonstrations of LIBERO basket tasks in LeRobot's LIBERO "
        "layout (plus r2c's agentview depth and calibration).",
    )
    parser.add_argument("--out", type=Path, required=True, help="new dataset folder")
    parser.add_argument("--suite", default="libero_object", help="LIBERO suite (default libero_object)")
    parser.add_argument("--tasks", nargs="+", default=["0-9"], help="task indices, e.g. 0 2 4-6 (default 0-9)")
    parser.add_argument("--init-states", nargs="+", default=["20-49"],
                        help="initial states to record (default 20-49: lerobot-eval starts from 0, 1, 2, ...)")
    parser.add_argument("--repeats", type=int, default=1, help="episodes per initial state (seeded timing)")
    parser.add_argument("--size", nargs=2, type=int, default=[128, 128], metavar=("H", "W"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=280, help="control steps before an episode fails")
    parser.add_argument("--repo-id", default="local/libero-object-pick-place")
    parser.add_argument("--crf", type=int, default=18, help="RGB video quality (lower is better)")
    parser.add_argument("--quiet", action="store_true")
    return parser


def _validate(args: argparse.Namespace) -> PickPlaceDemoConfig:
    from r2c.libero.env import check_suite

    check_suite(args.suite)
    if args.repeats < 1:
        raise R2CError(f"--repeats must be at least 1, got {args.repeats}.")
    if args.max_steps < 10:
        raise R2CError(f"--max-steps must be at least 10, got {args.max_steps}.")
    states = parse_index_list(args.init_states, "initial state")
    if max(states) >= 50:
        raise R2CError(f"initial state {max(states)} is out of range; LIBERO tasks have initial states 0..49.")
    height, width = check_size(args.size)
    return PickPlaceDemoConfig(
        new_output_dir(args.out), args.suite, tuple(parse_index_list(args.tasks, "task index")), tuple(states),
        args.repeats, height, width, args.seed, args.max_steps, args.repo_id, args.crf,
    )  # fmt: skip


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    config = _validate(args)
    record(config, argv=["r2c", "libero", "pick-place", *argv], quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
