"""The asynchronous executor (simulated and wall clock), the simulated arm, and `r2c bench etca`."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from r2c.benchmarks import etca as bench
from r2c.benchmarks.arm_sim import ArmConfig, SimArm
from r2c.cli import main as r2c_main
from r2c.errors import R2CError
from r2c.runtime import AsyncExecutor, ExecutorConfig, SimClock, WallClock
from r2c.runtime.executor import METHODS

FPS = 10.0
RATE = np.array([0.01, -0.02])  # rad per step


class PerfectRobot:
    """Tracks every command exactly by the next step; 2 joints, no noise."""

    def __init__(self) -> None:
        self.q = np.zeros(2)
        self.sent: list[np.ndarray] = []

    def observe(self) -> dict[str, np.ndarray]:
        return {"state": self.q.copy()}

    def read_joints(self) -> np.ndarray:
        return self.q.copy()

    def send(self, command: np.ndarray) -> None:
        self.sent.append(command.copy())
        self.q = command[:2].copy()


def ramp_policy(obs: dict[str, np.ndarray]) -> np.ndarray:
    """20-row chunk: row i = observed state + i * RATE, plus a gripper column."""
    rows = obs["state"][None, :] + np.arange(20)[:, None] * RATE[None, :]
    return np.concatenate([rows, np.ones((20, 1))], axis=1)


def run(method: str, seconds: float = 3.0, policy=ramp_policy, latency_s: float = 0.3):
    robot = PerfectRobot()
    cfg = ExecutorConfig(method=method, fps=FPS, replan_steps=5)
    log = AsyncExecutor(robot, policy, SimClock(), cfg, latency=lambda: latency_s).run(seconds)
    return log, robot


def test_sync_idles_for_every_inference() -> None:
    log, _ = run("sync")
    # capture at 0, 8, 16, 24; each waits 3 steps (0.3 s), then runs 5 steps: 12 idle steps of 30.
    assert log.steps == 30
    assert np.flatnonzero(log.idle).tolist() == [0, 1, 2, 8, 9, 10, 16, 17, 18, 24, 25, 26]
    assert log.idle_s == pytest.approx(1.2)
    assert [a.tick for a in log.arrivals] == [3, 11, 19, 27]
    assert all(a.k_time == 0 for a in log.arrivals)


@pytest.mark.parametrize("method", ["skip", "etca", "skip_blend", "skip_merge"])
def test_async_idles_only_for_the_first_inference(method: str) -> None:
    log, robot = run(method)
    assert np.flatnonzero(log.idle).tolist() == [0, 1, 2]
    assert log.idle_s == pytest.approx(0.3)
    later = log.arrivals[1:]
    assert later and all(a.k_time == 3 and a.recorded == 4 for a in later)  # 3 steps ran during inference
    assert all(a.accepted and a.index == 3 for a in later)  # consistent chunks: state and time agree
    # The ramp continues without a hitch: every step moves by RATE once motion has started.
    steps = np.diff(np.asarray(robot.sent)[:, :2], axis=0)
    np.testing.assert_allclose(steps, np.repeat(RATE[None], steps.shape[0], axis=0), atol=1e-12)


def test_naive_async_restarts_each_chunk_from_its_start() -> None:
    log, robot = run("naive")
    assert log.idle_s == pytest.approx(0.3)
    back = np.diff(np.asarray(robot.sent)[:, 0])
    assert (back < 0).sum() == len(log.switches)  # each switch steps back along the ramp


def test_etca_rejection_keeps_the_current_rows_and_reinfers() -> None:
    calls = {"n": 0}

    def flip_after_first(obs: dict[str, np.ndarray]) -> np.ndarray:
        calls["n"] += 1
        chunk = ramp_policy(obs)
        if calls["n"] > 1:
            chunk[:, :2] = obs["state"][None] - (chunk[:, :2] - obs["state"][None])  # runs the other way
        return chunk

    log, robot = run("etca", seconds=2.0, policy=flip_after_first)  # the first chunk's rows last to the end
    assert log.rejections == len(log.arrivals) - 1 >= 2
    assert all(not a.accepted for a in log.arrivals[1:])
    assert log.switches == []  # only the first chunk ever ran
    sent = np.asarray(robot.sent)[:, 0]
    assert np.all(np.diff(sent) > 0)  # never stepped back
    assert log.idle_s == pytest.approx(0.3)  # rejecting costs no idle while rows remain


def test_rtc_finishes_the_committed_prefix_before_switching() -> None:
    log, _ = run("rtc", seconds=4.0, latency_s=0.25)  # arrives after 3 steps; d = ceil(0.25 * 10) = 3
    first, second = log.arrivals[0], log.arrivals[1]
    assert first.index == 0 or first.k_time == 0
    assert second.k_time == 3 and second.index == 3


def test_unknown_method_is_a_clear_error() -> None:
    with pytest.raises(R2CError, match="unknown execution method"):
        ExecutorConfig(method="teleport")
    assert {"sync", "naive", "skip", "skip_merge", "rtc", "etca"} <= set(METHODS)


def test_wall_clock_runs_inference_in_a_worker_thread() -> None:
    seen: list[str] = []

    def slow_policy(obs: dict[str, np.ndarray]) -> np.ndarray:
        import threading

        seen.append(threading.current_thread().name)
        time.sleep(0.01)
        return ramp_policy(obs)

    robot = PerfectRobot()
    log = AsyncExecutor(robot, slow_policy, WallClock(), ExecutorConfig(method="etca", fps=50.0)).run(0.4)
    assert log.steps == 20
    assert seen and all(name.startswith("r2c-inference") for name in seen)


def test_sim_arm_lags_respects_limits_and_adds_noise() -> None:
    cfg = ArmConfig()
    arm = SimArm(cfg, np.zeros(7) - 0.5, np.random.default_rng(0))
    target = arm.q + 0.3
    arm.send(target)
    arm.advance(0.0, 1.0 / 30)
    assert np.all(arm.q < target - 0.2)  # one control step covers only a fraction of the step
    arm.advance(1.0 / 30, 1.5)
    np.testing.assert_allclose(arm.q, target, atol=2e-3)
    arm.send(np.full(7, 10.0))
    arm.advance(1.5, 5.0)
    np.testing.assert_allclose(arm.q, cfg.upper, atol=1e-9)
    noise = np.std([arm.measure() - arm.q for _ in range(400)])
    assert 0.5 * cfg.noise_std < noise < 2 * cfg.noise_std


def test_bench_episodes_are_deterministic() -> None:
    cfg = bench.BenchConfig(episodes=1, latency_ms=244.0, jitter=0.4)
    assert bench.run_episode("etca", 0, cfg) == bench.run_episode("etca", 0, cfg)


def test_bench_command_writes_the_contract_json_and_a_plot(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out, png = tmp_path / "etca.json", tmp_path / "etca.png"
    argv = ["bench", "etca", "--episodes", "2", "--methods", "sync,skip,etca", "--json", str(out), "--plot", str(png)]
    assert r2c_main(argv) == 0
    report = json.loads(out.read_text())
    assert set(report["methods"]) == {"sync", "skip", "etca"}
    for entry in report["methods"].values():
        for key in ("completion_s", "idle_s", "max_jump", "backtracks", "rejections"):
            assert isinstance(entry[key], int | float)
    assert report["methods"]["etca"]["idle_s"] < report["methods"]["sync"]["idle_s"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "etca" in capsys.readouterr().out


def test_bench_bad_input_exits_with_one_line(capsys: pytest.CaptureFixture) -> None:
    assert r2c_main(["bench", "etca", "--episodes", "0"]) == 2
    assert r2c_main(["bench", "etca", "--methods", "sync,warp"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("r2c: error:") for line in err)


def test_etca_and_the_executor_import_without_torch() -> None:
    import subprocess
    import sys

    code = "import sys, r2c.runtime.executor, r2c.runtime.etca; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
