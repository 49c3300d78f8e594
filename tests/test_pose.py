"""The moved camera's pose: ChArUco boards at known poses, the markerless estimate on shifts-mini, refusals,
the tracker, the board command and the benchmark's summary."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from r2c.cli import main
from r2c.evaluation.shiftset import ShiftSet
from r2c.runtime import (
    CharucoSpec,
    PoseConfig,
    PoseEstimator,
    PoseTracker,
    TrackStatus,
    estimate_pose,
    estimate_pose_charuco,
    pose_error,
    render_board,
)
from r2c.runtime.charuco import board_pose

SHIFTS = Path(__file__).resolve().parents[1] / "datasets" / "examples" / "shifts-mini"
K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_cam_world (4x4, OpenCV axes) of a camera at ``eye`` looking at ``target``, world z up."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


# ----------------------------------------------------------------------------------------------- ChArUco


def test_charuco_board_pose_is_exact_on_rendered_boards() -> None:
    spec = CharucoSpec()  # 7x5 squares of 40 mm: the board is 0.28 x 0.20 m, world = board coordinates
    centre = np.array([0.14, 0.10, 0.0])
    T_nom = look_at(np.array([0.14, -0.35, -0.55]), centre)
    T_moved = look_at(np.array([0.40, -0.20, -0.50]), centre + np.array([0.02, -0.01, 0.0]))
    nominal = render_board(spec, K, T_nom, (480, 640))
    moved = render_board(spec, K, T_moved, (480, 640))
    for image, T in ((nominal, T_nom), (moved, T_moved)):
        bp = board_pose(image, K, spec)
        assert bp is not None and bp.corners == 24
        rot, trans = pose_error(bp.T_cam_board, T)
        assert rot < 0.1 and trans < 1e-3, (rot, trans)
    est = estimate_pose_charuco(moved, K, nominal, K, spec)
    assert est.ok and est.confidence > 0.8, est.reason
    rot, trans = pose_error(est.T_dst_src, T_nom @ np.linalg.inv(T_moved))
    assert rot < 0.1 and trans < 2e-3, (rot, trans)


def test_charuco_refuses_a_view_without_the_board() -> None:
    spec = CharucoSpec()
    nominal = render_board(spec, K, look_at(np.array([0.14, -0.35, -0.55]), np.array([0.14, 0.1, 0.0])), (480, 640))
    blank = np.full((480, 640, 3), 128, np.uint8)
    est = estimate_pose_charuco(blank, K, nominal, K, spec)
    assert not est.ok and "moved camera sees fewer" in est.reason


def test_pose_board_command_writes_png_and_pdf(tmp_path: Path) -> None:
    png, pdf = tmp_path / "board.png", tmp_path / "board.pdf"
    assert main(["pose", "board", "--out", str(png), "--dpi", "100"]) == 0
    assert main(["pose", "board", "--out", str(pdf), "--dpi", "100"]) == 0
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    square = round(0.04 / 0.0254 * 100)
    margin = round(10 / 25.4 * 100)
    assert image.shape == (5 * square + 2 * margin, 7 * square + 2 * margin)
    assert pdf.read_bytes().startswith(b"%PDF")
    # the printed board is detected back at its full corner count
    assert board_pose(cv2.cvtColor(image, cv2.COLOR_GRAY2RGB), K, CharucoSpec()).corners == 24
    assert main(["pose", "board", "--out", str(tmp_path / "b.jpg")]) == 2  # one clear sentence, exit 2


def test_pose_charuco_command_writes_a_calibration(tmp_path: Path) -> None:
    spec = CharucoSpec()
    T_nom = look_at(np.array([0.14, -0.35, -0.55]), np.array([0.14, 0.1, 0.0]))
    T_moved = look_at(np.array([0.30, -0.30, -0.50]), np.array([0.15, 0.1, 0.0]))
    for name, T in (("nominal", T_nom), ("moved", T_moved)):
        image = cv2.cvtColor(render_board(spec, K, T, (480, 640)), cv2.COLOR_RGB2BGR)
        cv2.imwrite(str(tmp_path / f"{name}.png"), image)
    cams = {"K_src": K.tolist(), "K_dst": K.tolist(), "dst_size": [480, 640]}
    (tmp_path / "cams.json").write_text(json.dumps(cams))
    out = tmp_path / "cal.json"
    argv = ["pose", "charuco", "--nominal", str(tmp_path / "nominal.png"), "--moved", str(tmp_path / "moved.png"),
            "--intrinsics", str(tmp_path / "cams.json"), "--out", str(out)]
    assert main(argv) == 0
    from r2c.runtime import Calibration

    cal = Calibration.load(out)
    rot, trans = pose_error(cal.T_dst_src, T_nom @ np.linalg.inv(T_moved))
    assert rot < 0.2 and trans < 3e-3, (rot, trans)  # one board view: its tilt is the weakest direction


# ----------------------------------------------------------------------------------------------- markerless


@pytest.fixture(scope="module")
def shifts() -> ShiftSet:
    return ShiftSet(SHIFTS, family="shift", displacements=[0.1, 0.3])


def test_markerless_pose_against_the_same_instant_is_accurate(shifts: ShiftSet) -> None:
    # Reference = the view's own G0 (same moment): the estimate must land on the true pose, and be trusted far
    # more than one against another scene. (Acceptance itself is calibrated at 224x224 on shifts-dev224; at
    # 128x128 resampling lowers every agreement, so the threshold is not asserted here.)
    item = shifts[0]
    est = estimate_pose(item.shifted_rgb, item.depth, item.K_src, [item.nominal_rgb], item.K_dst)
    rot, trans = pose_error(est.T_dst_src, item.T_dst_src)
    assert rot < 1.0 and trans < 0.01, (rot, trans)
    assert 0.5 <= est.confidence <= 1.0, est.reason
    # Every refined first pose is reported with its confidence; the estimate is the most confident of them.
    refined = est.details["refined"]
    assert refined and max(c for _, c in refined) == est.confidence
    assert any(np.array_equal(T, est.T_dst_src) for T, _ in refined)
    other = estimate_pose(item.shifted_rgb, item.depth, item.K_src, [item.unrelated_reference], item.K_dst)
    assert other.confidence < est.confidence - 0.3


def test_markerless_pose_refuses_an_unrelated_scene(shifts: ShiftSet) -> None:
    item = shifts[0]
    assert item.unrelated_reference is not None
    est = estimate_pose(item.shifted_rgb, item.depth, item.K_src, [item.unrelated_reference], item.K_dst)
    assert not est.ok and est.reason.startswith("refused")


def test_markerless_pose_refuses_a_textureless_view(shifts: ShiftSet) -> None:
    item = shifts[0]
    flat = np.full_like(item.shifted_rgb, 140)
    depth = np.full(item.depth.shape, 1.0, np.float32)
    est = estimate_pose(flat, depth, item.K_src, item.references, item.K_dst)
    assert not est.ok and "too few consistent feature matches" in est.reason
    assert np.array_equal(est.T_dst_src, np.eye(4))


def test_tracker_keeps_a_good_pose_and_notices_a_new_move(shifts: ShiftSet) -> None:
    near, far = shifts[0], shifts[2]  # the same scene at 0.1 m and 0.3 m
    assert near.scene == far.scene
    # the tracker's logic, not the acceptance threshold (calibrated at 224x224), is under test
    tracker = PoseTracker([near.nominal_rgb], near.K_dst, near.K_src, config=PoseConfig(min_confidence=0.3))
    first = tracker.step(near.shifted_rgb, near.depth)
    assert first.status is TrackStatus.ESTIMATED and first.changed and first.T_dst_src is not None
    again = tracker.step(near.shifted_rgb, near.depth)
    assert again.status is TrackStatus.KEPT and not again.changed
    moved = tracker.step(far.shifted_rgb, far.depth)  # the camera was bumped again
    assert moved.status in (TrackStatus.REESTIMATED, TrackStatus.LOST), moved.message
    if moved.T_dst_src is not None:
        rot, trans = pose_error(moved.T_dst_src, far.T_dst_src)
        assert rot < 2.0 and trans < 0.05
        assert tracker.calibration() is not None


def test_estimator_rejects_bad_input(shifts: ShiftSet) -> None:
    from r2c.errors import R2CError

    item = shifts[0]
    with pytest.raises(R2CError, match="at least one reference"):
        PoseEstimator([], item.K_dst)
    est = PoseEstimator(item.references, item.K_dst)
    with pytest.raises(R2CError, match="depth must be"):
        est.estimate(item.shifted_rgb, (item.depth * 1000).astype(np.uint16), item.K_src)


def test_bench_summary_counts_accepted_but_wrong() -> None:
    from r2c.benchmarks.pose import summarise

    rows = [
        {"displacement": 0.1, "ok": True, "confidence": 0.9, "rot_deg": 0.2, "trans_m": 0.003, "ms": 10.0},
        {"displacement": 0.1, "ok": True, "confidence": 0.7, "rot_deg": 3.0, "trans_m": 0.003, "ms": 10.0},
        {"displacement": 0.1, "ok": False, "confidence": 0.1, "rot_deg": 9.0, "trans_m": 0.3, "ms": 10.0,
         "reachable": True},  # a refused estimate whose other hypothesis was right
        {"displacement": 0.1, "ok": True, "confidence": 0.8, "rot_deg": 1.5, "trans_m": 0.01, "ms": 10.0},
    ]
    s = summarise(rows)[0]
    assert s["accepted"] == 0.75 and s["within_1deg_2cm"] == 0.25 and s["accepted_wrong"] == 0.25
    assert s["reachable"] == 0.25
    assert summarise(rows, min_confidence=0.75)[0]["accepted_wrong"] == 0.0


def test_bench_pose_says_where_the_references_fixtures_stand(tmp_path: Path, capsys) -> None:
    import shutil

    for mode in ("own", "scene"):
        copy = tmp_path / mode
        shutil.copytree(SHIFTS, copy)
        if mode == "scene":  # as r2c libero shifts --reference-fixtures scene records it
            manifest = json.loads((copy / "manifest.json").read_text())
            (copy / "manifest.json").write_text(json.dumps({**manifest, "reference_fixtures": "scene"}))
        out = tmp_path / f"{mode}.json"
        assert main(["bench", "pose", str(copy), "--limit", "1", "--no-psnr", "--json", str(out)]) == 0
        assert json.loads(out.read_text())["reference_fixtures"] == mode
        assert f"(fixtures: {mode})" in capsys.readouterr().out
