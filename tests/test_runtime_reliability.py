"""Runtime reliability: dropped depth frames with a reference-guided model, empty frames, calibrations checked
when made, an implausible depth unit in the LeRobot step, and the pose estimators' cache under threads."""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np
import pytest

from r2c.errors import R2CError
from r2c.evaluation.shiftset import ShiftSet
from r2c.runtime import Calibration, PoseEstimator, RestorePipeline, Restorer, estimate_pose, pose_error
from r2c.runtime.depth_clean import DepthCleanConfig, clean_depth
from r2c.runtime.reference import pick_reference, reference_agreement, save_reference, usable_reference
from r2c.runtime.reproject import scale_intrinsics

ROOT = Path(__file__).resolve().parents[1]
REF_MODEL = ROOT / "export" / "r2c-fast-ref-libero.onnx"  # reference-guided
MASK_MODEL = ROOT / "export" / "r2c-fast-mask-libero.onnx"  # image-only (image + valid mask)
SHIFTS = ROOT / "datasets" / "examples" / "shifts-mini"
H = W = 128  # the comparison grid has 64 cells a side: at 128 a cell is 2x2 pixels
K = np.array([[115.0, 0.0, (W - 1) / 2], [0.0, 115.0, (H - 1) / 2], [0.0, 0.0, 1.0]])


def one_sentence(err: pytest.ExceptionInfo[R2CError]) -> str:
    text = str(err.value)
    assert "\n" not in text and text.endswith("."), text
    return text


def wall(shift: float = 0.05) -> tuple[np.ndarray, np.ndarray, Calibration]:
    """A random-texture wall 1 m away seen by a camera moved ``shift`` m sideways: RGB, depth, calibration."""
    T = np.eye(4)
    T[0, 3] = shift
    rgb = (np.random.default_rng(0).random((H, W, 3)) * 255).astype(np.uint8)
    return rgb, np.full((H, W), 1.0, np.float32), Calibration(K, K, T, (H, W))


def dropped_depths() -> dict[str, np.ndarray]:
    """Depth frames with nothing (or almost nothing) valid: a dropped frame, NaN, inf, a covered lens."""
    sparse = np.zeros((H, W), np.float32)
    sparse[::9, ::9] = 1.0  # ~1 % valid, scattered: no region of the re-render is half valid
    return {
        "zeros": np.zeros((H, W), np.float32),
        "nan": np.full((H, W), np.nan, np.float32),
        "inf": np.full((H, W), np.inf, np.float32),
        "negative": np.full((H, W), -1.0, np.float32),
        "sparse": sparse,
    }


# ----------------------------------------------------------------------------------------------- 1. dropped depth


@pytest.mark.parametrize("kind", list(dropped_depths()))
def test_reference_model_restores_a_dropped_depth_frame_without_its_reference(kind: str) -> None:
    rgb, _, cal = wall()
    depth = dropped_depths()[kind]
    reference = (np.random.default_rng(1).random((H, W, 3)) * 255).astype(np.uint8)
    restorer = Restorer(REF_MODEL)
    assert "reference" in restorer.inputs
    pipe = RestorePipeline(restorer, cal, reference=reference)
    got = pipe.step(rgb, depth, return_intermediate=True)
    assert got.image.dtype == np.uint8 and got.image.shape == (H, W, 3)
    assert not got.reference_used and not got.fallback_used and got.reference_agreement == 0.0
    # The reference model ran as it does with no reference at all.
    np.testing.assert_array_equal(got.image, restorer.restore(got.rerender, valid=got.valid))
    # With an image-only fallback, the fallback restores it; a gate of 0 still lets no reference in.
    fallback = Restorer(MASK_MODEL)
    with_fallback = RestorePipeline(restorer, cal, reference=reference, fallback=fallback, reference_min_agreement=0.0)
    got = with_fallback.step(rgb, depth, return_intermediate=True)
    assert got.fallback_used and not got.reference_used
    np.testing.assert_array_equal(got.image, fallback.restore(got.rerender, valid=got.valid))  # all holes: model


def test_pick_and_gate_a_reference_against_an_all_invalid_rerender() -> None:
    image = np.zeros((H, W, 3), np.uint8)
    valid = np.zeros((H, W), bool)
    candidates = [np.full((H, W, 3), v, np.uint8) for v in (10, 200)]
    choice = pick_reference(image, valid, candidates)  # best effort: the first, with score 0
    assert choice.index == 0 and choice.score == 0.0 and choice.scores == (0.0, 0.0)
    assert pick_reference(image, valid, iter(candidates)) == choice
    assert usable_reference(image, valid, candidates[0]) == (None, 0.0)
    assert usable_reference(image, valid, candidates[0], min_agreement=0.0) == (None, 0.0)
    # Bad candidates are still refused, and the plain score keeps refusing a view it cannot compare.
    with pytest.raises(R2CError, match="resize candidates"):
        pick_reference(image, valid, [candidates[0][:10]])
    with pytest.raises(R2CError, match="no candidate frames"):
        pick_reference(image, valid, [])
    with pytest.raises(R2CError, match="too few valid pixels"):
        reference_agreement(image, valid, candidates[0])


def test_lerobot_step_restores_a_dropped_depth_frame(tmp_path: Path) -> None:
    pytest.importorskip("lerobot.processor")
    import torch

    from r2c.lerobot import R2CRestoreStep

    rgb, depth, cal = wall()
    save_reference(tmp_path / "ref.png", rgb, {"what": "test"})
    step = R2CRestoreStep(model=str(REF_MODEL), calibration=cal.to_dict(), reference=str(tmp_path / "ref.png"))
    image = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255
    for bad in (np.zeros((H, W), np.float32), np.full((H, W), np.nan, np.float32)):
        out = step.observation({"observation.images.agentview": image.clone(),
                                "observation.depth.agentview": torch.from_numpy(bad)[None, None]})  # fmt: skip
        assert out["observation.images.agentview"].shape == (1, 3, H, W)
    good = step.observation({"observation.images.agentview": image.clone(),
                             "observation.depth.agentview": torch.from_numpy(depth)[None, None]})  # fmt: skip
    assert good["observation.images.agentview"].shape == (1, 3, H, W)


# ----------------------------------------------------------------------------------------------- 2. empty frames

EMPTY = [(0, 0), (0, 5), (5, 0)]


@pytest.mark.parametrize("shape", EMPTY)
def test_empty_frames_are_refused_with_one_sentence(shape: tuple[int, int]) -> None:
    depth = np.zeros(shape, np.float32)
    rgb = np.zeros((*shape, 3), np.uint8)
    size = f"{shape[0]}x{shape[1]}"
    for call in (lambda: clean_depth(depth), lambda: clean_depth(depth, None, rgb)):
        with pytest.raises(R2CError, match=size) as err:
            call()
        one_sentence(err)
    _, _, cal = wall()
    for cleaning in (DepthCleanConfig(), None):
        with pytest.raises(R2CError, match=size) as err:
            RestorePipeline(MASK_MODEL, cal, depth_cleaning=cleaning).step(rgb, depth)
        one_sentence(err)
    reference = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(R2CError, match=f"rgb is empty \\({size}\\)") as err:
        estimate_pose(rgb, depth, K, [reference], K)
    one_sentence(err)
    with pytest.raises(R2CError, match=f"reference 0 is empty \\({size}\\)") as err:
        estimate_pose(reference, np.ones((H, W), np.float32), K, [rgb], K)
    one_sentence(err)


@pytest.fixture(scope="module")
def shift_item():
    return ShiftSet(SHIFTS, family="shift", displacements=[0.1])[0]


def test_pose_refuses_references_whose_intrinsics_belong_to_another_size(shift_item) -> None:
    item = shift_item
    big = cv2.resize(item.nominal_rgb, (640, 480), interpolation=cv2.INTER_LINEAR)
    # K_dst of the 128x128 view with 480x640 references: the estimate used to end as "too few matches".
    with pytest.raises(R2CError, match="480x640") as err:
        estimate_pose(item.shifted_rgb, item.depth, item.K_src, [big], item.K_dst)
    one_sentence(err)
    # One matrix for both cameras but two image sizes: one of them is wrong.
    small = cv2.resize(item.nominal_rgb, (112, 112), interpolation=cv2.INTER_AREA)
    with pytest.raises(R2CError, match="128x128 and the references 112x112") as err:
        estimate_pose(item.shifted_rgb, item.depth, item.K_src, [small], item.K_src)
    one_sentence(err)
    with pytest.raises(R2CError, match="rgb is 480x640"):
        PoseEstimator([item.nominal_rgb], item.K_dst).estimate(big, np.ones((480, 640), np.float32), item.K_src)
    # References of another size with their own intrinsics stay supported (the contract's H' x W').
    size = (192, 192)
    ref = cv2.resize(item.nominal_rgb, size, interpolation=cv2.INTER_LINEAR)
    est = estimate_pose(item.shifted_rgb, item.depth, item.K_src, [ref], scale_intrinsics(item.K_dst, (128, 128), size))
    rot, trans = pose_error(est.T_dst_src, item.T_dst_src)
    assert est.ok and rot < 1.0 and trans < 0.02, est.reason


# ----------------------------------------------------------------------------------------------- 3. calibration


def bad_calibrations() -> dict[str, dict]:
    good = {"K_src": K.tolist(), "K_dst": K.tolist(), "T_dst_src": np.eye(4).tolist(), "dst_size": [H, W]}
    nan_k = K.copy()
    nan_k[0, 2] = np.nan
    nan_t = np.eye(4)
    nan_t[1, 3] = np.nan
    scaled = np.eye(4)
    scaled[:3, :3] *= 1.01  # not orthonormal
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])  # orthonormal, determinant -1
    sheared = np.eye(4)
    sheared[0, 1] = 0.01
    projective = np.eye(4)
    projective[3, 0] = 0.1
    bad_k = K.copy()
    bad_k[0, 0] = -60.0
    inf_k = K.copy()
    inf_k[1, 1] = np.inf
    return {
        "nan K_src": {**good, "K_src": nan_k.tolist()},
        "nan T": {**good, "T_dst_src": nan_t.tolist()},
        "inf K_dst": {**good, "K_dst": inf_k.tolist()},
        "scaled rotation": {**good, "T_dst_src": scaled.tolist()},
        "reflection": {**good, "T_dst_src": mirror.tolist()},
        "shear": {**good, "T_dst_src": sheared.tolist()},
        "last row": {**good, "T_dst_src": projective.tolist()},
        "negative focal": {**good, "K_src": bad_k.tolist()},
        "size 0,-5": {**good, "dst_size": [0, -5]},
        "size fraction": {**good, "dst_size": [2.5, 3]},
        "size scalar": {**good, "dst_size": 64},
        "size strings": {**good, "dst_size": ["a", "b"]},
        "text matrix": {**good, "K_src": [["a"] * 3] * 3},
    }


@pytest.mark.parametrize("name", list(bad_calibrations()))
def test_calibration_is_checked_when_made(name: str, tmp_path: Path) -> None:
    data = bad_calibrations()[name]
    with pytest.raises(R2CError, match="calibration") as err:
        Calibration.from_dict(data)
    one_sentence(err)
    if name != "size fraction":  # from_dict passes the values on unchanged: the same check
        with pytest.raises(R2CError, match="calibration"):
            Calibration(data["K_src"], data["K_dst"], data["T_dst_src"], data["dst_size"])
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))  # Python's json writes NaN and Infinity, and reads them back
    with pytest.raises(R2CError, match="calibration"):
        Calibration.load(path)


def test_lerobot_step_refuses_a_bad_calibration_when_made(tmp_path: Path) -> None:
    pytest.importorskip("lerobot.processor")
    from r2c.lerobot import R2CRestoreStep

    data = bad_calibrations()["nan T"]
    with pytest.raises(R2CError, match="NaN"):
        R2CRestoreStep(model=str(MASK_MODEL), calibration=data)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(bad_calibrations()["scaled rotation"]))
    with pytest.raises(R2CError, match="not rigid"):
        R2CRestoreStep(model=str(MASK_MODEL), calibration=str(path))


def test_calibration_keeps_good_poses_and_snaps_rounded_rotations() -> None:
    angle = np.deg2rad(7.0)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.1, angle, 0.05]))[0]
    T[:3, 3] = (0.05, -0.02, 0.01)
    exact = Calibration(K, K, T, (H, W))
    np.testing.assert_array_equal(exact.T_dst_src, T)  # unchanged: saved calibrations round-trip exactly
    again = Calibration.from_dict(json.loads(json.dumps(exact.to_dict())))
    np.testing.assert_array_equal(again.T_dst_src, T)
    assert again.dst_size == (H, W)
    rounded = Calibration(K, K, np.round(T, 4), (H, W))  # written with 4 decimals: off by ~1e-4
    R = rounded.T_dst_src[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.abs(rounded.T_dst_src - T).max() < 1e-3
    assert rounded.dst_size == (H, W)
    rgb, depth, _ = wall()
    RestorePipeline(MASK_MODEL, rounded).step(rgb, depth)  # the re-render accepts it


# ----------------------------------------------------------------------------------------------- 4. depth unit


def unit_step(unit: str | None):
    pytest.importorskip("lerobot.processor")
    from r2c.lerobot import R2CRestoreStep

    _, _, cal = wall()
    kw = {} if unit is None else {"depth_unit": unit}
    return R2CRestoreStep(model=str(MASK_MODEL), calibration=cal.to_dict(), **kw)


def unit_observation(depth: np.ndarray) -> dict:
    import torch

    rgb, _, _ = wall()
    return {"observation.images.agentview": torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255,
            "observation.depth.agentview": torch.from_numpy(np.asarray(depth, np.float32))[None, None]}  # fmt: skip


def test_lerobot_step_refuses_an_implausible_depth_unit() -> None:
    metres = np.full((H, W), 1.2, np.float32)
    # The default unit is metres; LeRobotDataset's millimetres are refused, not re-rendered a km away.
    with pytest.raises(R2CError, match="depth_unit='mm'") as err:
        unit_step(None).observation(unit_observation(metres * 1000))
    one_sentence(err)
    with pytest.raises(R2CError, match="set depth_unit='m'") as err:
        unit_step("mm").observation(unit_observation(metres))
    one_sentence(err)
    # An explicit, right unit keeps working, and so does the default with metres.
    for unit, depth in (("mm", metres * 1000), ("m", metres), (None, metres)):
        out = unit_step(unit).observation(unit_observation(depth))
        assert out["observation.images.agentview"].shape == (1, 3, H, W)


def test_lerobot_step_judges_the_unit_on_frames_with_depth_only() -> None:
    metres = np.full((H, W), 1.2, np.float32)
    step = unit_step(None)
    step.observation(unit_observation(np.zeros((H, W))))  # a dropped frame says nothing about the unit
    with pytest.raises(R2CError, match="depth_unit"):
        step.observation(unit_observation(metres * 1000))
    step = unit_step(None)
    step.observation(unit_observation(metres))  # judged right once: a later odd frame does not stop the robot
    with pytest.warns(UserWarning, match="metres"):
        step.observation(unit_observation(np.full((H, W), 65.535, np.float32)))  # a saturated frame


# ----------------------------------------------------------------------------------------------- 5. cache lock


def test_estimate_pose_cache_is_safe_across_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    from r2c.runtime import pose

    class SlowDict(OrderedDict):
        def get(self, key, default=None):  # widen the window between the lookup and the caller's next step
            value = super().get(key, default)
            time.sleep(0.0005)
            return value

    class FakeEstimator:
        def __init__(self, references, K_dst, config=None, reference_depths=None) -> None:
            self.key = int(references[0][0, 0, 0])

        def estimate(self, rgb, depth, K_src):
            return self.key

    monkeypatch.setattr(pose, "_ESTIMATORS", SlowDict())
    monkeypatch.setattr(pose, "PoseEstimator", FakeEstimator)
    refs = [np.full((4, 4, 3), i, np.uint8) for i in range(7)]  # more than the cache holds: evictions
    errors: list[BaseException] = []

    def work(seed: int) -> None:
        rng = np.random.default_rng(seed)
        try:
            for _ in range(40):
                i = int(rng.integers(len(refs)))
                assert pose.estimate_pose(None, None, None, [refs[i]], K) == i
        except BaseException as err:  # reported in the main thread below
            errors.append(err)

    threads = [threading.Thread(target=work, args=(s,)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, repr(errors[0])
    assert len(pose._ESTIMATORS) <= 4


@pytest.mark.parametrize("size", [(1, 1), (1, 9), (9, 1), (37, 53)])
def test_restorer_conversions_give_the_plain_numpy_values(size: tuple[int, int]) -> None:
    # The uint8 <-> float planes conversions go through OpenCV's split / merge for speed; their values must be
    # those of the plain transposes, for any size and for views that are not contiguous.
    from r2c.runtime.restorer import _to_planes

    h, w = size
    rng = np.random.default_rng(5)
    images = rng.integers(0, 256, (2, h, 2 * w, 3), dtype=np.uint8)[:, :, ::2]  # every other column: a view
    want = images.transpose(0, 3, 1, 2).astype(np.float32) * np.float32(2 / 255) + np.float32(-1)
    np.testing.assert_array_equal(_to_planes(images, 2 / 255, -1.0), want)
    restorer = Restorer(ROOT / "export" / "r2c-fast-libero.onnx", threads=1)
    y = (rng.random((2, 3, h, w)) * 1.3 - 0.15).astype(np.float32)
    y[0, 0, 0, 0] = 127.5 / 255  # a tie: rounds up, as floor(x + 0.5)
    expected = np.floor(np.clip(y * np.float32(255) + np.float32(0.5), 0, 255)).transpose(0, 2, 3, 1)
    got = restorer._to_uint8(y.copy(), h, w)
    assert got.dtype == np.uint8 and got.flags.c_contiguous and got.shape == (2, h, w, 3)
    np.testing.assert_array_equal(got, expected.astype(np.uint8))
