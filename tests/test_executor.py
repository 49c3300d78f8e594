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


class LaggingRobot(PerfectRobot):
    """Reaches half of the way to each command per step: its state trails the command stream."""

    def send(self, command: np.ndarray) -> None:
        self.sent.append(command.copy())
        self.q = self.q + 0.5 * (command[:2] - self.q)


class ConditionedRamp:
    """The ramp policy, accepting the rtc / rollout keywords (records them); a ramp from where it is told."""

    def __init__(self) -> None:
        self.calls: list[dict] = []

    def __call__(self, obs, leftover=None, delay=0, state=None) -> np.ndarray:
        self.calls.append({"delay": delay, "state": state, "leftover": leftover})
        if leftover is not None and delay > 0:  # continue the committed rows (RTC's inpainting)
            plan = ramp_policy({"state": leftover[delay - 1, :2]})
            return np.concatenate([ramp_policy(obs)[:1], leftover[:delay], plan[1:]])[:20]
        return ramp_policy({"state": obs["state"] if state is None else state})


def latencies(*values: float):
    it = iter(values)
    last = values[-1]
    return lambda: next(it, last)


def run_conditioned(method: str, robot, latency, seconds: float = 4.0):
    policy = ConditionedRamp()
    cfg = ExecutorConfig(method=method, fps=FPS, replan_steps=5)
    log = AsyncExecutor(robot, policy, SimClock(), cfg, latency=latency).run(seconds)
    return log, policy, np.asarray(robot.sent)[:, :2]


def test_rtc_finishes_the_committed_prefix_when_the_chunk_comes_early() -> None:
    # Latencies 0.25, 0.45, 0.25 s at 10 Hz: the third request commits d = ceil(0.45 * 10) = 5 rows but its
    # chunk arrives after 3, so the executor must finish 2 more committed old rows before switching.
    log, policy, _ = run_conditioned("rtc", PerfectRobot(), latencies(0.25, 0.45, 0.25))
    assert [c["delay"] for c in policy.calls[:3]] == [0, 3, 5]  # d = ceil(max latency so far * fps)
    third = log.arrivals[2]
    assert third.k_time == 3 and third.index == 5
    capture_tick = third.tick - 3
    assert capture_tick + 5 in log.switches and third.tick not in log.switches  # switched after the prefix
    steps = np.diff(np.asarray(log.commands)[3:, :2], axis=0)
    np.testing.assert_allclose(steps, np.repeat(RATE[None], steps.shape[0], axis=0), atol=1e-12)


def test_rtc_continues_the_committed_prefix_where_skip_restarts_from_the_lagging_state() -> None:
    _, _, rtc = run_conditioned("rtc", LaggingRobot(), lambda: 0.3)
    steps = np.diff(rtc, axis=0)
    np.testing.assert_allclose(steps, np.repeat(RATE[None], steps.shape[0], axis=0), atol=1e-12)
    _, _, skip = run_conditioned("skip", LaggingRobot(), lambda: 0.3)
    assert np.abs(np.diff(skip, axis=0) - RATE).max() > 0.005  # skip plans from the trailing measured state


def test_rollout_plans_from_the_state_the_chunk_reaches_after_the_expected_latency() -> None:
    # 0.3 s then 0.5 s: the third request rolls ceil(mean(0.3, 0.5) * 10) = 4 steps ahead, arrives after 5
    # and skips one row by time; every command still moves by exactly RATE on a lagging robot.
    log, policy, sent = run_conditioned("rollout", LaggingRobot(), latencies(0.3, 0.5, 0.5))
    second, third = policy.calls[1], policy.calls[2]
    # capture at tick 8 (5 commands sent from tick 3): rolled 3 rows ahead, to the command sent at tick 10
    np.testing.assert_allclose(second["state"], sent[10 - 3])
    assert third["state"] is not None and log.arrivals[2].k_time == 5 and log.arrivals[2].index == 1
    steps = np.diff(sent, axis=0)
    np.testing.assert_allclose(steps, np.repeat(RATE[None], steps.shape[0], axis=0), atol=1e-12)


def test_rollout_waits_for_the_rolled_state_when_the_chunk_comes_early() -> None:
    log, _, sent = run_conditioned("rollout", PerfectRobot(), latencies(0.3, 0.5, 0.2))
    third = log.arrivals[2]
    assert third.k_time == 2  # chunk planned 4 steps ahead arrived after 2: two old rows first
    assert third.tick not in log.switches and third.tick + 2 in log.switches
    steps = np.diff(sent, axis=0)
    np.testing.assert_allclose(steps, np.repeat(RATE[None], steps.shape[0], axis=0), atol=1e-12)


@pytest.mark.parametrize("method", ["rtc", "rollout"])
def test_conditioned_methods_refuse_a_policy_without_the_keywords(method: str) -> None:
    with pytest.raises(R2CError, match="does not accept"):
        AsyncExecutor(PerfectRobot(), ramp_policy, SimClock(), ExecutorConfig(method=method))


@pytest.mark.parametrize("method", ["etca", "skip_blend"])
def test_blending_leaves_the_gripper_command_binary(method: str) -> None:
    calls = {"n": 0}

    def toggling_gripper(obs: dict[str, np.ndarray]) -> np.ndarray:
        calls["n"] += 1
        chunk = ramp_policy(obs)
        chunk[:, 2] = calls["n"] % 2  # the new chunk opens or closes the gripper
        return chunk

    # LaggingRobot: each chunk restarts behind the last command, so there is an arm offset to blend.
    robot = LaggingRobot()
    log = AsyncExecutor(robot, toggling_gripper, SimClock(), ExecutorConfig(method=method, fps=FPS, replan_steps=5),
                        latency=lambda: 0.3).run(4.0)  # fmt: skip
    assert len(log.switches) >= 3
    grip = np.asarray(robot.sent)[:, 2]
    assert set(np.unique(grip)) <= {0.0, 1.0}
    arm = np.asarray(robot.sent)[:, :2]
    assert np.abs(np.diff(arm, axis=0)).max() < 0.05  # the arm joints are still blended


def test_unknown_method_is_a_clear_error() -> None:
    with pytest.raises(R2CError, match="unknown execution method"):
        ExecutorConfig(method="teleport")
    assert {"sync", "naive", "skip", "skip_merge", "rtc", "rollout", "etca"} <= set(METHODS)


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


def test_bench_rtc_and_rollout_are_not_skip_at_fixed_latency() -> None:
    cfg = bench.BenchConfig(episodes=1)
    skip, rtc, rollout = (bench.run_episode(m, 0, cfg) for m in ("skip", "rtc", "rollout"))
    assert skip.max_jump > cfg.arm.jump_tolerance  # skip commands the time index outright
    assert rtc.max_jump < cfg.arm.jump_tolerance and rtc != skip  # the chunk continues the committed rows
    assert rollout.max_jump < cfg.arm.jump_tolerance and rollout != skip


def test_via_point_policy_reproduces_the_committed_rows_and_keeps_their_side() -> None:
    from r2c.benchmarks.arm_sim import PolicyConfig, TaskConfig, ViaPointPolicy, make_task

    arm = ArmConfig()
    task = make_task(np.random.default_rng(3), arm, TaskConfig())
    first = ViaPointPolicy(task, PolicyConfig(mode_prob=1.0), np.random.default_rng(0))  # always side -1
    old = first({"state": task.start, "phase": 0})
    guided = ViaPointPolicy(task, PolicyConfig(mode_prob=0.0), np.random.default_rng(0))  # would pick +1
    leftover = old[12:]
    new = guided({"state": old[10, :7], "phase": 0}, leftover=leftover, delay=6)
    assert new.shape == old.shape
    np.testing.assert_array_equal(new[1:7], leftover[:6])
    np.testing.assert_allclose(new[7:20, :7], old[18:31, :7], atol=0.02)  # same side as the leftover
    rolled = guided({"state": task.start, "phase": 0}, state=old[5, :7])
    np.testing.assert_allclose(rolled[0, :7], old[5, :7])


def test_bench_reports_on_a_seed_disjoint_from_the_tuning_seed(capsys: pytest.CaptureFixture) -> None:
    assert bench.BenchConfig().seed == bench.REPORT_SEED != bench.TUNE_SEED
    assert r2c_main(["bench", "etca", "--episodes", "1", "--methods", "sync,etca"]) == 0
    assert f"seed {bench.REPORT_SEED}," in capsys.readouterr().out
    assert r2c_main(["bench", "etca", "--episodes", "1", "--methods", "etca", "--seed", str(bench.TUNE_SEED)]) == 0
    assert "(the tuning seed)" in capsys.readouterr().out


def test_bench_grid_prints_one_row_per_condition_and_keeps_the_contract(tmp_path: Path) -> None:
    base = bench.BenchConfig(episodes=1)
    assert len(bench.grid_configs(base)) == 24
    small = {"latency_ms": (244.0,), "jitter": (0.0, 0.5), "lag_s": (0.1,), "mode_prob": (0.5,)}
    grid = bench.run_grid(base, ("sync", "rtc", "etca"), small)
    assert len(grid["conditions"]) == 2 and {"sync", "etca"} <= set(grid["methods"])
    assert grid["conditions"][1]["setting"]["jitter_sigma"] == 0.5
    table = bench.format_grid(grid).splitlines()
    assert len(table) == 3 + 2 and "244ms jit0.5 0.1s bimodal" in table[-1]
