"""`r2c libero shifts`: camera-shift sets from LIBERO scenes (the nominal view and shifted RGB-D views).

Families of camera moves:
- ``shift`` (the paper's LIBERO protocol): the external camera centre moves by a displacement d (0.0 .. 0.9 m),
  in a random direction, at several random positions per d, and is aimed back at the table centre (the point where
  the nominal optical axis meets the work surface) with no roll. The wrist camera is untouched.
- LIBERO-Plus families (Fei et al.; FACTS.md): ``orbit`` rotates the whole camera pose about the world z axis by
  1-75 deg (either sign), after an optional 15 deg elevation about a y-parallel axis through the pivot (0, 0, 0.8);
  ``distance`` scales the camera's offset from the pivot by 1.15-2.0 keeping its orientation; ``yawpitch`` turns
  the camera in place by a yaw (about world z) and a pitch (about the camera x axis) of 2-10 deg each, either sign.

Per scene the set also holds ``--references`` nominal-view RGB frames of the same task at other initial states
(with the arm on its own scripted path): the kind of frame a user's training dataset, recorded by the nominal
camera in the same workspace, holds. Reference-guided restorers and the "ref-fill" baseline of `r2c eval` use them.
By default each reference rebuilds the simulator with its own seed, and LIBERO then places the jointless fixtures
up to ~1.5 cm elsewhere than in the scene; ``--reference-fixtures scene`` keeps the scene's placement (a workspace
whose furniture stays between moments).

The output format is read by :class:`r2c.evaluation.shiftset.ShiftSet` (re-exported here), which needs no simulator.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from r2c.atomic import atomic_write_bytes, atomic_write_json
from r2c.data.depth_noise import noisy_depth
from r2c.data.pair_store import encode_png
from r2c.errors import R2CError
from r2c.evaluation.shiftset import FORMAT, MANIFEST, VERSION, ShiftItem, ShiftSet
from r2c.libero.env import (
    AGENTVIEW,
    LiberoScene,
    axis_angle_matrix,
    look_at,
    resolve_task,
)
from r2c.libero.selection import (
    NUM_INIT_STATES,
    EpisodePlan,
    add_scene_arguments,
    check_size,
    new_output_dir,
    parse_index_list,
    plan_from_args,
)

__all__ = ["FAMILIES", "ShiftItem", "ShiftSet", "main"]

FAMILIES = ("shift", "orbit", "distance", "yawpitch")
DEFAULT_DISPLACEMENTS = tuple(round(0.1 * i, 1) for i in range(10))
LIBERO_PLUS_PIVOT = (0.0, 0.0, 0.8)
MAX_ATTEMPTS = 60
DEFAULT_REFERENCES = 2
DEFAULT_REFERENCE_STATES = "0-39"  # the recorder's default pool: what a user's training dataset shows


# ----------------------------------------------------------------------------------------------------------------
# Camera moves (numpy only)
# ----------------------------------------------------------------------------------------------------------------
def table_target(T_world_cam: np.ndarray, surface_z: float) -> np.ndarray:
    """The point (3,) where the camera's optical axis meets the horizontal plane z = ``surface_z``."""
    centre, axis = T_world_cam[:3, 3], T_world_cam[:3, 2]
    if axis[2] > -1e-6:
        raise R2CError("the nominal camera does not look down at the work surface, so it has no table centre.")
    return centre + (surface_z - centre[2]) / axis[2] * axis


def shifted_pose(
    T_nominal: np.ndarray, target: np.ndarray, displacement: float, rng: np.random.Generator, surface_z: float
) -> tuple[np.ndarray, np.ndarray]:
    """A camera ``displacement`` m from the nominal centre in a uniformly random direction, aimed at ``target``.

    Returns (T_world_cam, direction). The caller rejects views that the scene blocks; this only keeps the camera
    at least 25 cm above the work surface and 35 cm away from the target.
    """
    centre = T_nominal[:3, 3]
    for _ in range(1000):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        eye = centre + displacement * direction
        if eye[2] >= surface_z + 0.25 and np.linalg.norm(eye - target) >= 0.35:
            return look_at(eye, target), direction
    raise R2CError(f"found no camera position {displacement} m from the nominal one above the table.")


def _rotate_pose_about_axis(T: np.ndarray, axis: np.ndarray, angle_deg: float, point: np.ndarray) -> np.ndarray:
    """Rigidly rotate a pose (position and orientation) by ``angle_deg`` about the line (``point``, ``axis``)."""
    R = axis_angle_matrix(axis, math.radians(angle_deg))
    out = np.eye(4)
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = R @ (T[:3, 3] - point) + point
    return out


def orbit_pose(T_nominal: np.ndarray, azimuth_deg: float, elevation_deg: float, pivot: np.ndarray) -> np.ndarray:
    """LIBERO-Plus "position": optional elevation about a y-parallel axis through the pivot, then azimuth about z.

    A positive elevation raises a camera that sits at +x of the pivot (it rotates about -y).
    """
    pivot = np.asarray(pivot, dtype=np.float64)
    T = T_nominal
    if elevation_deg:
        T = _rotate_pose_about_axis(T, np.array([0.0, -1.0, 0.0]), elevation_deg, pivot)
    return _rotate_pose_about_axis(T, np.array([0.0, 0.0, 1.0]), azimuth_deg, np.array([pivot[0], pivot[1], 0.0]))


def distance_pose(T_nominal: np.ndarray, scale: float, pivot: np.ndarray) -> np.ndarray:
    """LIBERO-Plus "distance": the camera's offset from the pivot scaled by ``scale``, orientation kept."""
    pivot = np.asarray(pivot, dtype=np.float64)
    out = T_nominal.copy()
    out[:3, 3] = pivot + scale * (T_nominal[:3, 3] - pivot)
    return out


def yawpitch_pose(T_nominal: np.ndarray, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """LIBERO-Plus "orientation": yaw about world z, then pitch about the camera's x axis; position kept."""
    out = T_nominal.copy()
    R = axis_angle_matrix([0.0, 0.0, 1.0], math.radians(yaw_deg)) @ T_nominal[:3, :3]
    out[:3, :3] = R @ axis_angle_matrix([1.0, 0.0, 0.0], math.radians(pitch_deg))
    return out


def sample_plus(
    family: str, T_nominal: np.ndarray, pivot: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, dict[str, Any]]:
    """Draw one LIBERO-Plus camera of ``family`` (ranges of the released LIBERO-Plus instances)."""
    if family == "orbit":
        azimuth = float(rng.integers(1, 76)) * float(rng.choice([-1.0, 1.0]))
        elevation = float(rng.choice([0.0, 15.0]))
        return orbit_pose(T_nominal, azimuth, elevation, pivot), {"azimuth_deg": azimuth, "elevation_deg": elevation}
    if family == "distance":
        scale = round(float(rng.uniform(1.15, 2.0)), 3)
        return distance_pose(T_nominal, scale, pivot), {"scale": scale}
    if family == "yawpitch":
        yaw, pitch = (float(rng.choice([2, 4, 6, 8, 10])) * float(rng.choice([-1.0, 1.0])) for _ in range(2))
        return yawpitch_pose(T_nominal, yaw, pitch), {"yaw_deg": yaw, "pitch_deg": pitch}
    raise R2CError(f"unknown camera family '{family}'; choose from: {', '.join(FAMILIES)}.")


def view_is_usable(depth: np.ndarray, target_distance: float) -> bool:
    """Reject renders from inside or right behind scene geometry (walls, cabinets, the robot).

    A usable view has almost no surface closer than 15 cm, its central region is not blocked by something much
    nearer than the point the camera aims at, and it does not see the empty void outside the scene's room (depth
    beyond 50 m, where a camera outside a one-sided wall looks through it).
    """
    h, w = depth.shape
    valid = depth > 0
    if np.mean(~valid | (depth > 50.0)) > 0.01:
        return False
    if np.mean(valid & (depth < 0.15)) > 0.02:
        return False
    centre = depth[2 * h // 5 : 3 * h // 5 + 1, 2 * w // 5 : 3 * w // 5 + 1]
    return bool(np.median(centre) > 0.5 * target_distance)


# ----------------------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------------------
def encode_depth_png(depth: np.ndarray) -> bytes:
    """uint16 millimetre PNG of a float32 metre depth map; invalid or beyond 65.535 m -> 0."""
    mm = np.where(np.isfinite(depth) & (depth > 0), np.rint(depth * 1000.0), 0.0)
    mm[mm > 65535] = 0
    ok, buf = cv2.imencode(".png", mm.astype(np.uint16))
    if not ok:
        raise RuntimeError("OpenCV failed to encode a PNG")
    return buf.tobytes()


@dataclass(frozen=True)
class ShiftConfig:
    """Validated settings of one shift set."""

    out: Path
    plan: tuple[EpisodePlan, ...]
    families: tuple[str, ...]
    displacements: tuple[float, ...]
    positions: int
    height: int
    width: int
    seed: int
    arm_steps: int
    pivot: tuple[float, float, float]
    references: int = 0
    reference_states: tuple[int, ...] = ()
    depth_noise: float = 0.0  # real-sensor depth noise on the shifted views (r2c.data.depth_noise); 0 = off
    # "own": each reference rebuilds the simulator with its own seed, so LIBERO jitters the jointless fixtures
    # (cabinets, stoves) up to ~1.5 cm elsewhere than in the scene; "scene": the references keep the scene's
    # fixtures (its build seed), i.e. other moments of one workspace whose furniture stays, as on a robot.
    reference_fixtures: Literal["own", "scene"] = "own"


def noisy_view_depth(
    depth: np.ndarray, rgb: np.ndarray, severity: float, seed: int, index: int
) -> tuple[np.ndarray, dict[str, Any] | None]:
    """A shifted view's depth as a real RGB-D camera would give it, at ``severity`` (0: ``depth`` itself and None).

    Seeded by the scene's seed and the view's index in the scene, so a view's noise does not depend on the other
    scenes or views of the set. Returns the float32 metre depth (0 = invalid) and the drawn parameters.
    """
    if severity <= 0:
        return depth, None
    return noisy_depth(depth, rgb, severity, [seed, 0xD3, index])


def reference_plan(plan: EpisodePlan, count: int, pool: Sequence[int]) -> list[tuple[int, int]]:
    """The (initial state, seed) of each of a scene's ``count`` reference frames.

    States are drawn without replacement from ``pool`` minus the scene's own state; both the draw and each
    reference's seed (fixture jitter and arm path) follow from the scene's seed, so a scene's references do not
    depend on which other scenes the set holds, and never reuse the scene's own camera or arm seed.
    """
    candidates = [s for s in dict.fromkeys(pool) if s != plan.init_state]
    if count > len(candidates):
        raise R2CError(
            f"--references {count} needs {count} initial states other than the scene's own ({plan.init_state}), "
            f"but --reference-states gives {len(candidates)}."
        )
    if count == 0:
        return []
    rng = np.random.default_rng([plan.motion_seed, 0x5EF])
    states = [candidates[i] for i in rng.choice(len(candidates), size=count, replace=False)]
    seeds = np.random.SeedSequence([plan.motion_seed, 0x5EF, 1]).generate_state(count)
    return [(int(state), int(seed)) for state, seed in zip(states, seeds, strict=True)]


def _move_arm(scene: LiberoScene, steps: int, rng: np.random.Generator) -> None:
    """Drive the arm ``steps`` control steps along a seeded scripted path from where it stands."""
    from r2c.libero.motion import ScriptedPath

    if steps:
        path = ScriptedPath(*scene.eef_pose(), scene.surface_height, steps, scene.control_freq, rng)
        for step in range(steps):
            scene.step(path.action(step, *scene.eef_pose()))


def _scene_cameras(
    scene: LiberoScene, config: ShiftConfig, rng: np.random.Generator
) -> tuple[dict[str, Any], list[tuple[dict[str, Any], Any]]]:
    """Render the nominal view and every shifted view of the current scene state."""
    nominal = scene.render_rgbd(AGENTVIEW)
    T_nom = nominal.T_world_cam
    target = table_target(T_nom, scene.surface_height)
    target_distance = float(np.linalg.norm(target - T_nom[:3, 3]))
    T_nom_inv = np.linalg.inv(T_nom)
    pivot = np.asarray(config.pivot)
    views: list[tuple[dict[str, Any], Any]] = []

    def accept(T: np.ndarray) -> Any | None:
        scene.set_pose(AGENTVIEW, T)
        view = scene.render_rgbd(AGENTVIEW)
        distance = float(np.linalg.norm(target - T[:3, 3]))
        return view if view_is_usable(view.depth, min(distance, 4 * target_distance)) else None

    for family in config.families:
        jobs: list[tuple[float | None, int]] = []
        if family == "shift":
            jobs = [(d, k) for d in config.displacements for k in range(1 if d == 0 else config.positions)]
        else:
            jobs = [(None, k) for k in range(config.positions)]
        for d, k in jobs:
            attempts, view = 0, None
            while view is None:
                attempts += 1
                if attempts > MAX_ATTEMPTS:
                    raise R2CError(
                        f"found no unblocked camera for family {family} (displacement {d}) in {MAX_ATTEMPTS} tries "
                        f"in {scene.task.suite} task {scene.task.index}; try other scenes or smaller moves."
                    )
                if family == "shift" and d == 0:
                    T, params, view = T_nom.copy(), {"direction": [0.0, 0.0, 0.0]}, nominal
                    break
                if family == "shift":
                    T, direction = shifted_pose(T_nom, target, float(d or 0.0), rng, scene.surface_height)
                    params = {"direction": [round(float(x), 6) for x in direction]}
                else:
                    T, params = sample_plus(family, T_nom, pivot, rng)
                view = accept(T)
            moved = float(np.linalg.norm(T[:3, 3] - T_nom[:3, 3]))
            name = f"{family}_{d:.1f}m_p{k}" if family == "shift" else f"{family}_p{k}"
            meta = {
                "id": name,
                "family": family,
                "displacement": round(moved, 6),
                "nominal_displacement": d,
                "position": k,
                "params": params,
                "attempts": attempts,
                "K": view.K.tolist(),
                "T_world_cam": T.tolist(),
                "T_dst_src": (T_nom_inv @ T).tolist(),
            }
            views.append((meta, view))
    scene.restore_pose(AGENTVIEW)
    scene_meta = {"K": nominal.K.tolist(), "T_world_cam": T_nom.tolist(), "target": target.tolist()}
    return {**scene_meta, "_nominal": nominal}, views


def make_shift_set(config: ShiftConfig, argv: Sequence[str] = (), quiet: bool = False) -> Path:
    """Write the shift set described by ``config`` (to a temporary folder, renamed at the end)."""
    from tqdm import tqdm

    tmp = config.out.parent / f".{config.out.name}.partial-{os.getpid()}"
    config.out.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    scenes_meta: list[dict[str, Any]] = []
    items_meta: list[dict[str, Any]] = []
    scene: LiberoScene | None = None
    try:
        tmp.mkdir()
        for plan in tqdm(config.plan, unit="scene", disable=quiet, desc="shifts"):
            task = resolve_task(plan.suite, plan.task_index, allow_heldout=True)  # checked in _validate
            if scene is None or scene.task != task:
                if scene is not None:
                    scene.close()
                scene = LiberoScene(task, config.height, config.width)
            scene.reset(plan.init_state, seed=plan.motion_seed)
            rng = np.random.default_rng(plan.motion_seed)
            _move_arm(scene, config.arm_steps, rng)  # off its home pose, so scenes differ in more than objects
            scene_id = f"{plan.suite}_t{plan.task_index:02d}_s{plan.init_state:02d}"
            info, views = _scene_cameras(scene, config, rng)
            nominal = info.pop("_nominal")
            folder = tmp / "scenes" / scene_id
            atomic_write_bytes(folder / "nominal_rgb.png", encode_png(nominal.rgb))
            atomic_write_bytes(folder / "nominal_depth.png", encode_depth_png(nominal.depth))
            for index, (meta, view) in enumerate(views):
                depth, noise = noisy_view_depth(view.depth, view.rgb, config.depth_noise, plan.motion_seed, index)
                atomic_write_bytes(folder / f"{meta['id']}_rgb.png", encode_png(view.rgb))
                atomic_write_bytes(folder / f"{meta['id']}_depth.png", encode_depth_png(depth))
                items_meta.append({"scene": scene_id, **meta, **({"depth_noise": noise} if noise else {})})
            # After the views, so that adding references leaves every view of the set as it was.
            references = []
            for k, (state, seed) in enumerate(reference_plan(plan, config.references, config.reference_states)):
                build = plan.motion_seed if config.reference_fixtures == "scene" else seed
                scene.reset(state, seed=build)
                _move_arm(scene, config.arm_steps, np.random.default_rng(seed))
                name = f"reference_{k}_rgb.png"
                atomic_write_bytes(folder / name, encode_png(scene.render_rgb(AGENTVIEW)))
                # build_seed only where it differs from seed, so that sets made without it stay byte-identical
                extra = {"build_seed": build} if build != seed else {}
                references.append({"file": name, "init_state": state, "seed": seed, **extra})
            scenes_meta.append(
                {
                    "id": scene_id,
                    "suite": plan.suite,
                    "task_index": plan.task_index,
                    "task_name": task.name,
                    "language": task.language,
                    "init_state": plan.init_state,
                    "seed": plan.motion_seed,
                    "arm_steps": config.arm_steps,
                    "surface_z": scene.surface_height,
                    **info,
                    "references": references,
                }
            )
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "tool": "r2c libero shifts",
            "argv": list(argv),
            "seed": config.seed,
            "size": [config.height, config.width],
            "families": list(config.families),
            "displacements": list(config.displacements),
            "positions": config.positions,
            "pivot": list(config.pivot),
            "references": config.references,
            "reference_states": list(config.reference_states),
            # Only when on, so that sets made without it stay byte-identical.
            **({"depth_noise": config.depth_noise} if config.depth_noise > 0 else {}),
            **({"reference_fixtures": config.reference_fixtures} if config.reference_fixtures != "own" else {}),
            "conventions": {
                "images": "uint8 RGB PNG, rows top to bottom",
                "depth": "uint16 PNG, z-depth along the optical axis in millimetres, 0 = invalid",
                "K": "3x3 OpenCV intrinsics: x right, y down, pixel centres at integer coordinates",
                "T_world_cam": "4x4 OpenCV camera (x right, y down, z forward) -> world, metres",
                "T_dst_src": "4x4 shifted camera (source) -> nominal camera (destination): inv(T_world_nominal) @ "
                "T_world_shifted",
                "displacement": "distance between the shifted and nominal camera centres, metres",
                "references": "per scene, nominal-camera RGB of the same task at other initial states, arm moved "
                "along its own scripted path (seed); the simulator built with build_seed where given (the scene's: "
                "its fixtures), else with seed",
            },
            "scenes": scenes_meta,
            "items": items_meta,
        }
        atomic_write_json(tmp / MANIFEST, manifest)
        os.replace(tmp, config.out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if scene is not None:
            scene.close()
    if not quiet:
        seconds = time.perf_counter() - started
        print(f"wrote {len(items_meta)} shifted views of {len(scenes_meta)} scenes in {seconds:.1f} s -> {config.out}")
    return config.out


# ----------------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c libero shifts",
        description="Make a camera-shift set: for LIBERO scenes, the nominal agentview RGB-D (G0) and shifted "
        "external-camera RGB-D views with intrinsics and poses relative to the nominal camera.",
    )
    parser.add_argument("--out", required=True, type=Path, help="shift-set folder to create (must not exist)")
    add_scene_arguments(
        parser, "40-49",
        states_help="initial-state indices (default %(default)s, kept out of recordings made with the default 0-39)",
        heldout_help="allow libero_90 (held out: such a set must never be used for training or tuning)",
    )  # fmt: skip
    parser.add_argument("--scenes", type=int, default=1, help="number of (suite, task, state) scenes (default 1)")
    parser.add_argument(
        "--families", nargs="+", default=["shift"], choices=FAMILIES,
        help="camera-move families: shift (the paper's protocol) and the LIBERO-Plus orbit, distance, yawpitch",
    )  # fmt: skip
    parser.add_argument(
        "--displacements", nargs="+", type=float, default=list(DEFAULT_DISPLACEMENTS),
        help="displacements in metres for the shift family (default 0.0 .. 0.9 step 0.1)",
    )  # fmt: skip
    parser.add_argument("--positions", type=int, default=3, help="random positions per displacement or family")
    parser.add_argument("--size", nargs=2, type=int, default=[128, 128], metavar=("H", "W"), help="image size")
    parser.add_argument("--arm-steps", type=int, default=20, help="scripted arm steps before rendering (default 20)")
    parser.add_argument(
        "--pivot", nargs=3, type=float, default=list(LIBERO_PLUS_PIVOT), metavar=("X", "Y", "Z"),
        help="pivot of the LIBERO-Plus orbit and distance families (default 0 0 0.8)",
    )  # fmt: skip
    parser.add_argument(
        "--references", type=int, default=DEFAULT_REFERENCES,
        help="nominal-view frames of the same task at other initial states per scene (default %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--reference-states", nargs="+", default=[DEFAULT_REFERENCE_STATES],
        help="initial states the references are drawn from, never the scene's own (default %(default)s: the "
        "recorder's default, i.e. what a training dataset shows)",
    )  # fmt: skip
    parser.add_argument(
        "--reference-fixtures", choices=("own", "scene"), default="own",
        help="where the references' jointless fixtures (cabinets, stoves) stand: own (default: each reference "
        "rebuilds the simulator with its own seed, so LIBERO places them up to ~1.5 cm elsewhere than in the scene) "
        "or scene (the scene's placement: other moments of one workspace whose furniture stays, as on a robot and "
        "in the r2c_libero env)",
    )  # fmt: skip
    parser.add_argument(
        "--depth-noise", type=float, default=0.0, metavar="S",
        help="real RGB-D depth errors at severity S in [0, 1] on the shifted views' depth (r2c.data.depth_noise; "
        "the nominal G0 stays clean; default 0: simulator depth)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of the scene choice and the camera positions")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _validate(args: argparse.Namespace) -> ShiftConfig:
    height, width = check_size(args.size)
    if args.scenes < 1 or args.positions < 1:
        raise R2CError("--scenes and --positions must be at least 1.")
    if args.arm_steps < 0:
        raise R2CError("--arm-steps must not be negative.")
    if args.references < 0:
        raise R2CError("--references must not be negative.")
    if not 0.0 <= args.depth_noise <= 1.0:
        raise R2CError(f"--depth-noise is a severity in [0, 1], got {args.depth_noise}.")
    reference_states = parse_index_list(args.reference_states, "reference initial state")
    if max(reference_states) >= NUM_INIT_STATES:
        raise R2CError(
            f"reference initial state {max(reference_states)} is out of range; LIBERO tasks have initial states "
            f"0..{NUM_INIT_STATES - 1}."
        )
    bad = [d for d in args.displacements if not 0.0 <= d <= 2.0]
    if bad:
        raise R2CError(f"displacement {bad[0]} m is out of range; use 0.0 to 2.0 m.")
    out = new_output_dir(args.out)
    plan = plan_from_args(args, args.scenes)
    for scene in plan:  # refuse a pool too small before any simulator starts
        reference_plan(scene, args.references, reference_states)
    return ShiftConfig(
        out=out,
        plan=tuple(plan),
        families=tuple(dict.fromkeys(args.families)),
        displacements=tuple(sorted({round(d, 4) for d in args.displacements})),
        positions=args.positions,
        height=height,
        width=width,
        seed=args.seed,
        arm_steps=args.arm_steps,
        pivot=tuple(args.pivot),
        references=args.references,
        reference_states=tuple(reference_states),
        depth_noise=float(args.depth_noise),
        reference_fixtures=args.reference_fixtures,
    )


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    config = _validate(args)
    make_shift_set(config, argv=["r2c", "libero", "shifts", *argv], quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
