"""Closed-loop evaluation (issue 13): expert, policy export, view conditions, statistics, resume, the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from r2c.errors import R2CError
from r2c.libero.rollout import RolloutConfig, _done, markdown_table, summarise, wilson_interval
from r2c.libero.views import parse_condition

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_POLICY = ROOT / "export" / "policy-libero"


def _config(**kw: object) -> RolloutConfig:
    base = dict(
        policy="p", suite="libero_object", task=0, init_states=(40, 41), episodes=2, displacements=(0.0, 0.3),
        conditions=("raw", "r2c-ref-est"), max_frames=5, fps=10, control_freq=20, seed=0, models={}, references="r",
    )  # fmt: skip
    base.update(kw)
    return RolloutConfig(**base)  # type: ignore[arg-type]


def test_wilson_interval_brackets_the_rate_and_narrows_with_more_episodes() -> None:
    lo, hi = wilson_interval(8, 10)
    assert lo < 0.8 < hi
    lo2, hi2 = wilson_interval(80, 100)
    assert hi2 - lo2 < hi - lo
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_condition_names() -> None:
    assert parse_condition("r2c-ref-est") == ("r2c-ref", True)
    assert parse_condition("telea") == ("telea", False)
    for bad in ("raw-est", "inpaint", "r2c-est-est"):
        with pytest.raises(R2CError, match="unknown rollout condition"):
            parse_condition(bad)


def test_summary_follows_the_json_contract() -> None:
    config = _config()
    rows = []
    for d in (0.0, 0.3):
        for k in range(2):
            rows.append({"condition": "raw", "displacement": d, "episode": k, "success": d == 0.0 or k == 0})
            rows.append({
                "condition": "r2c-ref-est", "displacement": d, "episode": k, "success": True,
                "pose_frame": 0 if k == 0 else None, "rotation_error_deg": 0.2 if k == 0 else None,
                "translation_error_m": 0.003 if k == 0 else None,
            })  # fmt: skip
    summary = summarise(rows, config)
    assert summary["episodes"] == 2
    assert summary["success"]["raw"] == {"0.0": 1.0, "0.3": 0.5}
    assert summary["success"]["r2c-ref-est"]["0.3"] == 1.0
    assert summary["pose"]["r2c-ref-est"]["0.3"]["accepted"] == 0.5
    lo, hi = summary["interval95"]["raw"]["0.3"]
    assert lo < 0.5 < hi
    table = markdown_table(summary, config)
    assert "| raw | 100 % [" in table and "50 % [" in table
    json.dumps(summary)  # plain JSON values only


def test_resume_keeps_matching_rows_and_drops_a_torn_line(tmp_path: Path) -> None:
    log = tmp_path / "episodes.jsonl"
    good = {"condition": "raw", "displacement": 0.0, "episode": 0, "success": True, "config": "abc"}
    other = {**good, "config": "zzz"}
    log.write_text(json.dumps(good) + "\n" + json.dumps(other) + "\n" + '{"condition": "raw", "disp')
    assert _done(log, "abc") == [good]
    assert _config().key() != _config(seed=1).key()


def test_rollout_refuses_bad_input(tmp_path: Path) -> None:
    from r2c.libero.rollout import main

    with pytest.raises(R2CError, match="policy folder"):
        main(["--policy", str(tmp_path / "none")])
    (tmp_path / "p").mkdir()
    with pytest.raises(R2CError, match="unknown rollout condition"):
        main(["--policy", str(tmp_path / "p"), "--conditions", "raw", "magic"])
    with pytest.raises(R2CError, match="R2C model"):
        main(["--policy", str(tmp_path / "p"), "--conditions", "r2c", "--model", str(tmp_path / "x.onnx")])


def test_policy_loader_refuses_a_folder_that_is_not_a_policy(tmp_path: Path) -> None:
    from r2c.libero.policy import LeRobotPolicy

    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(R2CError, match=r"model\.safetensors is missing"):
        LeRobotPolicy(tmp_path)


def _tiny_act(path: Path) -> Path:
    """A small ACT policy saved the way lerobot-train saves one (config, weights, processors with stats)."""
    torch = pytest.importorskip("torch")
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    cfg = ACTConfig(
        pretrained_backbone_weights=None, use_vae=False, dim_model=32, n_heads=2, dim_feedforward=64,
        n_encoder_layers=1, n_decoder_layers=1, chunk_size=4, n_action_steps=2, device="cpu",
        input_features={
            "observation.images.agentview": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
            "observation.state": PolicyFeature(FeatureType.STATE, (9,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )  # fmt: skip
    stats = {
        "observation.images.agentview": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": {"mean": torch.zeros(9), "std": torch.ones(9)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.1)},
    }
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    out = path / "pretrained_model"
    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def test_exported_policy_is_half_precision_and_acts_like_the_original(tmp_path: Path) -> None:
    from safetensors import safe_open

    from r2c.export.policy_export import export_policy
    from r2c.libero.policy import LeRobotPolicy

    src = _tiny_act(tmp_path / "run")
    dst = export_policy(tmp_path / "run", tmp_path / "shipped")
    with safe_open(str(dst / "model.safetensors"), "pt") as f:
        dtypes = {str(f.get_tensor(k).dtype) for k in f.keys()}  # noqa: SIM118 (safe_open is not a dict)
    assert dtypes == {"torch.float16"}
    from r2c.atomic import default_mode

    assert (dst / "model.safetensors").stat().st_mode & 0o777 == default_mode()
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    state = rng.normal(size=9).astype(np.float32)
    full, half = LeRobotPolicy(src), LeRobotPolicy(dst)
    a, b = full.chunk(image, state), half.chunk(image, state)
    assert a.shape == (4, 7)
    np.testing.assert_allclose(a, b, atol=2e-2 * (np.abs(a).max() + 1e-3))
    assert np.abs(a - full.chunk(255 - image, state)).max() > 0  # the image matters
    with pytest.raises(R2CError, match="uint8"):
        half.act(image[:16], state)


@pytest.mark.sim
def test_expert_touches_the_object() -> None:
    pytest.importorskip("libero", reason="needs the sim extra")
    from r2c.libero.env import LiberoScene, resolve_task
    from r2c.libero.expert import expert_success_rate

    with LiberoScene(resolve_task("libero_object", 0), 64, 64) as scene:
        report = expert_success_rate(scene, [0, 1], seed=3)
    assert report["success"] == 1.0


@pytest.mark.sim
@pytest.mark.skipif(not SHIPPED_POLICY.is_dir(), reason="export/policy-libero is not shipped yet")
def test_rollout_command_writes_the_contract(tmp_path: Path) -> None:
    pytest.importorskip("libero", reason="needs the sim extra")
    from r2c.libero.rollout import main

    out = tmp_path / "ro"
    args = [
        "--episodes", "1", "--displacements", "0.0", "0.2", "--conditions", "raw", "r2c-ref", "telea-est",
        "--max-frames", "3", "--videos", "1", "--out", str(out), "--json", str(tmp_path / "s.json"), "--quiet",
    ]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["episodes"] == 1
    assert set(summary["success"]) == {"raw", "r2c-ref", "telea-est"}
    assert set(summary["success"]["raw"]) == {"0.0", "0.2"}
    assert (out / "success.png").is_file() and (out / "table.md").is_file()
    assert len(list((out / "videos").glob("*.mp4"))) == 6
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 6
    assert main(args) == 0  # resumed: nothing to run again
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 6


@pytest.mark.sim
def test_demos_command_refuses_bad_input(tmp_path: Path) -> None:
    pytest.importorskip("libero", reason="needs the sim extra")
    from r2c.libero.demos import main, plan_demos

    with pytest.raises(R2CError, match="held out"):
        main(["--out", str(tmp_path / "d"), "--suite", "libero_90"])
    with pytest.raises(R2CError, match="at least 1"):
        main(["--out", str(tmp_path / "d"), "--repeats", "0"])
    with pytest.raises(R2CError, match="out of range"):
        main(["--out", str(tmp_path / "d"), "--init-states", "48-52"])
    plans = plan_demos("libero_object", 0, [3, 4], 2, seed=0)
    assert [p.init_state for p in plans] == [3, 3, 4, 4]
    assert len({p.motion_seed for p in plans}) == 4  # every placement differs
    assert plans == plan_demos("libero_object", 0, [3, 4], 2, seed=0)  # and is fixed by the seed


@pytest.mark.sim
@pytest.mark.skipif(not SHIPPED_POLICY.is_dir(), reason="export/policy-libero is not shipped yet")
def test_rollout_through_the_executor_reports_each_method(tmp_path: Path) -> None:
    pytest.importorskip("libero", reason="needs the sim extra")
    from r2c.libero.rollout import main

    out = tmp_path / "lat"
    args = [
        "--episodes", "1", "--displacements", "0.0", "--conditions", "raw", "--execution", "sync", "etca",
        "--latency-ms", "300", "--max-frames", "6", "--videos", "1", "--out", str(out), "--quiet",
    ]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "rollout.json").read_text())
    cell = summary["execution"]["raw"]["0.0"]
    assert set(cell) == {"sync@300ms", "etca@300ms"}
    # 300 ms at 10 Hz: a synchronous robot stands still for 3 ticks before its first chunk arrives.
    assert cell["sync@300ms"]["idle_s"] >= 0.3 - 1e-9
    assert summary["success"] == {}
    # Executed episodes are filmed too, one file per execution method (none overwrites another).
    videos = sorted(p.name for p in (out / "videos").glob("*.mp4"))
    assert videos == ["raw_0.0m_etca300ms_ep0.mp4", "raw_0.0m_sync300ms_ep0.mp4"]


def test_displacement_keys_keep_one_decimal_and_never_merge() -> None:
    from r2c.libero.rollout_report import displacement_key

    assert [displacement_key(d) for d in (0.0, 0.1, 0.5, 0.9)] == ["0.0", "0.1", "0.5", "0.9"]
    assert displacement_key(0.05) == "0.05" and displacement_key(0.15) == "0.15"
    keys = [displacement_key(d) for d in (0.0, 0.05, 0.1, 0.15, 0.2)]
    assert len(set(keys)) == len(keys)


def test_paired_completion_compares_the_same_episodes() -> None:
    from r2c.libero.rollout_report import paired_completion

    # sync fails the slow episode 2; ETCA completes it. Own-success means would favour sync (4.0 vs 5.0 s);
    # on the episodes both completed ETCA is faster.
    sync = [{"episode": 0, "success": True, "completion_s": 4.0}, {"episode": 1, "success": True, "completion_s": 4.0},
            {"episode": 2, "success": False, "completion_s": None}]  # fmt: skip
    etca = [{"episode": 0, "success": True, "completion_s": 3.0}, {"episode": 1, "success": True, "completion_s": 3.0},
            {"episode": 2, "success": True, "completion_s": 9.0}]  # fmt: skip
    means, n = paired_completion({"sync": sync, "etca": etca})
    assert n == 2 and means == {"sync": 4.0, "etca": 3.0}
    means, n = paired_completion({"sync": sync[2:], "etca": etca[2:]})
    assert n == 0 and means == {}


@pytest.mark.sim
def test_demos_record_touches_and_names_the_absolute_targets(tmp_path: Path) -> None:
    pytest.importorskip("libero", reason="needs the sim extra")
    from r2c.libero.demos import main

    out = tmp_path / "demos"
    assert main(["--out", str(out), "--init-states", "0", "--frames", "30", "--size", "64", "64", "--quiet"]) == 0
    meta = json.loads((out / "meta" / "r2c_recording.json").read_text())
    assert meta["tool"] == "r2c libero demos"
    assert "absolute end-effector target" in meta["conventions"]["action"]
    episode = meta["episodes"][0]
    assert episode["touched_frame"] is not None and episode["frames"] == episode["touched_frame"] + 4
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["action"]["names"] == ["x", "y", "z", "rx", "ry", "rz", "gripper"]
    assert "observation.depth.agentview" in info["features"]
