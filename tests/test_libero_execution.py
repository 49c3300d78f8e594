"""`r2c libero execution`: a LeRobot LIBERO policy through the executor under inference latency."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from r2c.errors import R2CError


def test_chunk_rows_carry_the_path_their_deltas_imply() -> None:
    from r2c.libero.lerobot_execution import chunk_with_path

    actions = np.zeros((3, 7))
    actions[:, 0] = [1.0, 0.5, -1.0]  # +x, +x, -x
    actions[:, 6] = [-1.0, 1.0, 1.0]  # the gripper closes from the second row
    rows = chunk_with_path(actions, np.array([0.1, 0.2, 0.3]), pos_scale=0.05)
    assert rows.shape == (4, 10)
    # Row 0: where the arm was at capture, no motion, the first row's gripper command.
    assert np.allclose(rows[0, :3], [0.1, 0.2, 0.3]) and np.allclose(rows[0, 3:9], 0.0) and rows[0, 9] == -1.0
    assert np.allclose(rows[1:, 0], [0.15, 0.175, 0.125])  # 0.1 + 0.05 * running sum of the x deltas
    assert np.allclose(rows[1:, 3:], actions)  # the robot executes the policy's rows unchanged
    with pytest.raises(R2CError, match="relative actions"):
        chunk_with_path(np.zeros((3, 6)), np.zeros(3), 0.05)


@pytest.mark.sim
@pytest.mark.slow
def test_execution_runs_a_libero_policy_under_latency_and_resumes(tmp_path: Path) -> None:
    pytest.importorskip("libero", reason="needs the sim extra")
    from test_libero_env import _tiny_libero_act

    from r2c.libero.lerobot_execution import main

    policy = _tiny_libero_act(tmp_path / "policy", 64)
    out = tmp_path / "exec"
    args = [
        "--policy", str(policy), "--out", str(out), "--task-ids", "0", "--episodes", "1",
        "--methods", "sync", "etca", "--latency-ms", "200", "--size", "64", "--budget", "0.05", "--quiet",
    ]  # fmt: skip
    assert main(args) == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["method"] for r in records] == ["sync", "etca"]
    for r in records:  # an untrained policy never succeeds: each episode runs its budget, 5 % of 280 steps
        assert r["steps"] == 14 and r["success"] is False and r["arrivals"] >= 1
    # 200 ms at 20 Hz: the synchronous robot waits 4 ticks for its first chunk, and again for every next one.
    assert records[0]["idle_s"] >= 0.2
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["overall"]) == {"sync", "etca"} and summary["overall"]["sync"]["n"] == 1
    assert "| sync |" in (out / "table.md").read_text()
    assert main(args) == 0  # resumed: nothing left to run
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 2
    with pytest.raises(R2CError, match="other settings"):
        main([*args[:-3], "--budget", "0.1", "--quiet"])


def test_execution_refuses_bad_input(tmp_path: Path) -> None:
    from r2c.libero.lerobot_execution import main

    with pytest.raises(R2CError, match="not a LeRobot policy folder"):
        main(["--policy", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    with pytest.raises(R2CError, match="unknown --view"):
        main(["--policy", str(tmp_path), "--out", str(tmp_path / "o"), "--view", "blurred"])
    with pytest.raises(R2CError, match="--episodes must be"):
        main(["--policy", str(tmp_path), "--out", str(tmp_path / "o"), "--episodes", "0"])


def test_tracking_gain_is_fitted_from_the_executed_steps() -> None:
    from types import SimpleNamespace

    from r2c.libero.lerobot_execution import DEFAULT_GAIN, GAIN_WINDOW, EnvRobot

    robot = EnvRobot(env=None, chunker=SimpleNamespace(pos_scale=0.05), observation={}, max_steps=10)
    assert robot.gain == DEFAULT_GAIN
    robot._moves = [(np.zeros(3), np.zeros(3))] * 5  # holding still: nothing to fit
    robot._fit_gain()
    assert robot.gain == DEFAULT_GAIN
    commanded = np.array([0.05, 0.0, 0.0])
    robot._moves = [(0.3 * commanded, commanded)] * GAIN_WINDOW  # the arm covers 30 % of each commanded offset
    robot._fit_gain()
    assert robot.gain == pytest.approx(0.3)
