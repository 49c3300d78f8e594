"""Configuration of `r2c libero rollout`: defaults, the episode configuration, reference frames and the arguments."""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from r2c.data.reference_frames import load_reference_frames
from r2c.errors import R2CError
from r2c.libero.env import resolve_task
from r2c.libero.selection import parse_index_list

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
    """Training-camera frames: PNGs in a folder, or the first frames of ``count`` episodes of a LeRobot dataset
    (:func:`r2c.data.reference_frames.load_reference_frames`)."""
    return load_reference_frames(source, size, count)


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
    from r2c.libero.policy import check_saved_policy

    check_saved_policy(args.policy)  # a missing or truncated weights file: one sentence before any output exists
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
