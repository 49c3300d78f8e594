"""The ``r2c_restore`` LeRobot processor step, in real LeRobot pipelines on real frames of the example dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("lerobot.processor")

import r2c.lerobot  # registers r2c_restore
from r2c.errors import R2CError
from r2c.lerobot import R2CRestoreStep
from r2c.lerobot.async_server import raw_observation_to_observation
from r2c.runtime import scale_intrinsics

MODEL = Path(__file__).resolve().parents[1] / "export" / "r2c-fast-libero.onnx"
IMAGE = "observation.images.agentview"
DEPTH = "observation.depth.agentview"


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(((a.double() - b.double()) ** 2).mean())
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def same(a: object, b: object) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
    return a == b


@pytest.fixture(scope="module")
def dataset(example_dataset: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(
        "local/libero-mini", root=example_dataset, video_backend="pyav", depth_output_unit="m"
    )


@pytest.fixture(scope="module")
def batch(dataset) -> dict:
    """Three real frames of three episodes, collated the way a LeRobot DataLoader does ((B, C, H, W) images)."""
    return torch.utils.data.default_collate([dataset[i] for i in (0, 35, 70)])


@pytest.fixture(scope="module")
def K(batch) -> np.ndarray:
    return batch["observation.camera.agentview.intrinsics"][0].reshape(3, 3).double().numpy()


def calibration(K: np.ndarray, shift_x: float = 0.0, dst_size: tuple[int, int] = (128, 128)) -> dict:
    T = np.eye(4)
    T[0, 3] = shift_x
    return {"K_src": K.tolist(), "K_dst": K.tolist(), "T_dst_src": T.tolist(), "dst_size": list(dst_size)}


def make_step(K: np.ndarray, shift_x: float = 0.0, **kw) -> R2CRestoreStep:
    return R2CRestoreStep(model=str(MODEL), camera="agentview", calibration=calibration(K, shift_x), threads=1, **kw)


def test_import_registers_r2c_restore():
    from lerobot.processor import ProcessorStepRegistry

    assert r2c.lerobot.REGISTRY_NAME == "r2c_restore"
    assert ProcessorStepRegistry.get("r2c_restore") is R2CRestoreStep


def test_identity_calibration_keeps_the_view(batch, K):
    from lerobot.processor import PolicyProcessorPipeline

    out = PolicyProcessorPipeline(steps=[make_step(K)], name="r2c")(dict(batch))
    before, after = batch[IMAGE], out[IMAGE]
    assert after.shape == before.shape and after.dtype == before.dtype and after.device == before.device
    # The model keeps an unshifted view intact at its training size (> 40 dB); the re-render is exact here.
    assert min(psnr(before[i], after[i]) for i in range(len(before))) > 40.0


def test_shifted_calibration_restores_only_the_image_key(batch, K):
    from lerobot.processor import PolicyProcessorPipeline

    raw = PolicyProcessorPipeline(steps=[], name="plain")(dict(batch))
    out = PolicyProcessorPipeline(steps=[make_step(K, shift_x=0.1)], name="r2c")(dict(batch))
    assert out[IMAGE].shape == batch[IMAGE].shape
    assert max(psnr(batch[IMAGE][i], out[IMAGE][i]) for i in range(3)) < 30.0  # a 10 cm shift is another view
    assert set(out) == set(raw)
    assert [k for k in raw if not same(raw[k], out[k])] == [IMAGE]
    assert torch.equal(out[DEPTH], batch[DEPTH])  # depth (and every other key) as it came


def test_save_pretrained_round_trip(batch, K, tmp_path: Path):
    from lerobot.processor import PolicyProcessorPipeline

    pipe = PolicyProcessorPipeline(steps=[make_step(K, shift_x=0.1)], name="r2c_pre")
    pipe.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "r2c_pre.json").read_text())
    entry = saved["steps"][0]
    assert entry["registry_name"] == "r2c_restore"
    assert entry["config"]["calibration"]["T_dst_src"][0][3] == pytest.approx(0.1)
    assert entry["config"]["pose"] == "calibration"
    loaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="r2c_pre.json")
    assert loaded.steps[0] == pipe.steps[0]
    assert torch.equal(loaded(dict(batch))[IMAGE], pipe(dict(batch))[IMAGE])


def test_calibration_file_and_override_on_load(batch, K, tmp_path: Path):
    from lerobot.processor import PolicyProcessorPipeline

    cal_path = tmp_path / "cal.json"
    cal_path.write_text(json.dumps(calibration(K, shift_x=0.1)))
    pipe = PolicyProcessorPipeline(
        steps=[R2CRestoreStep(model=str(MODEL), calibration=str(cal_path))], name="r2c_pre"
    )
    pipe.save_pretrained(tmp_path / "saved")
    assert json.loads((tmp_path / "saved" / "r2c_pre.json").read_text())["steps"][0]["config"]["calibration"] == str(
        cal_path
    )
    # On another machine the paths are set with LeRobot's overrides, keyed by the registry name.
    identity = tmp_path / "identity.json"
    identity.write_text(json.dumps(calibration(K)))
    loaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path / "saved", config_filename="r2c_pre.json",
        overrides={"r2c_restore": {"calibration": str(identity), "threads": 1}},
    )
    assert loaded.steps[0].threads == 1
    assert psnr(batch[IMAGE][0], loaded(dict(batch))[IMAGE][0]) > 40.0


def test_depth_layouts_and_unbatched_frames_agree(batch, K):
    step = make_step(K, shift_x=0.1)
    image, depth = batch[IMAGE], batch[DEPTH]  # (B, 3, H, W), (B, 1, H, W)
    want = step.observation({IMAGE: image, DEPTH: depth})[IMAGE]
    assert torch.equal(step.observation({IMAGE: image, DEPTH: depth[:, 0]})[IMAGE], want)
    assert torch.equal(step.observation({IMAGE: image, DEPTH: depth.numpy()})[IMAGE], want)
    assert torch.equal(step.observation({IMAGE: image[1], DEPTH: depth[1]})[IMAGE], want[1])
    assert torch.equal(step.observation({IMAGE: image[1], DEPTH: depth[1, 0]})[IMAGE], want[1])
    mm = make_step(K, shift_x=0.1, depth_unit="mm")
    # Millimetres to metres rounds depth in float32, which can tip a few depth-edge pixels of the re-render (and
    # the sub-pixel colour reads) the other way; a wrong unit would move the whole view. Measured: 0.15 % of the
    # pixels differ, by 0.01 grey levels on average.
    diff = (mm.observation({IMAGE: image, DEPTH: depth * 1000.0})[IMAGE] - want).abs()
    assert float((diff > 1.5 / 255).float().mean()) < 0.01 and float(diff.mean()) < 0.25 / 255
    half = step.observation({IMAGE: image.half(), DEPTH: depth})[IMAGE]
    assert half.dtype == torch.float16 and (half.float() - want).abs().max() < 2e-3


def test_features_and_output_take_the_training_view_size(batch, K):
    from lerobot.configs import FeatureType, PipelineFeatureType, PolicyFeature

    step = R2CRestoreStep(model=str(MODEL), calibration=calibration(K, dst_size=(96, 112)), threads=1)
    obs = {
        IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 128, 128)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(9,)),
    }
    out = step.transform_features({PipelineFeatureType.OBSERVATION: obs})
    assert out[PipelineFeatureType.OBSERVATION][IMAGE] == PolicyFeature(type=FeatureType.VISUAL, shape=(3, 96, 112))
    assert out[PipelineFeatureType.OBSERVATION]["observation.state"] == obs["observation.state"]
    assert obs[IMAGE].shape == (3, 128, 128)  # the caller's dict is not changed
    assert step.observation({IMAGE: batch[IMAGE], DEPTH: batch[DEPTH]})[IMAGE].shape == (3, 3, 96, 112)


def test_in_front_of_an_act_preprocessor(dataset, K, tmp_path: Path):
    """The documented use: insert the step before the normaliser of a policy's preprocessor, save, reload."""
    from lerobot.configs import FeatureType
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.processor import NormalizerProcessorStep, PolicyProcessorPipeline
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(dataset.meta.features)
    cfg = ACTConfig(
        input_features={k: features[k] for k in (IMAGE, "observation.state")},
        output_features={k: f for k, f in features.items() if f.type is FeatureType.ACTION},
        device="cpu",
    )
    pre, post = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    steps = list(pre.steps)
    at = next(i for i, s in enumerate(steps) if isinstance(s, NormalizerProcessorStep))
    steps.insert(at, make_step(K, shift_x=0.1))
    r2c_pre = PolicyProcessorPipeline(steps=steps, name=pre.name, to_transition=pre.to_transition,
                                      to_output=pre.to_output)
    item = dataset[5]  # unbatched, as LeRobot's rollout gives it to the preprocessor
    plain, restored = pre(dict(item)), r2c_pre(dict(item))
    assert restored[IMAGE].shape == plain[IMAGE].shape == (1, 3, 128, 128)
    assert not torch.allclose(restored[IMAGE], plain[IMAGE])
    assert torch.equal(restored["observation.state"], plain["observation.state"])
    r2c_pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    loaded, _ = make_pre_post_processors(cfg, pretrained_path=str(tmp_path))
    assert [type(s).__name__ for s in loaded.steps][at] == "R2CRestoreStep"
    assert torch.equal(loaded(dict(item))[IMAGE], restored[IMAGE])


def test_async_server_observation_keeps_depth_and_rescales_intrinsics(dataset, K):
    """LeRobot's server resizes the policy camera to the policy's shape and would drop (KeyError) the depth
    camera; r2c's conversion passes the depth through and the step scales K_src to the resized image."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.utils.feature_utils import hw_to_dataset_features

    item = dataset[0]
    rgb = (item[IMAGE].permute(1, 2, 0) * 255).round().byte().numpy()
    depth_mm = (item[DEPTH][0].numpy() * 1000.0).astype(np.uint16)[..., None]  # a robot's uint16 mm camera
    raw = {"j1": 0.0, "agentview": rgb, "agentview_depth": depth_mm, "task": "pick"}
    lerobot_features = hw_to_dataset_features(
        {"j1": float, "agentview": rgb.shape, "agentview_depth": depth_mm.shape}, "observation", use_video=False
    )
    policy_images = {IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64))}
    obs = raw_observation_to_observation(raw, lerobot_features, policy_images)
    assert obs[IMAGE].shape == (1, 3, 64, 64)
    assert obs["observation.images.agentview_depth"].shape == (1, 1, 128, 128)
    passed = obs["observation.images.agentview_depth"][0, 0]
    assert torch.equal(passed, torch.from_numpy(depth_mm[..., 0].astype(np.float32)))  # values unchanged (mm)

    step = make_step(K, depth_key="observation.images.agentview_depth", depth_unit="mm")
    out = step.observation(dict(obs))
    assert out[IMAGE].shape == (1, 3, 128, 128)
    assert np.allclose(step.pipeline.calibration.K_src, scale_intrinsics(K, (128, 128), (64, 64)))
    assert psnr(item[IMAGE], out[IMAGE][0]) > 22.0  # a 64x64 view brought back to 128x128


def test_scale_intrinsics_follows_a_resize():
    K = np.array([[100.0, 0.0, 31.5], [0.0, 90.0, 23.5], [0.0, 0.0, 1.0]])
    S = scale_intrinsics(K, (48, 64), (24, 16))
    point = np.array([0.3, -0.2, 2.0])
    u, v, w = K @ point
    u2, v2, w2 = S @ point
    # Pixel centres at integers: a pixel's edges map to edges, so u' = (u + 0.5) * s - 0.5.
    assert u2 / w2 == pytest.approx((u / w + 0.5) * 16 / 64 - 0.5)
    assert v2 / w2 == pytest.approx((v / w + 0.5) * 24 / 48 - 0.5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"pose": "estimate"}, "pose='calibration'"),
        ({"depth_unit": "cm"}, "depth_unit"),
        ({"model": None}, "model="),
        ({"calibration": None}, "calibration="),
        ({"calibration": {"K_src": np.eye(3).tolist()}}, "missing"),
        ({"src_size": [128]}, "src_size"),
    ],
)
def test_bad_config_is_one_sentence(K, kwargs, message):
    base = {"model": str(MODEL), "calibration": calibration(K)}
    with pytest.raises(R2CError, match=message):
        R2CRestoreStep(**{**base, **kwargs})


def test_bad_observation_is_one_sentence(batch, K):
    step = make_step(K)
    with pytest.raises(R2CError, match=r"has no observation\.depth\.agentview"):
        step.observation({IMAGE: batch[IMAGE]})
    with pytest.raises(R2CError, match="LeRobot image tensor"):
        step.observation({IMAGE: batch[IMAGE].permute(0, 2, 3, 1), DEPTH: batch[DEPTH]})
    with pytest.raises(R2CError, match="B = 3"):
        step.observation({IMAGE: batch[IMAGE], DEPTH: batch[DEPTH][:2]})


@pytest.mark.slow
def test_lerobot_policy_server_runs_the_step(dataset, K, tmp_path: Path, monkeypatch):
    """LeRobot's own PolicyServer, as ``python -m r2c.lerobot.async_server`` sets it up, loads a saved policy whose
    preprocessor holds r2c_restore and runs it on a robot observation (RGB + uint16 mm depth camera)."""
    pytest.importorskip("grpc")
    import pickle
    import time
    from types import SimpleNamespace

    from lerobot.async_inference import policy_server
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.async_inference.helpers import RemotePolicyConfig, TimedObservation
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.processor import NormalizerProcessorStep, PolicyProcessorPipeline
    from lerobot.utils.feature_utils import hw_to_dataset_features

    from r2c.lerobot import async_server

    joints = [f"j{i}" for i in range(9)]
    cfg = ACTConfig(
        input_features={
            IMAGE: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 128, 128)),
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(9,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        device="cpu", pretrained_backbone_weights=None, dim_model=32, n_heads=2, dim_feedforward=64,
        n_encoder_layers=1, n_decoder_layers=1, chunk_size=5, n_action_steps=5, use_vae=False,
    )
    ACTPolicy(cfg).save_pretrained(tmp_path)
    pre, post = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    steps = list(pre.steps)
    at = next(i for i, s in enumerate(steps) if isinstance(s, NormalizerProcessorStep))
    steps.insert(at, make_step(K, shift_x=0.1, depth_key="observation.images.agentview_depth", depth_unit="mm"))
    PolicyProcessorPipeline(steps=steps, name=pre.name).save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)

    item = dataset[0]
    rgb = (item[IMAGE].permute(1, 2, 0) * 255).round().byte().numpy()
    depth_mm = (item[DEPTH][0].numpy() * 1000.0).astype(np.uint16)[..., None]
    raw = {**dict(zip(joints, item["observation.state"].tolist(), strict=True)), "agentview": rgb,
           "agentview_depth": depth_mm, "task": "pick"}
    hw = {**dict.fromkeys(joints, float), "agentview": rgb.shape, "agentview_depth": depth_mm.shape}

    monkeypatch.setattr(policy_server, "raw_observation_to_observation", async_server.raw_observation_to_observation)
    server = policy_server.PolicyServer(PolicyServerConfig())
    server.shutdown_event.clear()  # what the client's Ready call does
    spec = RemotePolicyConfig("act", str(tmp_path), hw_to_dataset_features(hw, "observation", use_video=False), 5)
    server.SendPolicyInstructions(SimpleNamespace(data=pickle.dumps(spec)), SimpleNamespace(peer=lambda: "test"))
    seen = {}
    server.preprocessor.register_after_step_hook(lambda i, tr: seen.setdefault(i, tr["observation"][IMAGE].clone()))
    actions = server._predict_action_chunk(TimedObservation(timestamp=time.time(), timestep=0, observation=raw))
    assert len(actions) == 5
    assert isinstance(server.preprocessor.steps[at], R2CRestoreStep)
    restored = seen[at][0]
    assert restored.shape == (3, 128, 128)
    assert psnr(item[IMAGE], restored) < 30.0  # the 10 cm shifted view was re-rendered and restored
