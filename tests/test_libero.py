"""LIBERO tools: camera geometry, scripted motion, `r2c libero record`, and the bundled example recording."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from r2c.errors import R2CError
from r2c.libero import env as lenv
from r2c.libero.motion import ScriptedPath, osc_action
from r2c.libero.record import (
    DEPTH_KEY,
    K_KEY,
    POSE_KEY,
    PROVENANCE_FILE,
    RGB_KEY,
    STATE_KEY,
    WRIST_KEY,
)
from r2c.libero.selection import parse_index_list, plan_episodes

R2C = [sys.executable, "-m", "r2c.cli"]


def run_r2c(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([*R2C, *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=600)


# ---------------------------------------------------------------------------------------------------------------
# Geometry (no simulator)
# ---------------------------------------------------------------------------------------------------------------
def test_intrinsics_follow_opencv_pixel_centres() -> None:
    K = lenv.intrinsics_from_fovy(45.0, 64, 96)
    assert K[0, 2] == pytest.approx(47.5) and K[1, 2] == pytest.approx(31.5)
    assert K[0, 0] == pytest.approx(32 / math.tan(math.radians(22.5)))
    assert K[0, 0] == K[1, 1]


def test_pose_and_quaternion_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis, angle = rng.normal(size=3), rng.uniform(-3.1, 3.1)
        R = lenv.axis_angle_matrix(axis, angle)
        assert np.allclose(lenv.matrix_from_quat_wxyz(lenv.quat_wxyz_from_matrix(R)), R, atol=1e-9)
        assert np.allclose(lenv.axis_angle_matrix(lenv.rotation_log(R), np.linalg.norm(lenv.rotation_log(R))), R)
        T = lenv.pose_from_mujoco(rng.normal(size=3), R)
        assert np.allclose(lenv.mujoco_rotation(T), R)


def test_look_at_aims_the_optical_axis_without_roll() -> None:
    eye, target = np.array([0.7, 0.2, 1.6]), np.array([-0.2, 0.0, 0.9])
    T = lenv.look_at(eye, target)
    z, x, y = T[:3, 2], T[:3, 0], T[:3, 1]
    assert np.allclose(z, (target - eye) / np.linalg.norm(target - eye))
    assert abs(x[2]) < 1e-12 and y[2] < 0  # x horizontal, image y points downwards in the world
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    with pytest.raises(R2CError):
        lenv.look_at(np.zeros(3), np.array([0, 0, -1.0]))


def test_depth_buffer_conversion_inverts_the_projection() -> None:
    near, far = 0.01, 50.0
    z = np.array([0.05, 0.5, 1.0, 3.0])
    buffer = (1 - near / z) / (1 - near / far)
    assert np.allclose(lenv.depth_buffer_to_metres(buffer, near, far), z, rtol=1e-5)


def test_scripted_path_is_smooth_seeded_and_inside_its_box() -> None:
    start, rot = np.array([-0.2, 0.0, 1.17]), np.eye(3)
    a = ScriptedPath(start, rot, 0.9, 200, 20, np.random.default_rng(3))
    b = ScriptedPath(start, rot, 0.9, 200, 20, np.random.default_rng(3))
    pts = np.stack([a.target(s)[0] for s in range(201)])
    assert np.array_equal(pts, np.stack([b.target(s)[0] for s in range(201)]))
    assert np.allclose(pts[0], start)
    assert pts[:, 2].min() >= 0.9 + 0.06 - 1e-9
    assert np.abs(np.diff(pts, axis=0)).max() < 0.05  # at most 5 cm per 50 ms control step
    action = osc_action(pts[10], rot, 1.0, pts[0], rot)
    assert action.dtype == np.float32 and action.shape == (7,) and np.all(np.abs(action) <= 1)


def test_index_lists_and_episode_plan() -> None:
    assert parse_index_list(["3", "0-2", "2"], "x") == [3, 0, 1, 2]
    with pytest.raises(R2CError):
        parse_index_list(["a"], "x")
    counts = {"libero_spatial": 10, "libero_goal": 10}
    plan = plan_episodes(["libero_spatial", "libero_goal"], None, [0, 1], 4, 7, counts)
    assert plan == plan_episodes(["libero_spatial", "libero_goal"], None, [0, 1], 4, 7, counts)
    assert [p.suite for p in plan].count("libero_goal") == 2
    assert len({(p.suite, p.task_index, p.init_state) for p in plan}) == 4
    with pytest.raises(R2CError, match="more episodes"):
        plan_episodes(["libero_spatial"], [0], [0, 1], 3, 0, counts)
    with pytest.raises(R2CError, match="out of range"):
        plan_episodes(["libero_spatial"], [12], [0], 1, 0, counts)


def test_heldout_suite_is_refused() -> None:
    with pytest.raises(R2CError, match="held out"):
        lenv.check_suite("libero_90")
    lenv.check_suite("libero_90", allow_heldout=True)
    with pytest.raises(R2CError, match="unknown LIBERO suite"):
        lenv.check_suite("libero_100")


@pytest.mark.sim
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--suites", "libero_90"], "held out"),
        (["--suites", "libero_goal", "--tasks", "10"], "task index 10 is out of range"),
        (["--init-states", "55"], "initial state 55 is out of range"),
    ],
)
def test_record_bad_input_is_one_clear_sentence(tmp_path: Path, args: list[str], message: str) -> None:
    result = run_r2c("libero", "record", "--out", str(tmp_path / "ds"), *args)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "ds").exists()


# ---------------------------------------------------------------------------------------------------------------
# A real scene (one simulator for the module: creating one costs ~10 s)
# ---------------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scene():
    pytest.importorskip("libero", reason="needs the sim extra")
    task = lenv.resolve_task("libero_spatial", 0)
    with lenv.LiberoScene(task, 64, 64) as s:
        yield s


@pytest.mark.sim
def test_unknown_task_and_state_are_refused(scene: lenv.LiberoScene) -> None:
    with pytest.raises(R2CError, match="out of range"):
        lenv.resolve_task("libero_object", 10)
    with pytest.raises(R2CError, match="initial state 50"):
        scene.reset(50)


@pytest.mark.sim
def test_depth_intrinsics_and_pose_agree_with_the_scene(scene: lenv.LiberoScene) -> None:
    scene.reset(0)
    view = scene.render_rgbd()
    assert view.rgb.shape == (64, 64, 3) and view.rgb.dtype == np.uint8
    assert view.depth.shape == (64, 64) and view.depth.dtype == np.float32
    world = lenv.backproject(view.depth, view.K, view.T_world_cam)
    # The bottom-centre of the agentview image is bare table: its points lie on the table top.
    table = world[52:, 24:40, 2]
    assert np.median(table) == pytest.approx(scene.surface_height, abs=0.01)
    # Moving the camera: points seen before must reappear at the depth the second render measures.
    target = world[32, 32]
    moved = lenv.look_at(view.T_world_cam[:3, 3] + np.array([0.1, 0.3, 0.1]), target)
    scene.set_pose(lenv.AGENTVIEW, moved)
    assert np.allclose(scene.pose(), moved, atol=1e-9)
    other = scene.render_rgbd()
    scene.restore_pose()
    assert np.allclose(scene.pose(), view.T_world_cam)
    cam = (world.reshape(-1, 3) - moved[:3, 3]) @ moved[:3, :3]
    uv = np.rint(cam[:, :2] / cam[:, 2:] * view.K[0, 0] + view.K[:2, 2]).astype(int)
    inside = np.all((uv >= 0) & (uv < 64), axis=1)
    err = np.abs(other.depth[uv[inside, 1], uv[inside, 0]] - cam[inside, 2])
    assert inside.mean() > 0.5 and np.mean(err < 0.02) > 0.8


@pytest.mark.sim
# ---------------------------------------------------------------------------------------------------------------
# The recorder, end to end
# ---------------------------------------------------------------------------------------------------------------
def test_record_writes_a_lerobot_dataset_that_reads_back(tmp_path: Path, scene: lenv.LiberoScene) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    out = tmp_path / "rec"
    result = run_r2c(
        "libero", "record", "--out", str(out), "--suites", "libero_spatial", "--tasks", "0",
        "--init-states", "0", "--episodes", "1", "--frames", "3", "--size", "64", "64", "--seed", "5", "--quiet",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # no partial folder left behind
    meta = LeRobotDatasetMetadata("local/rec", root=out)
    assert meta.video_keys[:2] == [RGB_KEY, WRIST_KEY] and meta.depth_keys == [DEPTH_KEY]
    assert meta.total_episodes == 1 and meta.total_frames == 3
    ds = LeRobotDataset("local/rec", root=out, video_backend="pyav", depth_output_unit="m")
    item = ds[0]
    assert tuple(item[RGB_KEY].shape) == (3, 64, 64) and tuple(item[WRIST_KEY].shape) == (3, 64, 64)
    assert tuple(item[DEPTH_KEY].shape) == (1, 64, 64) and tuple(item[STATE_KEY].shape) == (9,)
    K = item[K_KEY].numpy().reshape(3, 3)
    assert np.allclose(K, lenv.intrinsics_from_fovy(45.0, 64, 64), atol=1e-4)
    T = item[POSE_KEY].numpy().reshape(4, 4).astype(np.float64)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5) and np.allclose(T[3], [0, 0, 0, 1])
    depth = item[DEPTH_KEY][0].numpy()
    assert depth.min() > 0.3 and depth.max() < 10.0  # metres, not millimetres or buffer values
    # The first frame is the settled initial state: a fresh render of it matches the stored depth to ~1 mm.
    provenance = json.loads((out / PROVENANCE_FILE).read_text())
    episode = provenance["episodes"][0]
    assert (episode["suite"], episode["task_index"], episode["init_state"]) == ("libero_spatial", 0, 0)
    scene.reset(0, seed=episode["motion_seed"])
    fresh = scene.render_rgbd()
    assert np.abs(depth - fresh.depth).max() < 0.003
    assert np.allclose(T, fresh.T_world_cam, atol=1e-5)
    rgb = item[RGB_KEY].permute(1, 2, 0).numpy() * 255
    assert np.abs(rgb - fresh.rgb).mean() < 4  # lossy AV1, but the same picture


def test_example_dataset_is_documented_and_free_of_the_heldout_suite(example_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/libero-mini", root=example_dataset)
    provenance = json.loads((example_dataset / PROVENANCE_FILE).read_text())
    suites = {e["suite"] for e in provenance["episodes"]}
    assert suites <= set(lenv.ALLOWED_SUITES) and len(suites) >= 2
    assert meta.total_episodes == len(provenance["episodes"]) >= 2
    assert {RGB_KEY, WRIST_KEY, DEPTH_KEY, K_KEY, POSE_KEY, STATE_KEY} <= set(meta.features)
    size = sum(p.stat().st_size for p in example_dataset.rglob("*") if p.is_file())
    assert size < 5 * 2**20


# ---------------------------------------------------------------------------------------------------------------
# Shift sets
# ---------------------------------------------------------------------------------------------------------------
def test_camera_families_move_the_camera_as_documented() -> None:
    from r2c.libero import shifts

    T = lenv.look_at(np.array([0.66, 0.0, 1.61]), np.array([-0.22, 0.0, 0.9]))
    target = shifts.table_target(T, 0.9)
    assert target == pytest.approx([-0.22, 0.0, 0.9], abs=1e-9)
    rng = np.random.default_rng(0)
    for d in (0.1, 0.5, 0.9):
        moved, direction = shifts.shifted_pose(T, target, d, rng, 0.9)
        assert np.linalg.norm(direction) == pytest.approx(1.0)
        assert np.linalg.norm(moved[:3, 3] - T[:3, 3]) == pytest.approx(d)
        assert np.allclose(shifts.table_target(moved, 0.9), target, atol=1e-9)  # aimed back at the table centre
        assert abs(moved[2, 0]) < 1e-12  # no roll
    pivot = np.array(shifts.LIBERO_PLUS_PIVOT)
    orbit = shifts.orbit_pose(T, 30.0, 0.0, pivot)
    assert orbit[2, 3] == pytest.approx(T[2, 3]) and np.linalg.norm(orbit[:2, 3]) == pytest.approx(0.66)
    assert np.arctan2(orbit[1, 3], orbit[0, 3]) == pytest.approx(np.radians(30))
    assert shifts.orbit_pose(T, 0.0, 15.0, pivot)[2, 3] > T[2, 3]  # elevation raises the camera
    far = shifts.distance_pose(T, 1.5, pivot)
    assert np.allclose(far[:3, 3] - pivot, 1.5 * (T[:3, 3] - pivot)) and np.allclose(far[:3, :3], T[:3, :3])
    turned = shifts.yawpitch_pose(T, 10.0, -4.0)
    assert np.allclose(turned[:3, 3], T[:3, 3])
    angle = np.degrees(np.linalg.norm(lenv.rotation_log(turned[:3, :3] @ T[:3, :3].T)))
    assert 10.0 < angle < 14.0


def test_blocked_or_outside_views_are_rejected() -> None:
    from r2c.libero.shifts import view_is_usable

    depth = np.full((40, 40), 1.2, dtype=np.float32)
    assert view_is_usable(depth, 1.1)
    near = depth.copy()
    near[:10] = 0.05  # the camera is inside a wall
    assert not view_is_usable(near, 1.1)
    blocked = depth.copy()
    blocked[10:30, 10:30] = 0.3  # something large right in front of the camera
    assert not view_is_usable(blocked, 1.1)
    void = depth.copy()
    void[:5] = 500.0  # the far plane: looking out of the room
    assert not view_is_usable(void, 1.1)


def test_depth_png_keeps_millimetres(tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import read_depth_png
    from r2c.libero.shifts import encode_depth_png

    depth = np.array([[0.5004, 1.23449, 0.0, np.nan], [70.0, -1.0, 3.0, 0.0021]], dtype=np.float32)
    (tmp_path / "d.png").write_bytes(encode_depth_png(depth))
    back = read_depth_png(tmp_path / "d.png")
    valid = np.isfinite(depth) & (depth > 0) & (depth < 65.5)
    assert np.abs(back[valid] - depth[valid]).max() <= 0.0005 + 1e-6
    assert np.all(back[~valid] == 0)


def test_shiftset_reader_needs_no_simulator_or_torch() -> None:
    code = (
        "import sys, r2c.evaluation.shiftset as s; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('libero', 'mujoco', 'robosuite', 'torch')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.fixture(scope="session")
def shifts_mini(repo_root: Path) -> Path:
    path = repo_root / "datasets" / "examples" / "shifts-mini"
    if not (path / "manifest.json").is_file():
        pytest.fail(f"the bundled shift set is missing at {path}")
    return path


def test_bundled_shift_set_reads_and_reprojects_onto_the_nominal_view(shifts_mini: Path, example_dataset: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime import reproject

    shift_set = ShiftSet(shifts_mini)
    assert len(shift_set) >= 10 and shift_set.size == (128, 128)
    assert set(shift_set.families) == {"shift", "orbit", "distance", "yawpitch"}
    wanted = {0.0, 0.1, 0.3, 0.5, 0.9}
    assert wanted <= set(ShiftSet(shifts_mini, family="shift").displacements)
    # Its scenes are not in the example recording (different initial states).
    recorded = json.loads((example_dataset / PROVENANCE_FILE).read_text())["episodes"]
    used = {(e["suite"], e["task_index"], e["init_state"]) for e in recorded}
    assert not used & {(s["suite"], s["task_index"], s["init_state"]) for s in shift_set.scenes.values()}
    for item in ShiftSet(shifts_mini, family="shift", displacements=[0.0, 0.1]):
        assert item.nominal_rgb.shape == item.shifted_rgb.shape == (128, 128, 3)
        assert item.depth.dtype == np.float32 and 0.3 < np.median(item.depth) < 5.0
        assert np.allclose(item.K_src, item.K_dst)
        R = item.T_dst_src[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.norm(item.T_dst_src[:3, 3]) == pytest.approx(item.displacement, abs=1e-6)
        if item.displacement == 0.0:
            assert np.allclose(item.T_dst_src, np.eye(4)) and np.array_equal(item.shifted_rgb, item.nominal_rgb)
            continue
        out = reproject(item.shifted_rgb, item.depth, item.K_src, item.K_dst, item.T_dst_src, (128, 128))
        err = np.abs(out.depth - item.nominal_depth)[out.valid]
        assert out.valid.mean() > 0.5 and np.median(err) < 0.005  # points land where the nominal depth says


def test_shiftset_refuses_other_folders(tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    with pytest.raises(R2CError, match="not a shift set"):
        ShiftSet(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(R2CError, match="version"):
        ShiftSet(tmp_path)


@pytest.mark.sim
def test_shifts_command_writes_a_consistent_set(tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    out = tmp_path / "set"
    result = run_r2c(
        "libero", "shifts", "--out", str(out), "--suites", "libero_goal", "--tasks", "2", "--init-states", "41",
        "--displacements", "0", "0.2", "--positions", "1", "--families", "shift", "yawpitch", "--size", "48", "48",
        "--arm-steps", "4", "--quiet",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert [it["id"] for it in manifest["items"]] == ["shift_0.0m_p0", "shift_0.2m_p0", "yawpitch_p0"]
    scene = manifest["scenes"][0]
    T_nom = np.asarray(scene["T_world_cam"])
    for meta in manifest["items"]:
        T = np.asarray(meta["T_world_cam"])
        assert np.allclose(np.asarray(meta["T_dst_src"]), np.linalg.inv(T_nom) @ T)
    items = list(ShiftSet(out))
    assert items[1].displacement == pytest.approx(0.2) and items[2].displacement == pytest.approx(0.0, abs=1e-9)
    assert items[1].nominal_rgb.shape == (48, 48, 3) and not np.array_equal(items[1].shifted_rgb, items[1].nominal_rgb)
    again = run_r2c("libero", "shifts", "--out", str(out), "--quiet")
    assert again.returncode == 2 and "already exists" in again.stderr
    heldout = run_r2c("libero", "shifts", "--out", str(tmp_path / "h"), "--suites", "libero_90")
    assert heldout.returncode == 2 and "held out" in heldout.stderr and "Traceback" not in heldout.stderr


# ---------------------------------------------------------------------------------------------------------------
# Reference frames of a shift set
# ---------------------------------------------------------------------------------------------------------------
def test_reference_plan_avoids_the_scene_state_and_is_seeded() -> None:
    from r2c.libero.selection import EpisodePlan
    from r2c.libero.shifts import reference_plan

    plan = EpisodePlan("libero_goal", 2, 5, motion_seed=1234)
    refs = reference_plan(plan, 3, range(0, 8))
    assert refs == reference_plan(plan, 3, range(0, 8))  # deterministic from the scene's seed
    states = [s for s, _ in refs]
    assert len(set(states)) == 3 and 5 not in states and all(0 <= s < 8 for s in states)
    assert len({seed for _, seed in refs} | {plan.motion_seed}) == 4  # own arm paths, not the scene's
    assert reference_plan(EpisodePlan("libero_goal", 2, 5, motion_seed=99), 3, range(0, 8)) != refs
    assert reference_plan(plan, 0, [5]) == []
    with pytest.raises(R2CError, match="--references 2 needs 2 initial states"):
        reference_plan(plan, 2, [5, 6])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--references", "-1"], "must not be negative"),
        (["--reference-states", "50"], "out of range"),
        (["--init-states", "41", "--reference-states", "41", "3", "--references", "2"], "needs 2 initial states"),
    ],
)
def test_shifts_bad_reference_flags_are_one_sentence(tmp_path: Path, args: list[str], message: str, capsys) -> None:
    from r2c.cli import main

    assert main(["libero", "shifts", "--out", str(tmp_path / "s"), "--suites", "libero_goal", *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_bundled_shift_set_has_references_of_other_training_states(shifts_mini: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    shift_set = ShiftSet(shifts_mini, family="shift", displacements=[0.0])
    assert shift_set.has_references
    for scene in shift_set.scenes.values():
        states = [ref["init_state"] for ref in scene["references"]]
        assert len(states) == 2 and all(0 <= s <= 39 for s in states) and scene["init_state"] not in states
    by_scene = {item.scene: item for item in shift_set}
    assert len(by_scene) == 2
    for item in by_scene.values():
        assert [r.shape for r in item.references] == [(128, 128, 3)] * 2
        # Objects and arm are elsewhere: a clear share of pixels differs from G0, but most of the scene is alike.
        differs = np.abs(item.references[0].astype(int) - item.nominal_rgb.astype(int)).max(-1) > 25
        assert 0.03 < differs.mean() < 0.5
        other = next(o for o in by_scene.values() if o is not item)
        assert np.array_equal(item.unrelated_reference, other.references[0])


@pytest.mark.sim
def test_shifts_command_renders_references(tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    out = tmp_path / "set"
    result = run_r2c(
        "libero", "shifts", "--out", str(out), "--suites", "libero_goal", "--tasks", "2", "--init-states", "41",
        "--displacements", "0", "--positions", "1", "--size", "48", "48", "--arm-steps", "4",
        "--references", "2", "--reference-states", "41", "3", "7", "--quiet",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    scene = json.loads((out / "manifest.json").read_text())["scenes"][0]
    assert [r["file"] for r in scene["references"]] == ["reference_0_rgb.png", "reference_1_rgb.png"]
    assert sorted(r["init_state"] for r in scene["references"]) == [3, 7]  # never the scene's own state 41
    item = ShiftSet(out)[0]
    assert [r.shape for r in item.references] == [(48, 48, 3)] * 2 and item.unrelated_reference is None
    assert not np.array_equal(item.references[0], item.nominal_rgb)
    assert not np.array_equal(item.references[0], item.references[1])


@pytest.mark.sim
def test_reference_fixtures_scene_keeps_the_scene_workspace(tmp_path: Path) -> None:
    from r2c.evaluation.shiftset import ShiftSet

    common = [
        "--suites", "libero_goal", "--tasks", "8", "--init-states", "41", "--displacements", "0", "0.3",
        "--positions", "1", "--size", "64", "64", "--arm-steps", "0", "--references", "1",
        "--reference-states", "3", "--seed", "5", "--quiet",
    ]  # fmt: skip
    own, same = tmp_path / "own", tmp_path / "same"
    for out, extra in ((own, []), (same, ["--reference-fixtures", "scene"])):
        result = run_r2c("libero", "shifts", "--out", str(out), *common, *extra)
        assert result.returncode == 0, result.stderr[-2000:]
    m_own, m_same = (json.loads((p / "manifest.json").read_text()) for p in (own, same))
    assert "reference_fixtures" not in m_own and m_same["reference_fixtures"] == "scene"
    ref_own, ref_same = m_own["scenes"][0]["references"][0], m_same["scenes"][0]["references"][0]
    assert "build_seed" not in ref_own and ref_same["build_seed"] == m_same["scenes"][0]["seed"]
    assert ref_same["seed"] == ref_own["seed"] and ref_same["init_state"] == ref_own["init_state"] == 3
    a, b = ShiftSet(own), ShiftSet(same)
    for x, y in zip(a, b, strict=True):  # the views do not change, only where the references' fixtures stand
        assert np.array_equal(x.shifted_rgb, y.shifted_rgb) and np.array_equal(x.nominal_rgb, y.nominal_rgb)
    nominal = a[0].nominal_rgb.astype(int)

    def agree(ref: np.ndarray) -> float:
        return float(np.mean(np.abs(ref.astype(int) - nominal).max(-1) <= 8))

    # With the scene's fixtures the reference (another initial state, arm at home) shows more of G0 exactly.
    assert agree(b[0].references[0]) > agree(a[0].references[0])
