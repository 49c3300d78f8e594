"""`r2c libero demos`: scripted-expert demonstrations of a LIBERO touch task, as a LeRobot v3 dataset.

Same features as `r2c libero record` (agentview RGB-D, wrist RGB, intrinsics and pose, joint state, action), but
the arm is driven by :class:`r2c.libero.expert.TouchExpert` and ``action`` is the absolute end-effector target
(world metres, axis-angle, gripper; names in the metadata) so that a chunking policy's rows are positions that
ETCA can match against the measured end-effector path. Each (initial state, repeat) gets its own seeded object
placement. Episodes end a few frames after the touch. See docs/policy.md.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.libero.env import AGENTVIEW, WRIST, LiberoScene, resolve_task
from r2c.libero.expert import TARGET_ACTION_NAMES, TouchExpert, osc_from_target, start_touch_episode
from r2c.libero.record import (
    ACTION_KEY,
    CONVENTIONS,
    DEPTH_KEY,
    K_KEY,
    POSE_KEY,
    RGB_KEY,
    STATE_KEY,
    WRIST_KEY,
    RecordConfig,
    dataset_features,
    record,
)
from r2c.libero.selection import EpisodePlan, check_size, new_output_dir, parse_index_list

HOLD_FRAMES = 3  # frames recorded after the touch, so a chunk learns to stay on the object


def episode_seed(seed: int, init_state: int, repeat: int) -> int:
    """Seed of one demonstration (object placement and expert timing), independent of the other episodes."""
    return int(np.random.SeedSequence([seed, init_state, repeat, 7]).generate_state(1)[0])


def observe(scene: LiberoScene) -> dict[str, Any]:
    """One frame of the recording's features (without the action) from the scene's current state."""
    view = scene.render_rgbd(AGENTVIEW)
    return {
        RGB_KEY: view.rgb,
        WRIST_KEY: scene.render_rgb(WRIST),
        DEPTH_KEY: view.depth[:, :, None],
        K_KEY: view.K.astype(np.float32).reshape(9),
        POSE_KEY: view.T_world_cam.astype(np.float32).reshape(16),
        STATE_KEY: scene.joint_state(),
    }


def demo_episode(
    scene: LiberoScene,
    plan: EpisodePlan,
    frames: int,
    steps_per_frame: int,
    add_frame: Callable[[dict[str, Any]], None],
    progress: Any = None,
) -> dict[str, Any]:
    """Record one expert episode (at most ``frames`` frames); returns the frame of the touch (or None)."""
    task, rng = start_touch_episode(scene, plan.init_state, plan.motion_seed)
    expert = TouchExpert(task, rng)
    step, touched_at = 0, None
    for frame in range(frames):
        row = observe(scene)
        action = expert.action(step + steps_per_frame - 1)  # where the gripper should be at the next frame
        for _ in range(steps_per_frame):
            scene.step(osc_from_target(scene, action))
            step += 1
        add_frame({**row, ACTION_KEY: action, "task": scene.task.language})
        if progress is not None:
            progress.update(1)
        if touched_at is None and task.touched():
            touched_at = frame
        if touched_at is not None and frame >= touched_at + HOLD_FRAMES:
            break
    return {"object": task.object_name, "touched_frame": touched_at, "frames": frame + 1}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c libero demos",
        description="Record scripted-expert demonstrations of a LIBERO touch task (move the closed gripper onto the "
        "task's object, placed at a seeded random spot) into a LeRobot v3 dataset.",
    )
    parser.add_argument("--out", required=True, type=Path, help="dataset root to create (must not exist)")
    parser.add_argument("--suite", default="libero_object", help="LIBERO suite (default %(default)s; not libero_90)")
    parser.add_argument("--task", type=int, default=0, help="task index in the suite (default %(default)s)")
    parser.add_argument("--init-states", nargs="+", default=["0-39"], help="LIBERO initial states (default 0-39)")
    parser.add_argument("--repeats", type=int, default=1, help="episodes per initial state (other placements)")
    parser.add_argument("--frames", type=int, default=40, help="most frames per episode (default %(default)s)")
    parser.add_argument("--size", nargs=2, type=int, default=[128, 128], metavar=("H", "W"), help="image size")
    parser.add_argument("--fps", type=int, default=10, help="frames per second (default %(default)s)")
    parser.add_argument("--control-freq", type=int, default=20, help="controller steps per second (default 20)")
    parser.add_argument("--crf", type=int, default=20, help="AV1 quality of the RGB videos (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the placements (default %(default)s)")
    parser.add_argument("--repo-id", default=None, help="dataset repo id stored in the metadata (default local/NAME)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def plan_demos(suite: str, task: int, states: Sequence[int], repeats: int, seed: int) -> list[EpisodePlan]:
    """One plan per (initial state, repeat); the plan's seed fixes the object placement and the expert's timing."""
    return [EpisodePlan(suite, task, s, episode_seed(seed, s, r)) for s in states for r in range(repeats)]


def _validate(args: argparse.Namespace) -> RecordConfig:
    height, width = check_size(args.size)
    resolve_task(args.suite, args.task)  # refuses libero_90 and unknown tasks
    if args.repeats < 1 or args.frames < 1:
        raise R2CError("--repeats and --frames must be at least 1.")
    if args.fps < 1 or args.control_freq % args.fps:
        raise R2CError(f"--control-freq {args.control_freq} must be a positive multiple of --fps {args.fps}.")
    states = parse_index_list(args.init_states, "initial state")
    if max(states) >= 50:
        raise R2CError(f"initial state {max(states)} is out of range; LIBERO tasks have initial states 0..49.")
    out = new_output_dir(args.out)
    plan = plan_demos(args.suite, args.task, states, args.repeats, args.seed)
    return RecordConfig(
        out, args.repo_id or f"local/{out.name}", height, width, args.fps, args.control_freq, args.frames,
        args.seed, args.crf, tuple(plan),
    )  # fmt: skip


def demo_features(height: int, width: int) -> dict[str, dict[str, Any]]:
    """The recorder's features with the action columns named as absolute end-effector targets."""
    features = dataset_features(height, width)
    features[ACTION_KEY] = {**features[ACTION_KEY], "names": list(TARGET_ACTION_NAMES)}
    return features


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    config = _validate(args)
    conventions = {
        **CONVENTIONS,
        ACTION_KEY: "absolute end-effector target of the next frame: world position (m), axis-angle rotation "
        "(rad, world), gripper -1 open / +1 closed; r2c.libero.expert.osc_from_target turns it into OSC_POSE",
    }
    record(
        config,
        argv=["r2c", "libero", "demos", *argv],
        quiet=args.quiet,
        episode_fn=demo_episode,
        features=demo_features(config.height, config.width),
        extra_provenance={"tool": "r2c libero demos", "task": "touch", "conventions": conventions},
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
