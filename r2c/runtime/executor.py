"""Asynchronous chunk executor: a fixed-rate control loop with inference in a worker thread.

The loop sends one command per control step. A policy call (observation -> chunk) runs in a background
thread; while it runs the loop keeps executing the current chunk and records the measured joint states,
and when the chunk arrives a switching method decides where to resume in it (ETCA, or one of the
baselines the benchmark compares). A step with no command to send is idle time.

The same loop runs on a simulated clock (deterministic; the benchmark) or on the wall clock (a robot):
see :class:`Clock`. numpy only; no torch.

Index convention (shared with :mod:`r2c.runtime.etca`): ``chunk[0]`` is the plan at the observation's
capture step and ``chunk[i]`` the plan ``i`` steps later, so after ``k`` commands executed since capture
the time-consistent next command is ``chunk[k + 1]`` (LeRobot's async client: steps at or before the last
executed one are dropped).

Two baselines condition the policy call on the chunk being executed, through keyword arguments (a policy used
with them must accept these keywords; the others call ``policy(observation)``):

- ``rtc``: ``policy(observation, leftover=rows, delay=d)``; ``rows`` (L, J') are the rows of the current chunk
  still to run at capture (the first is the command sent at the capture step) and the first ``d`` of them run
  while inference does, so the new chunk must reproduce them as its rows ``1..d`` and continue from
  ``rows[d - 1]`` (what RTC's guided inpainting does); the executor freezes those rows.
- ``rollout``: ``policy(observation, state=q)``; ``q`` (J,) is the arm state the robot is expected to have when
  the chunk arrives (the command ``d`` steps ahead in the current chunk), and the chunk's row 0 is the plan at
  that moment (VLASH's future-state conditioning).
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from r2c.errors import R2CError
from r2c.runtime.etca import ETCA, Alignment, ETCAConfig, blend

METHODS: dict[str, str] = {
    "sync": "synchronous: execute replan_steps of each chunk, then stop and wait for the next",
    "naive": "naive asynchronous: each new chunk from its start (chunk[1:])",
    "skip": "time-based skip (LeRobot async client): drop rows at or before the executed count",
    "skip_merge": "time-based skip + LeRobot weighted_average merge (old*w + new*(1-w) on overlaps)",
    "skip_blend": "time-based skip + the same short blend ETCA uses (ablation: index by time)",
    "rtc": "RTC-style: the chunk is planned to continue the d committed old rows (d=ceil(max latency*fps)), "
    "which are finished first",
    "rollout": "VLASH-style state rollout: the policy plans from the state the current chunk reaches after the "
    "expected latency (d=ceil(mean latency*fps)); its rows then follow by time",
    "etca": "ETCA: resume after the prefix matching the measured trajectory, blend; reject on mismatch",
}


class Clock(Protocol):
    """Time source of the control loop, in seconds."""

    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class WallClock:
    """The real clock (``time.monotonic``) for running on a robot."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class SimClock:
    """A simulated clock: ``sleep_until`` jumps time forward and lets listeners (a simulated plant) advance.

    Listeners are called as ``fn(t0, t1)`` with the interval being skipped. Deterministic; never goes back.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._listeners: list[Callable[[float, float], None]] = []

    def add_listener(self, fn: Callable[[float, float], None]) -> None:
        self._listeners.append(fn)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        if t <= self._t:
            return
        t0, self._t = self._t, float(t)
        for fn in self._listeners:
            fn(t0, self._t)


class Robot(Protocol):
    """What the executor needs from a robot (real or simulated)."""

    def observe(self) -> Any:
        """Capture an observation for the policy (images, state, ...)."""
        ...

    def read_joints(self) -> np.ndarray:
        """Measured arm-joint positions, (J,) float, radians."""
        ...

    def send(self, command: np.ndarray) -> None:
        """Send one command row, (J',) float (arm joints and any extra columns, e.g. a gripper)."""
        ...


Policy = Callable[[Any], np.ndarray]
"""observation -> chunk (N, J') float."""


class InferenceWorker:
    """Runs the policy in one background thread.

    Without ``latency`` a result is ready as soon as the thread finishes (wall clock). With ``latency``
    (a callable returning seconds, drawn once per request) the result is released only when the clock
    reaches submit time + latency, waiting for the thread if it is slower: on a simulated clock this makes
    the delay exact and the run deterministic.
    """

    def __init__(self, policy: Policy, clock: Clock, latency: Callable[[], float] | None = None) -> None:
        self._policy = policy
        self._clock = clock
        self._latency = latency
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="r2c-inference")
        self._future: Future[np.ndarray] | None = None
        self._submitted = 0.0
        self._due: float | None = None

    @property
    def busy(self) -> bool:
        return self._future is not None

    def submit(self, observation: Any, **conditioning: Any) -> None:
        """Start ``policy(observation, **conditioning)`` in the worker thread."""
        if self._future is not None:
            raise R2CError("InferenceWorker: a request is already in flight.")
        self._submitted = self._clock.now()
        self._due = None if self._latency is None else self._submitted + float(self._latency())
        self._future = self._pool.submit(self._policy, observation, **conditioning)

    def poll(self) -> tuple[np.ndarray, float] | None:
        """The finished chunk and its measured latency in seconds, or ``None`` if not ready yet."""
        fut = self._future
        if fut is None:
            return None
        now = self._clock.now()
        if self._due is not None:
            if now + 1e-9 < self._due:
                return None
        elif not fut.done():
            return None
        chunk = fut.result()
        self._future = None
        return np.asarray(chunk, dtype=np.float64), now - self._submitted

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


@dataclass(frozen=True)
class ExecutorConfig:
    """Settings of :class:`AsyncExecutor`.

    Attributes:
        method: one of :data:`METHODS`.
        fps: control rate, Hz.
        replan_steps: commands executed from a chunk before the next observation is captured (sync: then
            it waits; async: inference starts while the chunk keeps running).
        blend_steps: blend length for ``etca`` and ``skip_blend``; ``None``: ``etca.blend_steps``. Only the arm
            joints are blended (``etca.arm_joints``, or the first ``J`` columns for ``J`` measured joints);
            the other columns (a gripper) come from the new chunk unchanged.
        merge_old_weight: weight of the old action on overlaps for ``skip_merge`` (LeRobot default 0.3).
        rtc_latency_window: how many recent latencies ``rtc`` takes the maximum over (LeRobot: 100) and
            ``rollout`` the mean over.
        etca: ETCA settings.
    """

    method: str = "etca"
    fps: float = 30.0
    replan_steps: int = 10
    blend_steps: int | None = None
    merge_old_weight: float = 0.3
    rtc_latency_window: int = 100
    etca: ETCAConfig = field(default_factory=ETCAConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise R2CError(f"unknown execution method '{self.method}'; choose one of: {', '.join(METHODS)}.")
        if not self.fps > 0 or self.replan_steps < 1:
            raise R2CError("ExecutorConfig: fps must be > 0 and replan_steps >= 1.")
        if not 0.0 <= self.merge_old_weight <= 1.0:
            raise R2CError(f"ExecutorConfig.merge_old_weight must be in [0, 1], got {self.merge_old_weight}.")


@dataclass
class Arrival:
    """One chunk arrival: when, how late, and what the method did with it."""

    tick: int
    latency_s: float
    k_time: int
    recorded: int
    accepted: bool
    index: int | None
    reason: str
    alignment: Alignment | None = field(default=None, repr=False)


@dataclass
class ExecutionLog:
    """What a run did, one row per control step.

    ``commands`` (T, J') is the command in effect at each step (NaN before the first one), ``idle`` (T,)
    marks steps with no command to send, ``measured`` (T, J) the joint states read at the start of each step.
    ``switches`` lists the steps at which a new chunk's rows started (after a previous command existed).
    """

    method: str
    fps: float
    commands: np.ndarray
    idle: np.ndarray
    measured: np.ndarray
    switches: list[int]
    arrivals: list[Arrival]
    done: bool
    overruns: int = 0
    """Wall clock only: steps that ran more than one period late (the missed ticks were skipped)."""

    @property
    def steps(self) -> int:
        return int(self.idle.shape[0])

    @property
    def duration_s(self) -> float:
        return self.steps / self.fps

    @property
    def idle_s(self) -> float:
        return float(self.idle.sum()) / self.fps

    @property
    def rejections(self) -> int:
        return sum(not a.accepted for a in self.arrivals)


class AsyncExecutor:
    """Fixed-rate control loop with asynchronous inference and a chunk-switching method.

    Args:
        robot: see :class:`Robot`.
        policy: observation -> chunk (N, J').
        clock: :class:`SimClock` (with a plant listening) or :class:`WallClock`.
        config: :class:`ExecutorConfig`.
        latency: optional injected latency per request (seconds); required for a meaningful run on a
            :class:`SimClock`, where policy calls otherwise take zero simulated time.
        done: optional task-completion test, checked after each step.
    """

    def __init__(
        self,
        robot: Robot,
        policy: Policy,
        clock: Clock,
        config: ExecutorConfig | None = None,
        latency: Callable[[], float] | None = None,
        done: Callable[[], bool] | None = None,
    ) -> None:
        self.robot, self.clock = robot, clock
        self.config = config if config is not None else ExecutorConfig()
        self._policy, self._latency, self._done = policy, latency, done
        self._etca = ETCA(self.config.etca)
        self._blend_steps = self.config.etca.blend_steps if self.config.blend_steps is None else self.config.blend_steps
        needs = _CONDITIONING.get(self.config.method, ())
        if needs and not _accepts(policy, needs):
            raise R2CError(
                f"method '{self.config.method}' calls the policy with the keyword(s) {', '.join(needs)}; "
                "this policy does not accept them (see r2c.runtime.executor)."
            )

    # ----------------------------------------------------------------------------------------- the loop
    def run(self, max_duration_s: float) -> ExecutionLog:
        """Run until ``done()`` or ``max_duration_s`` seconds of control; returns the log."""
        cfg = self.config
        dt = 1.0 / cfg.fps
        worker = InferenceWorker(self._policy, self.clock, self._latency)
        self._queue = np.zeros((0, 0))
        self._qpos = 0
        self._last: np.ndarray | None = None
        self._since_switch = 0
        self._exec_since_capture = 0
        self._recording: list[np.ndarray] | None = None
        self._force_request = True
        # rtc / rollout: (chunk, executed count k at which its rows start, offset): next row chunk[k - offset + 1]
        self._pending: tuple[np.ndarray, int, int] | None = None
        self._commit = 0
        self._frozen = np.zeros((0, 0))
        self._arm_cols: np.ndarray | None = None
        self._latencies: deque[float] = deque(maxlen=cfg.rtc_latency_window)
        self._switches: list[int] = []
        self._arrivals: list[Arrival] = []
        commands: list[np.ndarray] = []
        idle: list[bool] = []
        measured: list[np.ndarray] = []
        finished = False
        overruns = 0
        t0 = self.clock.now()
        n_max = max(1, math.ceil(max_duration_s * cfg.fps))
        try:
            for tick in range(n_max):
                q = np.asarray(self.robot.read_joints(), dtype=np.float64)
                if self._arm_cols is None:
                    self._arm_cols = self._arm_columns(q.shape[0])
                measured.append(q)
                if self._recording is not None:
                    self._recording.append(q)
                got = worker.poll()
                if got is not None:
                    self._on_arrival(tick, got[0], got[1], q)
                if self._pending is not None and (
                    self._exec_since_capture >= self._pending[1] or self._remaining() == 0
                ):
                    chunk, _, offset = self._pending
                    self._pending = None
                    self._switch(tick, chunk[max(self._exec_since_capture - offset, 0) + 1 :])
                if self._should_request(worker):
                    self._capture(worker, q)
                cmd = self._pop()
                if cmd is None:
                    idle.append(True)
                    commands.append(self._last.copy() if self._last is not None else np.full(q.shape, np.nan))
                else:
                    self.robot.send(cmd)
                    self._last = cmd
                    idle.append(False)
                    commands.append(cmd)
                    self._since_switch += 1
                    if worker.busy or self._pending is not None:
                        self._exec_since_capture += 1
                if self._done is not None and self._done():
                    finished = True
                    break
                target = t0 + (tick + 1) * dt
                late = self.clock.now() - target
                if late > dt:  # a wall-clock step overran by more than a period: drop the missed ticks
                    overruns += 1
                    t0 += late
                    target += late
                self.clock.sleep_until(target)
        finally:
            worker.close()
        width = max((c.shape[0] for c in commands), default=0)
        cmd_arr = np.full((len(commands), width), np.nan)
        for i, c in enumerate(commands):
            cmd_arr[i, : c.shape[0]] = c
        return ExecutionLog(
            method=cfg.method,
            fps=cfg.fps,
            commands=cmd_arr,
            idle=np.asarray(idle, dtype=bool),
            measured=np.asarray(measured),
            switches=self._switches,
            arrivals=self._arrivals,
            done=finished,
            overruns=overruns,
        )

    # ------------------------------------------------------------------------------------- the queue
    def _remaining(self) -> int:
        return int(self._queue.shape[0] - self._qpos)

    def _pop(self) -> np.ndarray | None:
        if self._remaining() <= 0:
            return None
        row = self._queue[self._qpos]
        self._qpos += 1
        return row

    def _switch(self, tick: int, rows: np.ndarray) -> None:
        if self._last is not None:
            self._switches.append(tick)
        self._queue, self._qpos = np.asarray(rows, dtype=np.float64), 0
        self._since_switch = 0

    # ------------------------------------------------------------------------------------ inference
    def _should_request(self, worker: InferenceWorker) -> bool:
        if worker.busy or self._pending is not None:
            return False
        if self.config.method == "sync":
            return self._remaining() == 0
        return self._force_request or self._remaining() == 0 or self._since_switch >= self.config.replan_steps

    def _capture(self, worker: InferenceWorker, q: np.ndarray) -> None:
        observation = self.robot.observe()
        method, fps = self.config.method, self.config.fps
        left = self._queue[self._qpos :]
        conditioning: dict[str, Any] = {}
        if method == "rtc":  # d rows of the current chunk run during inference: commit to them
            d = math.ceil(max(self._latencies, default=0.0) * fps - 1e-9)
            self._commit = min(d, left.shape[0])
            self._frozen = left[: self._commit].copy()
            conditioning = {"leftover": left.copy(), "delay": self._commit}
        elif method == "rollout":  # roll the state forward through the current chunk by the expected latency
            lat = list(self._latencies)
            d = math.ceil(float(np.mean(lat)) * fps - 1e-9) if lat else 0
            self._commit = min(d, left.shape[0])
            state = left[self._commit - 1][self._arm_cols] if self._commit else q
            conditioning = {"state": np.array(state, dtype=np.float64)}
        worker.submit(observation, **conditioning)
        self._recording = [q]
        self._exec_since_capture = 0
        self._force_request = False

    def _on_arrival(self, tick: int, chunk: np.ndarray, latency_s: float, q: np.ndarray) -> None:
        cfg = self.config
        self._latencies.append(latency_s)
        recorded = np.asarray(self._recording if self._recording is not None else [q])
        self._recording = None
        k = self._exec_since_capture
        if chunk.ndim != 2 or chunk.shape[0] < 2:
            raise R2CError(f"the policy returned a chunk of shape {chunk.shape}; expected (N >= 2, J').")
        record = Arrival(tick, latency_s, k, recorded.shape[0], True, k, cfg.method)
        method = cfg.method
        if method == "sync":
            self._switch(tick, chunk[k + 1 : k + 1 + cfg.replan_steps])
        elif method == "naive":
            record.index = 0
            self._switch(tick, chunk[1:])
        elif method == "skip":
            self._switch(tick, chunk[k + 1 :])
        elif method == "skip_merge":
            self._switch(tick, self._merge(chunk[k + 1 :]))
        elif method == "skip_blend":
            self._switch(tick, self._blended(chunk, min(k, chunk.shape[0] - 1)))
        elif method == "rtc":
            c = self._commit
            if c:  # hard-freeze the committed rows: they are executed from the old chunk in any case
                if chunk.shape[0] < c + 2 or chunk.shape[1] != self._frozen.shape[1]:
                    raise R2CError(
                        f"rtc: the policy returned a chunk of shape {chunk.shape}; it must have more than "
                        f"{c + 1} rows and {self._frozen.shape[1]} columns to continue the committed rows."
                    )
                chunk = chunk.copy()
                chunk[1 : c + 1] = self._frozen
            record.index, record.reason = max(k, c), f"rtc: committed d={c}"
            if k < c and self._remaining() > 0:
                self._pending = (chunk, c, 0)  # finish the committed old rows first
            else:
                self._switch(tick, chunk[k + 1 :])
        elif method == "rollout":
            c = self._commit
            record.index, record.reason = max(k - c, 0), f"rollout: state rolled {c} steps ahead"
            if k < c and self._remaining() > 0:
                self._pending = (chunk, c, c)  # chunk[0] is the plan at executed count c
            else:
                self._switch(tick, chunk[k - c + 1 :])
        else:  # etca
            result = self._etca.align(recorded, chunk, float(k))
            record.accepted, record.index, record.reason, record.alignment = (
                result.accepted,
                result.index,
                result.reason,
                result,
            )
            if result.accepted and result.index is not None:
                self._switch(tick, self._blended(chunk, result.index))
            else:
                self._force_request = True  # keep the current rows, re-infer from the newest observation
        self._arrivals.append(record)

    def _merge(self, new: np.ndarray) -> np.ndarray:
        old = self._queue[self._qpos :]
        out = new.copy()
        n = min(old.shape[0], new.shape[0])
        if n and old.shape[1] == new.shape[1]:
            w = self.config.merge_old_weight
            out[:n] = w * old[:n] + (1.0 - w) * new[:n]
        return out

    def _blended(self, chunk: np.ndarray, index: int) -> np.ndarray:
        """``chunk[index + 1:]`` started from the last command (arm-joint offset to ``chunk[index]`` blended out)."""
        suffix = chunk[index + 1 :]
        if self._last is None or suffix.shape[0] == 0 or self._last.shape[0] != suffix.shape[1]:
            return suffix
        cols = self._arm_cols if self._arm_cols is not None else np.arange(suffix.shape[1])
        cols = cols[cols < suffix.shape[1]]
        return blend(self._last, suffix, self._blend_steps, anchor=chunk[index], columns=cols)

    def _arm_columns(self, n_measured: int) -> np.ndarray:
        """Chunk columns that are arm joints: ``etca.arm_joints``, else the first ``n_measured``."""
        joints = self.config.etca.arm_joints
        return np.asarray(joints if joints is not None else range(n_measured), dtype=np.int64)


_CONDITIONING: dict[str, tuple[str, ...]] = {"rtc": ("leftover", "delay"), "rollout": ("state",)}
"""The keyword arguments each conditioned method passes to the policy."""


def _accepts(policy: Policy, names: tuple[str, ...]) -> bool:
    """Whether ``policy`` can be called with these keyword arguments (``**kwargs`` counts)."""
    try:
        params = inspect.signature(policy).parameters.values()
    except (TypeError, ValueError):  # no signature to read (a builtin): let the call itself decide
        return True
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return True
    keyword = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    named = {p.name for p in params if p.kind in keyword}
    return set(names) <= named
