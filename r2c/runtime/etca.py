"""Execution-Trajectory-Conditioned Alignment (ETCA): where to resume inside a chunk that arrived late.

While a chunk is being inferred the robot keeps moving, so when the chunk arrives it cannot be executed
from its start. ETCA compares the joint states measured since the observation was captured with every
candidate prefix of the new chunk and resumes right after the prefix that matches the executed motion,
or rejects the chunk when nothing matches clearly.

numpy only (this module is part of the torch-free runtime).

Units: joint positions in radians (any consistent unit works; thresholds are in the same unit). Indices are
chunk rows: ``chunk[0]`` is the plan at the observation's capture time, ``chunk[i]`` the plan ``i`` control
steps later. ``k_time`` is the row the elapsed time (commands executed since capture) points at.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from r2c.errors import R2CError


class ETCAInputError(R2CError, ValueError):
    """Bad shapes or values given to :meth:`ETCA.align` or :func:`blend` (one clear sentence)."""


@dataclass(frozen=True)
class ETCAConfig:
    """Settings of :class:`ETCA`. Distances are 2-norms over the arm joints, in radians.

    Defaults come from ``r2c bench etca`` (30 Hz, 50-step chunks, 7-joint arm with 0.1 s tracking lag and
    1 mrad encoder noise), chosen on its tuning seed only (``--seed 0``; figures are reported on seed 1);
    see docs/etca.md for the sweep that chose them.

    Attributes:
        arm_joints: chunk columns that are arm joints compared with the measured states. ``None``: the first
            ``J`` columns, where ``J`` is the width of ``executed``.
        candidates: explicit candidate indices ``K``; ``None``: every row that leaves ``min_suffix`` rows after it.
        max_time_offset: if set, only candidates with ``|k - k_time| <= max_time_offset`` are searched.
        min_suffix: rows that must remain after ``k*`` for the chunk to be usable.
        lambda_end: weight of the terminal error ``d_end``.
        lambda_dir: weight of the direction term ``d_dir`` (in [0, 2]).
        lambda_time: weight per index of the time prior ``|k - k_time|`` (radians per step).
        max_path_error: accept only if ``d_path(k*)`` is at most this.
        max_end_error: accept only if ``d_end(k*)`` is at most this.
        max_dir_error: accept only if ``d_dir(k*)`` is at most this (0.5: within 60 degrees). A prefix that did
            not move while the robot did has ``d_dir = 1`` and is rejected by it.
        margin: the best cost must beat every competitor's cost by at least this much.
        window: candidates within ``+-window`` indices of ``k*`` are neighbours, never competitors.
        competitor_distance: a candidate is a competitor only if its chunk state is farther than this from
            ``chunk[k*]`` (a different place on the chunk, not the same dwell or a revisit of the same state).
        min_motion: executed motion below this (max distance from the first state) is "near-stationary";
            a net displacement below it leaves the direction undefined (``d_dir = 0``).
        blend_steps: rows of the suffix over which :func:`blend` removes the offset from the current command.
    """

    arm_joints: tuple[int, ...] | None = None
    candidates: tuple[int, ...] | None = None
    max_time_offset: int | None = None
    min_suffix: int = 1
    lambda_end: float = 1.0
    lambda_dir: float = 0.05
    lambda_time: float = 0.01
    max_path_error: float = 0.05
    max_end_error: float = 0.05
    max_dir_error: float = 0.5
    margin: float = 0.01
    window: int = 3
    competitor_distance: float = 0.05
    min_motion: float = 0.01
    blend_steps: int = 5

    def __post_init__(self) -> None:
        for name in ("lambda_end", "lambda_dir", "lambda_time", "margin", "competitor_distance", "min_motion"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ETCAInputError(f"ETCAConfig.{name} must be a finite number >= 0, got {getattr(self, name)!r}.")
        for name in ("max_path_error", "max_end_error", "max_dir_error"):
            if not getattr(self, name) > 0:
                raise ETCAInputError(f"ETCAConfig.{name} must be > 0, got {getattr(self, name)!r}.")
        if self.window < 0 or self.blend_steps < 0 or self.min_suffix < 1:
            raise ETCAInputError("ETCAConfig.window and blend_steps must be >= 0 and min_suffix >= 1.")
        _check_sequence("arm_joints", self.arm_joints)
        _check_sequence("candidates", self.candidates)
        if self.max_time_offset is not None and self.max_time_offset < 0:
            raise ETCAInputError(f"ETCAConfig.max_time_offset must be >= 0, got {self.max_time_offset}.")


@dataclass
class Alignment:
    """Result of :meth:`ETCA.align`.

    ``index`` is ``k*``, the chunk row that matches the robot's current state (execution continues with
    ``chunk[k* + 1]``); ``None`` when rejected. The per-candidate arrays (all of shape ``(len(candidates),)``)
    are there for debugging and plots.
    """

    accepted: bool
    index: int | None
    reason: str
    k_time: float
    candidates: np.ndarray = field(repr=False)
    cost: np.ndarray = field(repr=False)
    d_path: np.ndarray = field(repr=False)
    d_end: np.ndarray = field(repr=False)
    d_dir: np.ndarray = field(repr=False)
    best: int | None = None
    """Argmin of the cost (set even when rejected)."""
    competitor: int | None = None
    """The best candidate outside the window around ``best`` (``None`` if there is none)."""
    gap: float | None = None
    """``cost[competitor] - cost[best]`` (``None`` without a competitor)."""
    stationary: bool = False
    """Whether the executed motion was near-stationary."""

    def costs(self) -> dict[int, float]:
        """Candidate index -> total cost."""
        return {int(k): float(c) for k, c in zip(self.candidates, self.cost, strict=True)}


def _as_2d(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2:
        raise ETCAInputError(f"ETCA: {name} must be a 2-D array (rows = control steps), got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ETCAInputError(f"ETCA: {name} contains NaN or inf.")
    return arr


def resample_prefixes(arm_chunk: np.ndarray, ks: np.ndarray, m: int) -> np.ndarray:
    """Linearly resample each prefix ``arm_chunk[0..k]`` to ``m`` states.

    Args:
        arm_chunk: (N, J) float chunk (arm joints only).
        ks: (K,) int candidate end indices, each in [0, N-1].
        m: number of states to produce (>= 1). With ``m == 1`` the single state is ``arm_chunk[k]``.

    Returns:
        (K, m, J) float64: row ``m_i`` of prefix ``k`` sits at fractional chunk position ``m_i * k / (m - 1)``.
    """
    ks = np.asarray(ks, dtype=np.float64)
    pos = ks[:, None] * (np.linspace(0.0, 1.0, m)[None, :] if m > 1 else np.ones((1, 1)))
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, arm_chunk.shape[0] - 1)
    frac = (pos - lo)[..., None]
    return arm_chunk[lo] * (1.0 - frac) + arm_chunk[hi] * frac


class ETCA:
    """Match the executed joint trajectory against prefixes of a new chunk.

    For each candidate ``k`` in ``K`` the arm-joint prefix ``[a_0 .. a_k]`` is linearly resampled to the
    ``M`` measured states ``q_0 .. q_{M-1}`` (``Ã^(k)``) and scored:

    - ``d_path(k) = mean_m ||q_m - Ã^(k)_m||``
    - ``d_end(k)  = ||q_{M-1} - a_k||``
    - ``d_dir(k)  = 1 - cos(q_{M-1} - q_0, a_k - a_0)``, in [0, 2]: disagreement between the executed
      displacement and the prefix displacement. When the executed net displacement is below ``min_motion``
      the direction is undefined and ``d_dir = 0``; when the robot moved but the prefix did not,
      ``d_dir = 1`` (treated as orthogonal).
    - ``cost(k) = d_path + lambda_end d_end + lambda_dir d_dir + lambda_time |k - k_time|``

    ``k* = argmin cost``. The match is accepted when all of these hold:

    1. ``d_path(k*) <= max_path_error``, ``d_end(k*) <= max_end_error`` and ``d_dir(k*) <= max_dir_error``
       (the last only bites when the executed direction is defined);
    2. distinctness: let the competitors be the candidates ``k`` with ``|k - k*| > window`` whose chunk state
       ``a_k`` is farther than ``competitor_distance`` from ``a_{k*}``. The best competitor's cost must exceed
       ``cost(k*)`` by at least ``margin``. Neighbours within the window are the same match smeared over a few
       rows; far rows at the same place (a dwell, or a periodic motion revisiting the state) resume the same
       motion, so neither counts as a competitor, and among those the time prior picks the time-consistent one;
    3. ``k*`` leaves at least ``min_suffix`` rows to execute.

    Ambiguity rule (distinctness fails): if the executed motion is near-stationary (every state within
    ``min_motion`` of the first) the motion carries no index information, so ETCA falls back to the time
    index ``k_time`` provided that row itself passes the thresholds of 1 (the chunk is near-stationary
    and consistent there too); otherwise the chunk is rejected, and inference restarts from the newest
    observation.
    """

    def __init__(self, config: ETCAConfig | None = None) -> None:
        self.config = config if config is not None else ETCAConfig()

    def _arm_columns(self, executed: np.ndarray, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        j_exec, j_chunk = executed.shape[1], chunk.shape[1]
        joints = self.config.arm_joints
        if joints is None:
            if j_exec > j_chunk:
                raise ETCAInputError(
                    f"ETCA: executed has {j_exec} joints but the chunk only {j_chunk} columns; set arm_joints."
                )
            return executed, chunk[:, :j_exec]
        idx = np.asarray(joints, dtype=np.int64)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= j_chunk:
            raise ETCAInputError(f"ETCA: arm_joints {joints} must be chunk columns in [0, {j_chunk - 1}].")
        if j_exec == idx.size:
            return executed, chunk[:, idx]
        if j_exec == j_chunk:
            return executed[:, idx], chunk[:, idx]
        raise ETCAInputError(
            f"ETCA: executed has {j_exec} columns; expected {idx.size} (the arm joints) or {j_chunk} (full width)."
        )

    def _candidates(self, n: int, k_time: float) -> np.ndarray:
        cfg = self.config
        last = n - 1 - cfg.min_suffix
        if cfg.candidates is None:
            ks = np.arange(0, last + 1, dtype=np.int64)
        else:
            ks = np.unique(np.asarray(cfg.candidates, dtype=np.int64))
            ks = ks[(ks >= 0) & (ks <= last)]
        if cfg.max_time_offset is not None:
            ks = ks[np.abs(ks - k_time) <= cfg.max_time_offset]
        return ks

    def align(self, executed: np.ndarray, chunk: np.ndarray, k_time: float) -> Alignment:
        """Find where to resume in ``chunk``.

        Args:
            executed: (M, J) measured arm-joint states since the observation was captured, oldest first,
                ``M >= 1`` (the last row is the robot's current state). May also be full width (M, J').
            chunk: (N, J') the new chunk, ``N >= 2``, ``J' >= J``; row 0 is the plan at capture time.
            k_time: the index estimated from elapsed time (commands executed since capture), >= 0.

        Returns:
            :class:`Alignment`; when accepted, execution continues with ``chunk[index + 1]``.

        Raises:
            ETCAInputError: on bad shapes or values.
        """
        cfg = self.config
        executed = _as_2d("executed", executed)
        chunk = _as_2d("chunk", chunk)
        if executed.shape[0] < 1 or executed.shape[1] < 1:
            raise ETCAInputError(f"ETCA: executed must have at least one state and one joint, got {executed.shape}.")
        if chunk.shape[0] < cfg.min_suffix + 1:
            raise ETCAInputError(f"ETCA: chunk needs at least {cfg.min_suffix + 1} rows, got {chunk.shape[0]}.")
        if not np.isfinite(k_time) or k_time < 0:
            raise ETCAInputError(f"ETCA: k_time must be a finite number >= 0, got {k_time!r}.")
        q, arm = self._arm_columns(executed, chunk)
        ks = self._candidates(chunk.shape[0], float(k_time))
        empty = np.zeros(0)
        if ks.size == 0:
            return Alignment(False, None, "no candidate index to search", float(k_time), ks, empty, empty, empty, empty)

        m = q.shape[0]
        prefixes = resample_prefixes(arm, ks, m)  # (K, M, J)
        d_path = np.linalg.norm(prefixes - q[None], axis=2).mean(axis=1)
        d_end = np.linalg.norm(arm[ks] - q[-1][None], axis=1)

        disp_exec = q[-1] - q[0]
        n_exec = float(np.linalg.norm(disp_exec))
        stationary = bool(np.linalg.norm(q - q[0], axis=1).max() < cfg.min_motion)
        if n_exec < cfg.min_motion:
            d_dir = np.zeros(ks.size)
        else:
            disp_pre = arm[ks] - arm[0]
            n_pre = np.linalg.norm(disp_pre, axis=1)
            moved = n_pre >= cfg.min_motion
            cos = np.where(moved, disp_pre @ disp_exec / np.maximum(n_pre * n_exec, 1e-12), 0.0)
            d_dir = np.where(moved, 1.0 - np.clip(cos, -1.0, 1.0), 1.0)

        d_time = np.abs(ks - float(k_time))
        cost = d_path + cfg.lambda_end * d_end + cfg.lambda_dir * d_dir + cfg.lambda_time * d_time
        best = int(np.argmin(cost))
        k_best = int(ks[best])

        far = np.abs(ks - k_best) > cfg.window
        elsewhere = np.linalg.norm(arm[ks] - arm[k_best][None], axis=1) > cfg.competitor_distance
        rivals = np.flatnonzero(far & elsewhere)
        competitor = gap = None
        if rivals.size:
            r = int(rivals[np.argmin(cost[rivals])])
            competitor, gap = int(ks[r]), float(cost[r] - cost[best])

        def result(accepted: bool, index: int | None, reason: str) -> Alignment:
            return Alignment(
                accepted, index, reason, float(k_time), ks, cost, d_path, d_end, d_dir,
                best=k_best, competitor=competitor, gap=gap, stationary=stationary,
            )  # fmt: skip

        if d_path[best] > cfg.max_path_error or d_end[best] > cfg.max_end_error:
            return result(
                False,
                None,
                f"no prefix matches the executed motion: best k={k_best} has path error {d_path[best]:.4f} "
                f"(max {cfg.max_path_error}) and end error {d_end[best]:.4f} (max {cfg.max_end_error})",
            )
        if d_dir[best] > cfg.max_dir_error:
            return result(
                False,
                None,
                f"direction conflict: best k={k_best} moves against the executed motion "
                f"(d_dir {d_dir[best]:.3f} > {cfg.max_dir_error})",
            )
        if gap is not None and gap < cfg.margin:
            if stationary:
                k_t = round(float(k_time))
                hit = np.flatnonzero(ks == k_t)
                if hit.size and d_path[hit[0]] <= cfg.max_path_error and d_end[hit[0]] <= cfg.max_end_error:
                    return result(True, k_t, "near-stationary motion: fell back to the time index")
            return result(
                False,
                None,
                f"ambiguous: k={k_best} beats k={competitor} by only {gap:.4f} (margin {cfg.margin})",
            )
        return result(True, k_best, f"matched k={k_best} (path {d_path[best]:.4f}, end {d_end[best]:.4f})")


def blend(
    current: np.ndarray,
    suffix: np.ndarray,
    steps: int,
    anchor: np.ndarray | None = None,
    columns: Sequence[int] | None = None,
) -> np.ndarray:
    """Start ``suffix`` from ``current`` and remove the offset linearly over ``steps`` rows.

    The offset is ``current - anchor``, where ``anchor`` is the chunk row just before the suffix (``chunk[k*]``,
    the row matched to the robot's state): when the new chunk continues the old command stream exactly, the
    offset is zero and the suffix is unchanged. Row ``j`` becomes
    ``suffix[j] + (1 - (j + 1) / (steps + 1)) * (current - anchor)`` for ``j < steps`` and ``suffix[j]`` after,
    so the suffix keeps its own velocity while the jump is spread over ``steps + 1`` control steps.

    Args:
        current: (J',) the command being executed now.
        suffix: (R, J') the rows to execute next (``chunk[k* + 1:]``); ``R = 0`` gives an empty (0, J') result.
        steps: blend length in rows (0 = no blending).
        anchor: (J',) ``chunk[k*]``; ``None``: ``suffix[0]`` (then the first row steps from ``current``
            towards ``suffix[0]`` by ``1 / (steps + 1)`` of the gap).
        columns: the columns to blend (the arm joints); the others are taken from ``suffix`` unchanged, so
            a discrete command such as a gripper switches at once instead of passing through fractions.
            ``None``: every column.

    Returns:
        (R, J') float64 array (a new array; inputs are not modified).
    """
    current = np.asarray(current, dtype=np.float64)
    suffix = np.asarray(suffix, dtype=np.float64)
    if suffix.ndim != 2 or current.shape != suffix.shape[1:]:
        raise ETCAInputError(
            f"blend: current must be (J',) and suffix (R, J'), got {current.shape} and {suffix.shape}."
        )
    if anchor is not None:
        ref = np.asarray(anchor, dtype=np.float64)
        if ref.shape != current.shape:
            raise ETCAInputError(f"blend: anchor must be (J',) like current {current.shape}, got {ref.shape}.")
    if steps < 0:
        raise ETCAInputError(f"blend: steps must be >= 0, got {steps}.")
    cols = np.arange(current.size) if columns is None else np.asarray(columns, dtype=np.int64).reshape(-1)
    if cols.size and (cols.min() < 0 or cols.max() >= current.size):
        raise ETCAInputError(f"blend: columns {tuple(cols.tolist())} must lie in [0, {current.size - 1}].")
    out = suffix.copy()
    n = min(steps, suffix.shape[0])
    if n == 0:  # nothing to blend (no steps, or an empty suffix)
        return out
    if anchor is None:
        ref = suffix[0]
    w = 1.0 - (np.arange(1, n + 1) / (steps + 1.0))
    out[:n, cols] += w[:, None] * (current[cols] - ref[cols])[None, :]
    return out


def _check_sequence(name: str, values: Sequence[int] | None) -> None:
    if values is not None and not all(isinstance(v, int | np.integer) for v in values):
        raise ETCAInputError(f"ETCAConfig.{name} must hold integers.")
