"""The LIBERO scene as a robot of :class:`r2c.runtime.executor.AsyncExecutor`: chunks executed under latency.

The executor runs on a simulated clock; every tick it reads the measured end-effector position (the "joints" ETCA
matches chunk prefixes against: the policy's action columns 0-2 are absolute end-effector targets in metres),
sends the current chunk row, and the clock's listener steps the simulator for the elapsed control steps, holding
the last target. Observations (render + the condition's view transform) are captured when the executor asks;
the policy call runs in the executor's worker thread and its result is released after the injected latency, so
a run is deterministic whatever this CPU's speed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from r2c.libero.env import AGENTVIEW, LiberoScene
from r2c.libero.expert import TouchTask, hold_action, osc_from_target
from r2c.libero.policy import LeRobotPolicy
from r2c.libero.views import ViewCondition
from r2c.runtime.etca import ETCAConfig
from r2c.runtime.executor import AsyncExecutor, ExecutorConfig, SimClock

EXECUTION_METHODS = ("sync", "skip", "etca")
# Chunk columns compared with the measured end-effector position (metres); ETCA's default thresholds (5 cm path
# and end errors, 1 cm minimum motion) read naturally in metres too.
EEF_COLUMNS = (0, 1, 2)


@dataclass
class ExecutionResult:
    """One episode under one execution method."""

    success: bool
    completion_s: float
    idle_s: float
    rejections: int
    arrivals: int


class LiberoRobot:
    """:class:`~r2c.runtime.executor.Robot` over a :class:`LiberoScene` with a touch task and a view condition."""

    def __init__(
        self, scene: LiberoScene, task: TouchTask, view: ViewCondition, T_dst_src: np.ndarray, control_freq: int,
        frames: list[np.ndarray] | None = None,
    ) -> None:
        self.scene, self.task, self.view = scene, task, view
        self.frames = frames  # the policy's view of every observation, for the rollout's videos (None = not kept)
        self._T = T_dst_src
        self._control_freq = control_freq
        self._command: np.ndarray | None = None
        self._started = False
        self._carry = 0.0
        self.done = False

    def observe(self) -> dict[str, Any]:
        rgbd = self.scene.render_rgbd(AGENTVIEW)
        if not self._started:
            self.view.start(rgbd, self._T)
            self._started = True
        image = self.view(rgbd)
        if self.frames is not None:
            self.frames.append(image)
        return {"image": image, "state": self.scene.joint_state()}

    def read_joints(self) -> np.ndarray:
        return self.scene.eef_pose()[0]

    def send(self, command: np.ndarray) -> None:
        self._command = np.asarray(command, dtype=np.float64)

    def advance(self, t0: float, t1: float) -> None:
        """Step the simulator over [t0, t1) at the control rate, tracking the last command."""
        self._carry += (t1 - t0) * self._control_freq
        steps = int(self._carry + 1e-9)
        self._carry -= steps
        for _ in range(steps):
            if self.done:
                return
            cmd = hold_action(self.scene) if self._command is None else osc_from_target(self.scene, self._command)
            self.scene.step(cmd)
            self.done = self.task.touched()


def run_execution(
    scene: LiberoScene,
    task: TouchTask,
    view: ViewCondition,
    policy: LeRobotPolicy,
    T_dst_src: np.ndarray,
    method: str,
    latency_s: float,
    max_duration_s: float,
    fps: int,
    control_freq: int,
    frames: list[np.ndarray] | None = None,
) -> ExecutionResult:
    """Run one episode with ``method`` (:data:`EXECUTION_METHODS`) and a fixed inference latency; ``frames``
    (a list) collects the policy's view at each observation, for a video."""
    robot = LiberoRobot(scene, task, view, T_dst_src, control_freq, frames)
    clock = SimClock()
    clock.add_listener(robot.advance)
    policy.reset()
    config = ExecutorConfig(
        method=method, fps=fps, replan_steps=int(policy.config.n_action_steps), etca=ETCAConfig(arm_joints=EEF_COLUMNS)
    )
    log = AsyncExecutor(
        robot, lambda obs: policy.chunk(obs["image"], obs["state"]), clock, config,
        latency=lambda: latency_s, done=lambda: robot.done,
    ).run(max_duration_s)  # fmt: skip
    return ExecutionResult(robot.done, log.duration_s, log.idle_s, log.rejections, len(log.arrivals))
