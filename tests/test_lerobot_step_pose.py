"""``r2c_restore`` with ``pose="estimated"``: the moved camera's pose found and tracked from the frames it gets,
on the synthetic RGB-D scenes of test_pose_geometry (a textured table, a wall, boxes; references of another
moment with their depth written as files, as a user would give them)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("lerobot.processor")

from test_pose_geometry import MOVED, SIZE, T_NOM, K, _write_view, look_at, render

from r2c.errors import R2CError
from r2c.lerobot import R2CRestoreStep
from r2c.runtime import TrackStatus, pose_error

MODEL = Path(__file__).resolve().parents[1] / "export" / "r2c-fast-libero.onnx"
IMAGE = "observation.images.agentview"
DEPTH = "observation.depth.agentview"
INTRINSICS = {"K_src": K.tolist(), "K_dst": K.tolist(), "dst_size": list(SIZE)}


def observation(rgb: np.ndarray, depth: np.ndarray) -> dict[str, torch.Tensor]:
    """One LeRobot observation: (1, 3, H, W) float image in [0, 1], (1, 1, H, W) depth in metres."""
    image = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    return {IMAGE: image, DEPTH: torch.from_numpy(depth)[None, None].clone()}


@pytest.fixture(scope="module")
def references(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[str]]:
    folder = tmp_path_factory.mktemp("refs")
    views = [_write_view(folder, "ref0", *render(T_NOM)), _write_view(folder, "ref1", *render(T_NOM, MOVED))]
    return {"pose_references": [str(v[0]) for v in views], "pose_reference_depths": [str(v[1]) for v in views]}


def estimating_step(references: dict[str, list[str]], **kw) -> R2CRestoreStep:
    return R2CRestoreStep(model=str(MODEL), calibration=dict(INTRINSICS), pose="estimated", threads=1,
                          **references, **kw)  # fmt: skip


def test_the_step_finds_keeps_and_refinds_the_moved_cameras_pose(references, tmp_path: Path):
    step = estimating_step(references)
    T_mov = look_at([0.75, 0.45, 0.85])
    truth = T_NOM @ np.linalg.inv(T_mov)
    rgb, depth = render(T_mov)
    out = step.observation(observation(rgb, depth))[IMAGE]
    assert step.pose_state is not None and step.pose_state.status is TrackStatus.ESTIMATED
    rot, trans = pose_error(step.pipeline.calibration.T_dst_src, truth)
    assert rot < 0.3 and trans < 0.005
    # The restored view is the one the true calibration gives (the same re-render up to the estimate's error).
    known = R2CRestoreStep(model=str(MODEL), calibration={**INTRINSICS, "T_dst_src": truth.tolist()}, threads=1)
    want = known.observation(observation(rgb, depth))[IMAGE]
    assert out.shape == want.shape == (1, 3, *SIZE)
    assert float(((out - want) ** 2).mean()) < 10 ** (-30 / 10)  # within 30 dB PSNR
    assert not torch.equal(out, observation(rgb, depth)[IMAGE])  # restored, not passed through
    # The next frame of the same camera keeps the pose.
    step.observation(observation(rgb, depth))
    assert step.pose_state.status is TrackStatus.KEPT
    # The camera is bumped again: the view stops agreeing, the pose is found anew and given to the pipeline.
    T_mov2 = look_at([0.45, -0.75, 0.9])
    step.observation(observation(*render(T_mov2)))
    assert step.pose_state.status is TrackStatus.REESTIMATED
    rot, trans = pose_error(step.pipeline.calibration.T_dst_src, T_NOM @ np.linalg.inv(T_mov2))
    assert rot < 0.3 and trans < 0.005
    # The configuration saves as JSON and builds the same step again (an intrinsics-only calibration).
    config = json.loads(json.dumps(step.get_config()))
    assert config["pose"] == "estimated" and "T_dst_src" not in config["calibration"]
    again = R2CRestoreStep(**config)
    again.observation(observation(rgb, depth))
    rot, trans = pose_error(again.pipeline.calibration.T_dst_src, truth)
    assert rot < 0.3 and trans < 0.005


def test_without_a_pose_the_view_passes_through_and_estimates_are_spaced(tmp_path: Path):
    plane = _write_view(tmp_path, "plane", *render(T_NOM, [], textured=False, wall=False))
    step = estimating_step({"pose_references": [str(plane[0])], "pose_reference_depths": [str(plane[1])]},
                           pose_every=3)  # fmt: skip
    rgb, depth = render(look_at([0.8, 0.35, 0.85]), [], textured=False, wall=False)
    obs = observation(rgb, depth)
    out = step.observation(dict(obs))[IMAGE]
    first = step.pose_state
    assert first is not None and first.status is TrackStatus.REFUSED and first.T_dst_src is None
    assert torch.equal(out, obs[IMAGE])  # the camera's own image, unrestored
    step.observation(dict(obs))
    step.observation(dict(obs))
    assert step.pose_state is first  # frames 2 and 3 after a refusal do not estimate again
    step.observation(dict(obs))
    assert step.pose_state is not first and step.pose_state.status is TrackStatus.REFUSED


def test_intrinsics_from_a_file_and_bad_pose_config_are_one_sentence(references, tmp_path: Path):
    cams = tmp_path / "cams.json"
    cams.write_text(json.dumps(INTRINSICS))  # what `r2c pose estimate --intrinsics` reads
    step = R2CRestoreStep(model=str(MODEL), calibration=str(cams), pose="estimated", **references)
    assert step.get_config()["calibration"] == str(cams)
    with pytest.raises(R2CError, match="calibration is missing T_dst_src"):
        R2CRestoreStep(model=str(MODEL), calibration=str(cams))  # the pose must be given without estimation
    refs, depths = references["pose_references"], references["pose_reference_depths"]
    small = tmp_path / "small.npy"
    np.save(small, np.ones((64, 64), np.float32))
    cases = [
        ({"pose": "calibration", **references}, "are for pose='estimated'"),
        ({"pose_references": None, "pose_reference_depths": None}, "needs pose_references="),
        ({"pose_reference_depths": depths[:1]}, "one depth per reference"),
        ({"pose_reference_depths": [depths[0], str(small)]}, "must be 128x128"),
        ({"pose_reference_depths": [depths[0], str(tmp_path / "none.png")]}, "does not exist"),
        ({"pose_every": 0}, "pose_every"),
    ]
    for override, message in cases:
        kwargs = {"model": str(MODEL), "calibration": dict(INTRINSICS), "pose": "estimated",
                  "pose_references": refs, "pose_reference_depths": depths, **override}  # fmt: skip
        if kwargs["pose"] == "calibration":
            kwargs["calibration"] = {**INTRINSICS, "T_dst_src": np.eye(4).tolist()}
        with pytest.raises(R2CError, match=message):
            R2CRestoreStep(**kwargs)


def test_a_frame_whose_depth_dropped_out_never_stops_the_step(references):
    step = estimating_step(references, pose_every=1)
    rgb, depth = render(look_at([0.75, 0.45, 0.85]))
    empty = np.full_like(depth, np.nan)
    obs = observation(rgb, empty)
    out = step.observation(dict(obs))[IMAGE]  # no pose yet, no depth: passed through, no estimate tried
    assert step.pose_state.status is TrackStatus.REFUSED and torch.equal(out, obs[IMAGE])
    step.observation(observation(rgb, depth))
    assert step.pose_state.status is TrackStatus.ESTIMATED
    held = step.pipeline.calibration.T_dst_src.copy()
    out = step.observation(observation(rgb, np.zeros_like(depth)))[IMAGE]  # a dropped frame with a pose held
    assert step.pose_state.status is TrackStatus.KEPT and np.array_equal(step.pipeline.calibration.T_dst_src, held)
    assert out.shape == (1, 3, *SIZE) and bool(torch.isfinite(out).all())
    step.observation(observation(rgb, depth))
    assert step.pose_state.status is TrackStatus.KEPT  # the next good frame still agrees with the kept pose
