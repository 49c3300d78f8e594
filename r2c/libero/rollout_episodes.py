"""Episodes of `r2c libero rollout`: one simulator process that runs an episode under every condition."""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.libero.env import AGENTVIEW, LiberoScene, resolve_task
from r2c.libero.rollout_config import CAMERA_TRIES, EpisodeSpec, RolloutConfig, _seed, load_references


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
        self, task: Any, view_fn: Any, T_dst_src: np.ndarray, method: str, latency_ms: float,
        frames: list[np.ndarray] | None = None,
    ) -> dict[str, Any]:
        """One episode through r2c's asynchronous executor with ``method`` and a fixed inference latency."""
        from r2c.libero.execution import run_execution

        cfg = self.config
        result = run_execution(
            self.scene, task, view_fn, self.policy, T_dst_src, method, latency_ms / 1000.0,
            cfg.max_frames / cfg.fps, cfg.fps, cfg.control_freq, frames,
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
                keep = frames if name in video_conditions else None
                if mode == "direct":
                    outcome = self._direct(task, view_fn, T_dst_src, keep)
                else:
                    outcome = self._executed(task, view_fn, T_dst_src, mode, latency_ms, keep)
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
