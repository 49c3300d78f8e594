"""ETCA alignment: the issue's cases (continuation, wrong time, lag, reversed/unrelated, ambiguity, shapes)."""

from __future__ import annotations

import numpy as np
import pytest

from r2c.errors import R2CError
from r2c.runtime import ETCA, Alignment, ETCAConfig
from r2c.runtime.etca import ETCAInputError, blend, resample_prefixes

J = 7
RNG = np.random.default_rng(7)
START = RNG.uniform(-1.0, 1.0, J)
DIR = RNG.normal(size=J)
DIR /= np.linalg.norm(DIR)
SIDE = RNG.normal(size=J)
SIDE -= (SIDE @ DIR) * DIR
SIDE /= np.linalg.norm(SIDE)


def path(t: np.ndarray) -> np.ndarray:
    """A curved 7-joint path; t in chunk rows, about 0.02 rad per row."""
    t = np.asarray(t, dtype=np.float64)[:, None]
    return START + 0.02 * t * DIR + 0.08 * np.sin(t / 15.0) * SIDE


def chunk_with_gripper(n: int = 50, offset: float = 0.0) -> np.ndarray:
    arm = path(np.arange(n) + offset)
    return np.concatenate([arm, np.ones((n, 1))], axis=1)  # column 7: gripper, not an arm joint


def noisy(x: np.ndarray, std: float = 1e-3) -> np.ndarray:
    return x + np.random.default_rng(0).normal(0.0, std, x.shape)


def test_continuation_is_accepted_at_the_right_index() -> None:
    chunk = chunk_with_gripper()
    executed = noisy(path(np.arange(13)))  # the robot followed the chunk for 12 steps
    result = ETCA().align(executed, chunk, k_time=12)
    assert isinstance(result, Alignment)
    assert result.accepted, result.reason
    assert result.index == 12
    costs = result.costs()
    assert len(costs) == result.candidates.size == result.cost.size == 49  # rows 0..N-2
    assert min(costs, key=costs.get) == 12


@pytest.mark.parametrize("k_time", [0, 4, 20, 30])
def test_wrong_elapsed_time_does_not_mislead_a_clear_trajectory(k_time: int) -> None:
    result = ETCA().align(noisy(path(np.arange(13))), chunk_with_gripper(), k_time=k_time)
    assert result.accepted, result.reason
    assert abs(result.index - 12) <= 1


def test_lagging_robot_is_matched_by_state_not_by_time() -> None:
    # 16 control steps elapsed (k_time = 15) but the lagging arm only got to row 8 of the path.
    executed = noisy(path(np.linspace(0.0, 8.0, 16)))
    result = ETCA().align(executed, chunk_with_gripper(), k_time=15)
    assert result.accepted, result.reason
    assert abs(result.index - 8) <= 1
    assert result.cost[result.candidates == result.index][0] < result.cost[result.candidates == 15][0]


def test_reversed_chunk_is_rejected() -> None:
    executed = noisy(path(np.arange(13)))
    reversed_arm = path(12.0 - np.arange(50))  # starts where the robot is going, runs back along the path
    result = ETCA().align(executed, reversed_arm, k_time=12)
    assert not result.accepted
    assert result.index is None
    assert "no prefix matches" in result.reason


def test_chunk_going_the_opposite_way_from_the_capture_state_is_rejected() -> None:
    executed = noisy(path(np.arange(13)))
    backwards = path(-np.arange(50.0))  # same start, opposite direction
    assert not ETCA().align(executed, backwards, k_time=12).accepted


def test_chunk_reversing_right_after_a_short_motion_is_rejected_by_direction() -> None:
    executed = noisy(path(np.arange(3)))  # only 2 steps (~45 mrad): k=0 alone would pass the thresholds
    backwards = path(-np.arange(50.0))
    result = ETCA().align(executed, backwards, k_time=2)
    assert not result.accepted
    assert "direction conflict" in result.reason


def test_unrelated_chunk_is_rejected() -> None:
    executed = noisy(path(np.arange(13)))
    other = START + 0.4 + 0.01 * np.arange(50)[:, None] * np.roll(DIR, 3)
    result = ETCA().align(executed, other, k_time=12)
    assert not result.accepted and "no prefix matches" in result.reason


def test_near_stationary_robot_and_holding_chunk_follow_the_time_index() -> None:
    q = START.copy()
    executed = noisy(np.repeat(q[None], 10, axis=0))
    hold = noisy(np.repeat(q[None], 50, axis=0), 5e-4)  # the chunk holds still too
    result = ETCA().align(executed, hold, k_time=9)
    assert result.accepted, result.reason
    assert result.stationary
    assert result.index == 9


def test_near_stationary_robot_on_a_chunk_that_starts_moving_resumes_at_its_start() -> None:
    # The robot held still while the chunk (planned from the same state) starts moving: time would skip
    # ahead to row 14, far from the arm; ETCA resumes near the chunk's start instead.
    q = START.copy()
    executed = noisy(np.repeat(q[None], 15, axis=0))
    t = np.arange(50.0)
    moving = q + (0.5 * 1.5 * (t / 30.0) ** 2)[:, None] * DIR  # accelerating from rest at 1.5 rad/s^2
    result = ETCA().align(executed, moving, k_time=14)
    assert result.accepted, result.reason
    assert result.index <= 6  # the time prior buys a little catch-up while the chunk is still slow
    assert np.linalg.norm(moving[result.index] - q) < 0.03 < np.linalg.norm(moving[14] - q)


def _two_places(k_time: float, config: ETCAConfig) -> Alignment:
    """Robot moves 30 mrad along DIR; the chunk steps there but 30 mrad to one side, holds, then the other side.

    Both holds are equally far from every executed state (the offset is orthogonal to the motion), so
    the shape costs tie and only the time prior separates the two places.
    """
    m = np.linspace(0.0, 1.0, 11)[:, None]
    executed = START + 0.03 * m * DIR
    chunk = np.empty((40, J))
    chunk[0] = START
    chunk[1:12] = START + 0.03 * DIR + 0.03 * SIDE
    chunk[12:] = START + 0.03 * DIR - 0.03 * SIDE
    return ETCA(config).align(executed, chunk, k_time=k_time)


def test_two_separated_minima_within_the_margin_are_rejected() -> None:
    cfg = ETCAConfig(lambda_time=0.002)  # a weak time prior: 3 indices cost only 0.006 < margin 0.01
    result = _two_places(k_time=11.5, config=cfg)
    assert result.best == 11 and result.competitor == 15
    assert not result.stationary
    assert not result.accepted
    assert "ambiguous" in result.reason
    assert result.gap is not None and result.gap < cfg.margin


def test_a_strong_time_prior_breaks_the_tie_towards_the_time_consistent_place() -> None:
    result = _two_places(k_time=4, config=ETCAConfig(lambda_time=0.01, margin=0.05))
    assert result.accepted, result.reason
    assert result.index == 4


def test_near_stationary_ambiguity_falls_back_to_the_time_index() -> None:
    executed = noisy(np.repeat(START[None], 11, axis=0))
    chunk = np.empty((40, J))
    chunk[:12] = START + 0.03 * SIDE
    chunk[12:] = START - 0.03 * SIDE
    result = ETCA(ETCAConfig(lambda_time=0.002)).align(executed, chunk, k_time=10)
    assert result.stationary and result.gap is not None and result.gap < 0.01  # ambiguous ...
    assert result.accepted and result.index == 10  # ... so the time index decides
    assert "time index" in result.reason


def test_arm_joints_select_a_subset_of_the_chunk_columns() -> None:
    arm = path(np.arange(50))
    chunk = np.concatenate([np.zeros((50, 1)), arm], axis=1)  # gripper first, arm joints 1..7
    cfg = ETCAConfig(arm_joints=tuple(range(1, 8)))
    executed = noisy(path(np.arange(11)))
    assert ETCA(cfg).align(executed, chunk, 10).index == 10
    assert ETCA(cfg).align(np.concatenate([np.zeros((11, 1)), executed], 1), chunk, 10).index == 10  # full width


def test_candidate_set_and_time_window_restrict_the_search() -> None:
    executed = noisy(path(np.arange(13)))
    result = ETCA(ETCAConfig(candidates=(0, 5, 10, 12, 20, 49))).align(executed, chunk_with_gripper(), 12)
    assert list(result.candidates) == [0, 5, 10, 12, 20]  # 49 leaves no row to execute
    assert result.index == 12
    near = ETCA(ETCAConfig(max_time_offset=2)).align(executed, chunk_with_gripper(), 30)
    assert near.candidates.min() >= 28 and not near.accepted


@pytest.mark.parametrize(
    ("executed", "chunk", "k_time", "match"),
    [
        (np.zeros(7), np.zeros((50, 8)), 0, "2-D"),
        (np.zeros((5, 9)), np.zeros((50, 8)), 0, "set arm_joints"),
        (np.zeros((5, 7)), np.zeros((1, 8)), 0, "at least 2 rows"),
        (np.full((5, 7), np.nan), np.zeros((50, 8)), 0, "NaN"),
        (np.zeros((5, 7)), np.zeros((50, 8)), -1, "k_time"),
        (np.zeros((0, 7)), np.zeros((50, 8)), 0, "at least one state"),
    ],
)
def test_shape_errors_raise_a_clear_error(executed: np.ndarray, chunk: np.ndarray, k_time: int, match: str) -> None:
    with pytest.raises(ETCAInputError, match=match) as info:
        ETCA().align(executed, chunk, k_time)
    assert isinstance(info.value, ValueError) and isinstance(info.value, R2CError)


def test_bad_arm_joints_and_config_values_raise() -> None:
    with pytest.raises(ETCAInputError, match="arm_joints"):
        ETCA(ETCAConfig(arm_joints=(0, 9))).align(np.zeros((3, 2)), np.zeros((10, 8)), 0)
    with pytest.raises(ETCAInputError, match="expected 2"):
        ETCA(ETCAConfig(arm_joints=(0, 1))).align(np.zeros((3, 5)), np.zeros((10, 8)), 0)
    with pytest.raises(ETCAInputError, match="margin"):
        ETCAConfig(margin=-1.0)
    with pytest.raises(ETCAInputError, match="max_path_error"):
        ETCAConfig(max_path_error=0.0)


def test_resample_prefixes_is_linear_and_end_aligned() -> None:
    arm = np.arange(10.0)[:, None] * np.ones((1, 2))
    out = resample_prefixes(arm, np.array([0, 4, 9]), 5)
    assert out.shape == (3, 5, 2)
    np.testing.assert_allclose(out[0, :, 0], 0.0)
    np.testing.assert_allclose(out[1, :, 0], [0, 1, 2, 3, 4])
    np.testing.assert_allclose(out[2, :, 0], [0, 2.25, 4.5, 6.75, 9])
    np.testing.assert_allclose(resample_prefixes(arm, np.array([6]), 1)[0, 0], [6, 6])


def test_blend_spreads_the_offset_and_keeps_the_suffix_velocity() -> None:
    suffix = np.arange(10.0)[:, None] * np.array([[0.01, 0.02]])
    current = np.array([0.3, -0.3])
    out = blend(current, suffix, 5)
    offset = current - suffix[0]
    np.testing.assert_allclose(out[0], suffix[0] + offset * 5 / 6)
    np.testing.assert_allclose(out[5:], suffix[5:])
    steps = np.diff(np.vstack([current, out]), axis=0)
    assert np.abs(steps).max() <= np.abs(offset).max() / 6 + 0.02 + 1e-12
    np.testing.assert_array_equal(blend(current, suffix, 0), suffix)
    with pytest.raises(ETCAInputError):
        blend(np.zeros(3), suffix, 2)


@pytest.mark.parametrize("anchor", [None, np.zeros(3)])
def test_blend_of_an_empty_suffix_is_empty_not_an_index_error(anchor: np.ndarray | None) -> None:
    out = blend(np.ones(3), np.zeros((0, 3)), 5, anchor=anchor)
    assert out.shape == (0, 3)
    with pytest.raises(ETCAInputError, match="suffix"):
        blend(np.ones(3), np.zeros((0, 4)), 5)  # an empty suffix of the wrong width is still refused


def test_blend_columns_leave_the_other_columns_as_planned() -> None:
    suffix = np.concatenate([np.zeros((6, 2)), np.ones((6, 1))], axis=1)  # arm joints 0-1, gripper column 2
    current = np.array([0.3, -0.3, 0.0])  # the gripper was open; the new chunk closes it
    out = blend(current, suffix, 4, columns=(0, 1))
    np.testing.assert_array_equal(out[:, 2], 1.0)  # the gripper switches at once, never a fraction
    np.testing.assert_allclose(out[0, :2], 0.8 * current[:2])
    with pytest.raises(ETCAInputError, match="columns"):
        blend(current, suffix, 4, columns=(0, 3))
