"""The simulated world of ``r2c bench etca``: a 7-joint arm, via-point tasks, a chunking policy, latencies.

- :class:`SimArm`: joint-space plant with joint limits, first-order tracking lag (velocity command
  ``kp * (command - q)``), per-joint velocity and acceleration limits, and Gaussian encoder noise.
- :func:`make_task`: several via-points reached in order; each segment has two homotopy classes (a detour
  to either side, like passing an obstacle above or below).
- :class:`ViaPointPolicy`: returns chunks of absolute joint targets (default 50 rows at 30 Hz, plus a
  gripper column) planned from the observation it was given: row 0 is the observed state, the rows after
  follow the current segment with a position-dependent speed profile and stop at the via-point, where the
  chunk holds until the task reports the via-point reached. When the observed state does not yet commit to
  a side of the detour, the policy picks the side at random (a bimodal policy); once the arm is on one
  side it follows that side. Two optional keywords condition a call on the chunk being executed, for the
  executor's ``rtc`` and ``rollout`` baselines: ``leftover``/``delay`` (RTC's guided inpainting: reproduce
  the ``delay`` committed rows, continue from the last of them, and keep the side the leftover is on) and
  ``state`` (VLASH: plan from a state rolled forward instead of the observed one).
- :class:`FixedLatency` and :class:`JitteredLatency` (lognormal with a heavy-tail mixture).

Everything is seeded and deterministic. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Franka-like joint limits (rad); the tasks stay well inside them.
_LOWER = np.array([-2.8, -1.7, -2.8, -3.0, -2.8, -0.1, -2.8])
_UPPER = np.array([2.8, 1.7, 2.8, -0.1, 2.8, 3.7, 2.8])


@dataclass(frozen=True)
class ArmConfig:
    """Plant parameters (rad, s).

    ``jump_tolerance`` is the tracking tolerance the benchmark checks jumps against: the largest command
    change per control step the slowest joint can follow within one step (``min(v_max) / fps``).
    """

    lower: tuple[float, ...] = tuple(_LOWER)
    upper: tuple[float, ...] = tuple(_UPPER)
    kp: float = 10.0  # 1/s: tracking lag time constant 0.1 s
    v_max: tuple[float, ...] = (1.2, 1.2, 1.5, 1.5, 2.0, 2.0, 2.0)
    a_max: float = 4.0  # rad/s^2, every joint
    noise_std: float = 1e-3  # encoder noise, rad
    substeps: int = 4  # integration steps per control step
    fps: float = 30.0

    @property
    def n_joints(self) -> int:
        return len(self.lower)

    @property
    def jump_tolerance(self) -> float:
        return float(min(self.v_max) / self.fps)


class SimArm:
    """Joint-space arm. ``advance(t0, t1)`` integrates the plant (a :class:`SimClock` listener)."""

    def __init__(self, config: ArmConfig, q0: np.ndarray, rng: np.random.Generator) -> None:
        self.config = config
        self.lower, self.upper = np.asarray(config.lower), np.asarray(config.upper)
        self.v_max = np.asarray(config.v_max)
        self.q = np.clip(np.asarray(q0, dtype=np.float64).copy(), self.lower, self.upper)
        self.v = np.zeros_like(self.q)
        self.command = self.q.copy()
        self._rng = rng

    def measure(self) -> np.ndarray:
        """Encoder reading: true position plus Gaussian noise, (J,) rad."""
        return self.q + self._rng.normal(0.0, self.config.noise_std, self.q.shape)

    def send(self, command: np.ndarray) -> None:
        self.command = np.clip(np.asarray(command, dtype=np.float64)[: self.q.size], self.lower, self.upper)

    def advance(self, t0: float, t1: float) -> None:
        cfg = self.config
        n = max(1, round((t1 - t0) * cfg.fps * cfg.substeps))
        h = (t1 - t0) / n
        dv_max = cfg.a_max * h
        for _ in range(n):
            v_des = np.clip(cfg.kp * (self.command - self.q), -self.v_max, self.v_max)
            self.v += np.clip(v_des - self.v, -dv_max, dv_max)
            self.q += self.v * h
            hit = (self.q < self.lower) | (self.q > self.upper)
            if hit.any():
                self.q = np.clip(self.q, self.lower, self.upper)
                self.v[hit] = 0.0


@dataclass(frozen=True)
class TaskConfig:
    """Task generation (rad): ``n_via`` via-points, segment lengths in ``segment_len``, detour amplitude."""

    n_via: int = 4
    segment_len: tuple[float, float] = (0.4, 0.8)
    detour: float = 0.15
    fork: float = 0.3  # fraction of a segment after which the two sides separate (an obstacle mid-way)
    reach_tol: float = 0.02
    min_turn_cos: float = 0.2  # consecutive segments never turn back (keeps backtracking counts honest)
    limit_margin: float = 0.3


@dataclass
class Task:
    """Start state (J,), via-points (P, J), unit detour directions (P, J) orthogonal to each segment."""

    start: np.ndarray
    via: np.ndarray
    normals: np.ndarray
    config: TaskConfig


def make_task(rng: np.random.Generator, arm: ArmConfig, config: TaskConfig) -> Task:
    """Random via-point task inside the joint limits (deterministic for a given generator state)."""
    lo = np.asarray(arm.lower) + config.limit_margin
    hi = np.asarray(arm.upper) - config.limit_margin
    start = lo + (hi - lo) * rng.uniform(0.3, 0.7, lo.size)
    via, normals = [], []
    q, prev = start, None
    while len(via) < config.n_via:
        u = rng.normal(size=lo.size)
        u /= np.linalg.norm(u)
        if prev is not None and u @ prev < config.min_turn_cos:
            continue
        nxt = q + u * rng.uniform(*config.segment_len)
        if np.any(nxt < lo) or np.any(nxt > hi):
            continue
        n = rng.normal(size=lo.size)
        n -= (n @ u) * u
        normals.append(n / np.linalg.norm(n))
        via.append(nxt)
        q, prev = nxt, u
    return Task(start, np.asarray(via), np.asarray(normals), config)


class TaskTracker:
    """Which via-point is next; the episode is done when the last one has been reached within tolerance."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self.phase = 0
        self.reached_at: list[float] = []

    @property
    def done(self) -> bool:
        return self.phase >= len(self.task.via)

    def update(self, q_true: np.ndarray, t: float) -> None:
        while not self.done and np.linalg.norm(q_true - self.task.via[self.phase]) <= self.task.config.reach_tol:
            self.phase += 1
            self.reached_at.append(t)


@dataclass(frozen=True)
class PolicyConfig:
    """Chunking policy: chunk rows, rate, speed profile (chord speed, rad/s), offset decay and bimodality."""

    chunk_len: int = 50
    fps: float = 30.0
    cruise: float = 0.6
    accel: float = 1.5
    start_speed: float = 0.05
    correction_steps: float = 8.0  # observed off-path offset decays with this time constant (rows)
    commit: float = 0.03  # lateral offset (rad) beyond which the arm is committed to one side
    mode_prob: float = 0.5  # chance an uncommitted plan takes the second side


class ViaPointPolicy:
    """observation dict (``state`` (J,), ``phase`` int) -> chunk (N, J + 1): arm targets + gripper.

    Call as ``policy(observation)``, ``policy(observation, state=q)`` (plan from ``q`` (J,) instead of the
    observed state: the chunk's row 0 is ``q``) or ``policy(observation, leftover=rows, delay=d)`` (``rows``
    (L, J + 1) the old chunk's rows still to run, the first ``d`` of which run during inference: the chunk is
    ``[observed state, rows[:d], plan from rows[d - 1] ...]``, and an uncommitted plan takes the side the
    leftover rows are on, as RTC's guidance towards the old chunk does).
    """

    def __init__(self, task: Task, config: PolicyConfig, rng: np.random.Generator) -> None:
        self.task, self.config, self._rng = task, config, rng
        self.calls = 0
        self.mode_flips = 0
        self._last_mode: dict[int, int] = {}

    def _segment(self, p: int) -> tuple[np.ndarray, np.ndarray, float]:
        a = self.task.start if p == 0 else self.task.via[p - 1]
        b = self.task.via[p]
        length = float(np.linalg.norm(b - a))
        return a, (b - a) / length, length

    def _speed(self, s: np.ndarray | float, length: float) -> np.ndarray:
        c = self.config
        return np.minimum(c.cruise, np.minimum(np.sqrt(c.start_speed**2 + 2 * c.accel * np.maximum(s, 0.0)),
                                               np.sqrt(2 * c.accel * np.maximum(length - s, 0.0))))  # fmt: skip

    def __call__(
        self,
        observation: dict[str, Any],
        state: np.ndarray | None = None,
        leftover: np.ndarray | None = None,
        delay: int = 0,
    ) -> np.ndarray:
        observed = np.asarray(observation["state"], dtype=np.float64)
        p = int(observation["phase"])
        if leftover is None or delay <= 0:
            return self._plan(observed if state is None else np.asarray(state, dtype=np.float64), p, None)
        rows = np.asarray(leftover, dtype=np.float64)
        delay = min(int(delay), rows.shape[0], self.config.chunk_len - 2)
        plan = self._plan(rows[delay - 1, :-1], p, rows[:, :-1])
        head = np.concatenate([observed, plan[:1, -1]])[None]
        return np.concatenate([head, rows[:delay], plan[1:]])[: self.config.chunk_len]

    def _side_of(self, rows: np.ndarray, p: int) -> int:
        """The detour side (+1/-1) that rows of segment ``p`` are committed to, or 0."""
        a, u, length = self._segment(p)
        s = np.clip((rows - a) @ u, 0.0, length)
        lateral = (rows - a - s[:, None] * u) @ self.task.normals[p]
        i = int(np.argmax(np.abs(lateral)))
        return 0 if abs(lateral[i]) <= self.config.commit else (1 if lateral[i] > 0 else -1)

    def _plan(self, q: np.ndarray, p: int, guide: np.ndarray | None) -> np.ndarray:
        """A chunk from state ``q`` (J,) in phase ``p``; ``guide`` (L, J): rows whose side an open choice keeps."""
        c = self.config
        self.calls += 1
        n_via = len(self.task.via)
        out = np.empty((c.chunk_len, q.size + 1))
        if p >= n_via:
            out[:, :-1] = q
            out[:, -1] = float(n_via % 2)
            return out
        a, u, length = self._segment(p)
        normal = self.task.normals[p]
        s0 = float(np.clip((q - a) @ u, 0.0, length))
        fork = self.task.config.fork * length
        lateral = float((q - a - s0 * u) @ normal)
        committed = abs(lateral) > c.commit
        guided = self._side_of(guide, p) if guide is not None and not committed else 0
        if committed:
            mode = 1 if lateral > 0 else -1
        elif guided:
            mode = guided
        else:
            mode = -1 if self._rng.random() < c.mode_prob else 1
        if p in self._last_mode and self._last_mode[p] != mode:
            self.mode_flips += 1
        self._last_mode[p] = mode
        amp = mode * self.task.config.detour

        def on_path(s: np.ndarray) -> np.ndarray:
            bump = np.sin(np.pi * np.clip((s - fork) / (length - fork), 0.0, 1.0))
            return a + s[:, None] * u + (amp * bump)[:, None] * normal

        s = np.empty(c.chunk_len)
        s[0] = s0
        dt = 1.0 / c.fps
        for i in range(1, c.chunk_len):
            s[i] = min(length, s[i - 1] + float(self._speed(s[i - 1], length)) * dt)
        offset = q - on_path(np.array([s0]))[0]
        decay = np.exp(-np.arange(c.chunk_len) / c.correction_steps)
        out[:, :-1] = on_path(s) + decay[:, None] * offset[None, :]
        out[:, -1] = float(p % 2)  # gripper column: not an arm joint (ETCA ignores it)
        return out


class SimRobot:
    """The :class:`~r2c.runtime.executor.Robot` of the benchmark: arm + task tracker + true-state log."""

    def __init__(self, arm: SimArm, tracker: TaskTracker) -> None:
        self.arm, self.tracker = arm, tracker
        self.true_states: list[np.ndarray] = []

    def observe(self) -> dict[str, Any]:
        return {"state": self.arm.measure(), "phase": self.tracker.phase}

    def read_joints(self) -> np.ndarray:
        self.true_states.append(self.arm.q.copy())
        return self.arm.measure()

    def send(self, command: np.ndarray) -> None:
        self.arm.send(command)

    def advance(self, t0: float, t1: float) -> None:
        self.arm.advance(t0, t1)
        self.tracker.update(self.arm.q, t1)


@dataclass
class FixedLatency:
    """Every request takes ``seconds``."""

    seconds: float

    def __call__(self) -> float:
        return self.seconds


@dataclass
class JitteredLatency:
    """Lognormal latency with mean ``mean_s`` and log-sd ``sigma``, times ``tail_scale`` with ``tail_prob``.

    The lognormal already has a heavy right tail; the mixture adds rare stalls (a GC pause, a busy GPU).
    """

    mean_s: float
    sigma: float
    rng: np.random.Generator
    tail_prob: float = 0.05
    tail_scale: float = 2.5
    samples: list[float] = field(default_factory=list)

    def __call__(self) -> float:
        x = self.mean_s * float(np.exp(self.sigma * self.rng.normal() - 0.5 * self.sigma**2))
        if self.rng.random() < self.tail_prob:
            x *= self.tail_scale
        self.samples.append(x)
        return x
