"""The r2c_libero LeRobot env type, the pick-and-place expert and its LeRobot-layout recorder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lerobot")

ROOT = Path(__file__).resolve().parents[1]


def _lerobot_eval_env() -> dict[str, str]:
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1",
            "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}  # fmt: skip


def test_env_type_is_registered_with_lerobot_and_refuses_unknown_views() -> None:
    from lerobot.envs.configs import EnvConfig

    from r2c.errors import R2CError
    from r2c.lerobot.libero_config import ENV_TYPE, R2CLiberoEnvConfig

    assert EnvConfig.get_choice_class(ENV_TYPE) is R2CLiberoEnvConfig
    cfg = R2CLiberoEnvConfig(task="libero_object", shift=0.5, view="r2c-ref")
    # Everything LeRobot's LIBERO config sets stays as it is.
    assert cfg.fps == 20 and cfg.control_mode == "relative"
    assert cfg.features_map["pixels/agentview_image"] == "observation.images.image"
    assert cfg.gym_kwargs["view"] == "r2c-ref" and cfg.gym_kwargs["shift"] == 0.5
    with pytest.raises(R2CError, match=r"unknown --env\.view"):
        R2CLiberoEnvConfig(task="libero_object", view="blurred")
    with pytest.raises(R2CError, match=r"unknown --env\.pose"):
        R2CLiberoEnvConfig(task="libero_object", pose="guessed")
    with pytest.raises(R2CError, match=r"unknown --env\.camera_family"):
        R2CLiberoEnvConfig(task="libero_object", camera_family="spiral")
    assert R2CLiberoEnvConfig(task="libero_object", camera_family="orbit").gym_kwargs["camera_family"] == "orbit"
    # `--env.pose=true` on lerobot-eval's command line reaches the config as YAML's boolean.
    assert R2CLiberoEnvConfig(task="libero_object", pose=True).pose == "true"  # type: ignore[arg-type]
    assert R2CLiberoEnvConfig(task="libero_object", pose="True").pose == "true"
    with pytest.raises(R2CError, match=r"unknown --env\.pose"):
        R2CLiberoEnvConfig(task="libero_object", pose=False)  # type: ignore[arg-type]


def test_plugin_distribution_registers_the_env_type_in_a_fresh_process() -> None:
    """LeRobot's scripts import installed `lerobot_env_*` distributions; after that the type is known."""
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.envs.configs import EnvConfig\n"
        "register_third_party_plugins()\n"
        "print(EnvConfig.get_choice_class('r2c_libero').__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_lerobot_eval_env())
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("R2CLiberoEnvConfig")


@pytest.mark.sim
@pytest.mark.slow
def test_moved_camera_views_share_the_episode_and_keep_the_wrist_camera() -> None:
    from lerobot.envs.libero import _get_suite

    from r2c.lerobot.libero_env import ShiftedLiberoEnv

    suite = _get_suite("libero_object")
    size = {"observation_height": 64, "observation_width": 64, "obs_type": "pixels_agent_pos"}
    seen: dict[str, dict] = {}
    for view, shift, family in (("nominal", 0.0, "shift"), ("raw", 0.3, "shift"), ("rerender", 0.3, "shift"),
                                ("orbit", 0.0, "orbit")):
        env = ShiftedLiberoEnv(suite, 0, "libero_object", shift=shift, view="raw" if family == "orbit" else view,
                               camera_family=family, **size)
        try:
            obs, info = env.reset(seed=0)
            seen[view] = {"image": obs["pixels"]["image"].copy(), "wrist": obs["pixels"]["image2"].copy(),
                          "T": env.T_dst_src.copy(), "moved": info["camera_moved_m"], "state": info["init_state"]}
            obs, _, _, _, info = env.step(np.zeros(7, dtype=np.float32))
            assert obs["pixels"]["image"].shape == (64, 64, 3) and obs["pixels"]["image"].dtype == np.uint8
            if view == "rerender":  # the episode log says which pose the view used (the true one: no error)
                outcome = env.outcome()
                assert outcome is not None and outcome["pose_ok"] and outcome["pose_frame"] == 0
                assert outcome["rotation_error_deg"] is None and outcome["translation_error_m"] is None
        finally:
            env.close()
    assert seen["nominal"]["moved"] == 0.0
    assert seen["raw"]["moved"] == pytest.approx(0.3, abs=1e-3)
    # A LIBERO-Plus orbit turns the camera about the table's vertical axis: it moves without a --env.shift.
    assert seen["orbit"]["moved"] > 0.02 and not np.allclose(seen["orbit"]["T"], np.eye(4))
    # The same episode (initial state, camera placement) whatever the view.
    assert seen["raw"]["state"] == seen["rerender"]["state"] == 0
    np.testing.assert_allclose(seen["raw"]["T"], seen["rerender"]["T"])
    # The wrist camera is never moved or restored (LIBERO's rebuild at reset jitters a few pixels of the scene).
    wrist_change = np.abs(seen["raw"]["wrist"].astype(np.float64) - seen["nominal"]["wrist"]).mean()
    assert wrist_change < 2.0
    # The moved camera sees another image; the re-render has black holes and is closer to the nominal view.
    nominal = seen["nominal"]["image"].astype(np.float64)
    raw_err = np.abs(seen["raw"]["image"] - nominal).mean()
    rerender = seen["rerender"]["image"]
    holes = np.all(rerender == 0, axis=-1)
    assert raw_err > 10
    assert 0.0 < holes.mean() < 0.6
    assert np.abs(rerender.astype(np.float64) - nominal)[~holes].mean() < 0.5 * raw_err


@pytest.mark.sim
@pytest.mark.slow
def test_pick_place_expert_succeeds_by_liberos_predicate() -> None:
    from r2c.libero.env import LiberoScene, resolve_task
    from r2c.libero.pick_place import run_expert

    with LiberoScene(resolve_task("libero_object", 3), 64, 64) as scene:
        scene.reset(25, seed=25, settle_steps=10)
        assert not scene.env.check_success()
        result = run_expert(scene.env, np.random.default_rng(25))
    assert result["success"], result
    assert 60 < result["steps"] < 280


def _tiny_libero_act(path: Path, size: int) -> Path:
    """A small ACT in LeRobot's LIBERO layout (two cameras, 8-dim state), saved as lerobot-train saves one."""
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    images = ("observation.images.image", "observation.images.image2")
    cfg = ACTConfig(
        pretrained_backbone_weights=None, use_vae=False, dim_model=32, n_heads=2, dim_feedforward=64,
        n_encoder_layers=1, n_decoder_layers=1, chunk_size=4, n_action_steps=2, device="cpu",
        input_features={
            **{k: PolicyFeature(FeatureType.VISUAL, (3, size, size)) for k in images},
            "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )  # fmt: skip
    stats = {
        **{k: {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)} for k in images},
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.1)},
    }
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    policy.save_pretrained(path)
    pre.save_pretrained(path)
    post.save_pretrained(path)
    return path


@pytest.mark.sim
@pytest.mark.slow
def test_lerobot_eval_runs_a_libero_policy_under_a_moved_camera_with_r2c(tmp_path: Path) -> None:
    policy = _tiny_libero_act(tmp_path / "policy", 64)
    out = tmp_path / "eval"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-eval")), f"--policy.path={policy}", "--policy.device=cpu",
        "--env.type=r2c_libero", "--env.task=libero_object", "--env.task_ids=[0]", "--env.shift=0.3",
        "--env.view=r2c-ref", "--env.pose=true", "--env.observation_height=64", "--env.observation_width=64",
        "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}",
    ]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, env=_lerobot_eval_env(), cwd=ROOT, timeout=900)
    assert run.returncode == 0, (run.stdout[-2000:], run.stderr[-4000:])
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0


@pytest.mark.sim
@pytest.mark.slow
def test_pick_place_recording_holds_lerobots_libero_features(tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "demos"
    run = subprocess.run(
        [str(Path(sys.executable).with_name("r2c")), "libero", "pick-place", "--out", str(out), "--tasks", "3",
         "--init-states", "25", "--size", "64", "64", "--quiet"],
        capture_output=True, text=True, env=_lerobot_eval_env(), cwd=ROOT, timeout=900,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    provenance = json.loads((out / "meta" / "r2c_recording.json").read_text())
    assert provenance["expert_success"] == {"3": 1.0}
    ds = LeRobotDataset("local/demos", root=out, video_backend="pyav")
    assert ds.num_episodes == 1
    item = ds[0]
    assert tuple(item["observation.images.image"].shape) == (3, 64, 64)
    assert tuple(item["observation.images.image2"].shape) == (3, 64, 64)
    assert tuple(item["observation.state"].shape) == (8,) and tuple(item["action"].shape) == (7,)
    assert float(item["action"].abs().max()) <= 1.0
    assert item["task"] == "pick up the bbq sauce and place it in the basket"
    # LeRobot's layout is the render rotated 180 degrees; r2c's upright copy is its horizontal mirror.
    image = item["observation.images.image"].numpy()
    upright = item["observation.images.agentview"].numpy()
    assert np.abs(image[:, :, ::-1] - upright).mean() < 0.03 < np.abs(image - upright).mean()
    depth = item["observation.depth.agentview"].numpy()
    assert depth.shape == (1, 64, 64) and np.nanmedian(depth) > 100  # millimetres, as LeRobot returns depth
    # The last frame's state has the gripper closed around the object above the basket (a real transport).
    last = ds[len(ds) - 1]
    assert float(last["observation.state"][2]) > 0.1


def test_pick_place_refuses_bad_input(tmp_path: Path) -> None:
    from r2c.errors import R2CError
    from r2c.libero.pick_place_demos import _validate, build_parser

    parse = build_parser().parse_args
    with pytest.raises(R2CError, match="out of range"):
        _validate(parse(["--out", str(tmp_path / "a"), "--init-states", "45-55"]))
    with pytest.raises(R2CError, match="held out"):
        _validate(parse(["--out", str(tmp_path / "a"), "--suite", "libero_90"]))
    (tmp_path / "b").mkdir()
    with pytest.raises(R2CError, match="already exists"):
        _validate(parse(["--out", str(tmp_path / "b")]))


@pytest.mark.sim
@pytest.mark.slow
def test_first_state_moves_every_episode_to_a_later_initial_state() -> None:
    from lerobot.envs.libero import _get_suite

    from r2c.lerobot.libero_env import ShiftedLiberoEnv

    suite = _get_suite("libero_object")
    env = ShiftedLiberoEnv(suite, 0, "libero_object", first_state=10, observation_height=64, observation_width=64,
                           obs_type="pixels_agent_pos")  # fmt: skip
    try:
        states = [env.reset(seed=0)[1]["init_state"] for _ in range(2)]
    finally:
        env.close()
    assert states == [10, 11]  # LeRobot's own stride (one sub-env) after the offset


@pytest.mark.sim
@pytest.mark.slow
def test_a_larger_camera_is_re_rendered_at_its_size_and_resized_for_the_policy() -> None:
    from lerobot.envs.libero import _get_suite

    from r2c.errors import R2CError
    from r2c.lerobot.libero_env import ShiftedLiberoEnv

    suite = _get_suite("libero_object")
    size = {"observation_height": 64, "observation_width": 64, "obs_type": "pixels_agent_pos"}
    with pytest.raises(R2CError, match="camera_height must be a whole number of pixels"):
        ShiftedLiberoEnv(suite, 0, "libero_object", view="rerender", camera_height=4, **size)
    images = {}
    for camera in (None, 128):
        env = ShiftedLiberoEnv(suite, 0, "libero_object", shift=0.3, view="rerender", camera_height=camera,
                               camera_width=camera, **size)  # fmt: skip
        try:
            obs, _ = env.reset(seed=0)
            images[camera] = obs["pixels"]["image"].copy()
            assert images[camera].shape == (64, 64, 3) and images[camera].dtype == np.uint8
            # The view transform saw the camera's own resolution, with intrinsics of that size.
            rgbd = env.last_rgbd
            assert rgbd.rgb.shape == (camera or 64, camera or 64, 3) and rgbd.depth.shape == rgbd.rgb.shape[:2]
            assert rgbd.K[0, 2] == pytest.approx(((camera or 64) - 1) / 2)
        finally:
            env.close()
    nominal_env = ShiftedLiberoEnv(suite, 0, "libero_object", **size)
    try:
        nominal = nominal_env.reset(seed=0)[0]["pixels"]["image"].astype(np.float64)
    finally:
        nominal_env.close()
    # Re-rendered at 128x128 and averaged down, the holes narrower than a policy pixel are filled in part: fewer
    # pure-black pixels, and the view as close to the nominal one where both re-renders saw the scene.
    black = {c: np.all(img == 0, axis=-1) for c, img in images.items()}
    assert black[128].mean() < black[None].mean()
    seen = ~black[None] & ~black[128]
    err = {c: np.abs(img.astype(np.float64) - nominal)[seen].mean() for c, img in images.items()}
    assert err[128] < 1.5 * err[None] + 1.0


@pytest.mark.sim
@pytest.mark.slow
def test_references_show_the_episodes_own_fixtures_and_leave_its_physics_alone() -> None:
    from lerobot.envs.libero import _get_suite

    from r2c.lerobot.libero_env import ShiftedLiberoEnv

    suite = _get_suite("libero_goal")  # has jointless fixtures (cabinet, stove, rack) that LIBERO jitters
    size = {"observation_height": 64, "observation_width": 64, "obs_type": "pixels_agent_pos"}
    depths, states = [], []
    for view, pose in (("rerender", "estimated"), ("rerender", "estimated"), ("raw", "true")):
        env = ShiftedLiberoEnv(suite, 0, "libero_goal", shift=0.1, view=view, pose=pose, **size)
        try:
            runs = []
            for seed in (0, 1):
                env.reset(seed=seed)
                for _ in range(3):
                    env.step(np.zeros(7, dtype=np.float32))
                runs.append((env._reference_depths(), env._env.sim.data.qpos.copy()))
        finally:
            env.close()
        depths.append([r[0] for r in runs])
        states.append([r[1] for r in runs])
    assert depths[2] == [None, None]  # the raw view needs no references
    # The same episode gives the same references in a fresh env (they follow its build, not an unseeded one) ...
    for a, b in zip(depths[0][0], depths[1][0], strict=True):
        np.testing.assert_array_equal(a, b)
    # ... and another seed's rebuild moves the fixtures, and the references with them.
    moved = np.mean(np.abs(depths[0][0][0] - depths[0][1][0]) > 0.003)
    assert moved > 0.01
    # Rendering them never steps the episode's simulator: the robot moves exactly as without references.
    for with_refs, without in zip(states[0], states[2], strict=True):
        np.testing.assert_array_equal(with_refs, without)
