"""The geometric pose path (r2c.runtime.registration): synthetic RGB-D scenes ray-cast with numpy (a textured
table, a wall and boxes), the pose recovered from two references of another moment, refusals where geometry
cannot decide (a featureless plane, a flipped pose), bad input, and the ``r2c pose estimate`` command."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from r2c.cli import main
from r2c.errors import R2CError
from r2c.runtime import PoseEstimator, estimate_pose, pose_error
from r2c.runtime.registration import (
    Agreement,
    RegistrationConfig,
    _kabsch,
    _Tree,
    _VoxelHash,
    agreement,
    backproject,
    clear_match,
    make_cloud,
    nearest_features,
    ransac,
    voxel_downsample,
)

SIZE = (128, 128)
K = np.array([[120.0, 0, 63.5], [0, 120.0, 63.5], [0, 0, 1]])
TARGET = np.array([0.0, 0.0, 0.05])
BOXES = [
    ((0.05, -0.2, 0.0), (0.25, -0.05, 0.12)),
    ((-0.2, 0.1, 0.0), (-0.1, 0.3, 0.25)),
    ((0.15, 0.15, 0.0), (0.3, 0.22, 0.06)),
]


def look_at(eye: object, target: np.ndarray = TARGET) -> np.ndarray:
    """T_cam_world (4x4, OpenCV axes) of a camera at ``eye`` aimed at ``target``, world z up, no roll."""
    eye = np.asarray(eye, float)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def _texture(p: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    freq, phase = rng.uniform(8, 40, (6, 3)), rng.uniform(0, 6.3, 6)
    return sum(np.sin(p @ freq[i] + phase[i]) for i in range(6)) / 6


def render(T_cam_world: np.ndarray, boxes=BOXES, textured: bool = True, wall: bool = True):
    """(uint8 (H, W, 3) RGB, float32 (H, W) z-depth in metres, 0 = nothing hit) of the scene from a camera."""
    h, w = SIZE
    v, u = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R = T_cam_world[:3, :3]
    c = -R.T @ T_cam_world[:3, 3]
    d = rays @ R
    best, label = np.full((h, w), np.inf), np.zeros((h, w), int)

    def hit(t: np.ndarray, lab: int) -> None:
        t = np.where(t > 0, t, np.inf)
        closer = t < best
        best[closer], label[closer] = t[closer], lab

    with np.errstate(divide="ignore", invalid="ignore"):
        hit(-c[2] / d[..., 2], 1)  # the table top z = 0
        if wall:
            hit((-0.7 - c[0]) / d[..., 0], 2)  # a wall behind the table
        for k, (lo, hi) in enumerate(boxes):
            t1, t2 = (np.asarray(lo) - c) / d, (np.asarray(hi) - c) / d
            near, far = np.nanmax(np.minimum(t1, t2), -1), np.nanmin(np.maximum(t1, t2), -1)
            hit(np.where((near <= far) & (near > 0), near, np.inf), 3 + k)
    depth = np.where(np.isfinite(best), best * rays[..., 2], 0).astype(np.float32)
    base = np.array([[0, 0, 0], [0.5, 0.5, 0.5], [0.6, 0.6, 0.65]] + [[0.3 + 0.15 * k, 0.5, 0.7 - 0.1 * k]
                                                                      for k in range(len(boxes))])  # fmt: skip
    colour = base[label]
    if textured:
        p = c + d * np.where(np.isfinite(best), best, 0)[..., None]
        tex = np.zeros((h, w))
        for lab in np.unique(label):
            tex[label == lab] = _texture(p[label == lab], int(lab))
        colour = colour * (1 + 0.5 * tex[..., None])
    return np.clip(colour * 255, 0, 255).astype(np.uint8), depth


T_NOM = look_at([1.0, 0.0, 0.8])
MOVED = [BOXES[0], ((-0.25, 0.05, 0.0), (-0.15, 0.25, 0.25)), BOXES[2]]  # another moment: a box moved


@pytest.fixture(scope="module")
def scene_estimator() -> PoseEstimator:
    refs = [render(T_NOM), render(T_NOM, MOVED)]
    return PoseEstimator([r[0] for r in refs], K, reference_depths=[r[1] for r in refs])


@pytest.mark.parametrize("eye", [[0.75, 0.45, 0.85], [0.45, -0.75, 0.9]])
def test_geometric_pose_recovered(scene_estimator: PoseEstimator, eye: list[float]) -> None:
    T_mov = look_at(eye)
    rgb, depth = render(T_mov)
    est = scene_estimator.estimate(rgb, depth, K)
    rot, trans = pose_error(est.T_dst_src, T_NOM @ np.linalg.inv(T_mov))
    assert est.ok, est.reason
    assert rot < 0.3 and trans < 0.005, (rot, trans, est.reason)
    assert 0.5 <= est.confidence <= 1.0
    assert "appearance" in est.details and not est.details["geometry"]["degenerate"]


def test_featureless_plane_refused() -> None:
    refs = [render(T_NOM, [], textured=False, wall=False)] * 2
    rgb, depth = render(look_at([0.8, 0.35, 0.85]), [], textured=False, wall=False)
    est = estimate_pose(rgb, depth, K, [r[0] for r in refs], K, reference_depths=[r[1] for r in refs])
    assert not est.ok
    assert est.reason.startswith("refused")


def test_flipped_pose_fails_the_colour_check() -> None:
    """A pose turned 180 degrees about the table's normal puts the (symmetric) table where it was but not its
    texture: the depth agrees, the colour does not."""
    ref = render(T_NOM, [], wall=False)
    T_mov = look_at([0.8, 0.35, 0.85])
    rgb, depth = render(T_mov, [], wall=False)
    T_true = T_NOM @ np.linalg.inv(T_mov)
    flip = np.eye(4)
    flip[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.0, np.pi]))[0]  # world yaw by 180 degrees
    T_world_nom = np.linalg.inv(T_NOM)
    T_flip = T_NOM @ flip @ T_world_nom @ T_true
    cfg = RegistrationConfig()
    right = agreement(rgb, depth, K, T_true, [ref[0]], [ref[1]], K, cfg)
    wrong = agreement(rgb, depth, K, T_flip, [ref[0]], [ref[1]], K, cfg)
    assert right.correlation > 0.9 and right.share > cfg.min_share
    assert wrong.depth_share > 0.3  # the plane itself fits ...
    assert wrong.correlation < cfg.min_correlation  # ... its texture does not


def test_neighbours_do_not_depend_on_what_ran_before() -> None:
    # FLANN's randomised trees searched approximately and drew from OpenCV's global RNG: the 3D neighbourhoods were
    # not the nearest points, and a pose estimate depended on what had run before it in the process.
    rng = np.random.default_rng(3)
    pts = rng.random((1500, 3))
    d = ((pts[:, None] - pts[None]) ** 2).sum(-1)
    idx, sqd = _Tree(pts).knn(pts, 24)
    assert np.allclose(sqd, np.sort(d, axis=1)[:, :24], atol=1e-6)  # exact
    centres = rng.random((40, 33))  # FPFH-like: clustered histograms
    feats_a = centres[rng.integers(0, 40, 900)] + 0.02 * rng.random((900, 33))
    feats_b = centres[rng.integers(0, 40, 700)] + 0.02 * rng.random((700, 33))
    first = nearest_features(feats_a, feats_b)
    cv2.randu(np.zeros((8, 8), np.float32), 0, 1)  # other users of OpenCV's global RNG in between
    _Tree(rng.random((500, 3)))
    assert np.array_equal(_Tree(pts).knn(pts, 24)[0], idx)
    assert np.array_equal(nearest_features(feats_a, feats_b), first)
    fd = ((feats_a[:, None] - feats_b[None]) ** 2).sum(-1)
    found = fd[np.arange(len(feats_a)), first]
    assert np.mean(found <= fd.min(axis=1) + 1e-9) >= 0.9


def test_estimate_repeats_whatever_ran_before(scene_estimator: PoseEstimator) -> None:
    rgb, depth = render(look_at([0.6, -0.55, 0.9]))
    first = scene_estimator.estimate(rgb, depth, K)
    scene_estimator.estimate(*render(look_at([0.75, 0.45, 0.85])), K)  # another view in between
    again = scene_estimator.estimate(rgb, depth, K)
    assert first.ok == again.ok and first.reason == again.reason
    assert np.array_equal(first.T_dst_src, again.T_dst_src)


@pytest.mark.parametrize("reach", [1, 2])
def test_voxel_grid_finds_the_nearest_point_within_its_reach(reach: int) -> None:
    # The ICP's neighbour lookup: within `reach` cells of a query's cell it must return the nearest cloud point
    # (the brute-force one), and -1 / inf where no cell there holds one or the query is beyond the grid.
    rng = np.random.default_rng(7)
    pts = voxel_downsample(rng.uniform(0.0, 0.3, (4000, 3)), 0.02)
    grid = _VoxelHash(pts, 0.02)
    # Queries up to a cell beyond the cloud (the grid's margin), on it, and far outside the grid.
    query = np.concatenate([rng.uniform(-0.015, 0.315, (600, 3)), pts[:50] + 0.003, [[5.0, 5.0, 5.0]]])
    idx, sqd = grid.nearest(query, reach=reach)
    cell = np.floor(query / 0.02).astype(int)
    own = np.floor(pts / 0.02).astype(int)
    for q, c, i, d in zip(query, cell, idx, sqd, strict=True):
        near = np.all(np.abs(own - c) <= reach, axis=1)
        if not near.any():
            assert i == -1 and d == np.inf
            continue
        dist = ((pts - q) ** 2).sum(axis=1)
        assert i >= 0 and near[i] and np.isclose(d, dist[near].min(), rtol=0, atol=1e-15)
    assert idx[-1] == -1 and (idx[:-1] >= 0).sum() > 300


def test_ransac_recovers_a_rigid_motion_among_outliers() -> None:
    rng = np.random.default_rng(1)
    src = rng.uniform(-0.5, 0.5, (400, 3))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.2, -0.4, 0.3]))[0]
    T[:3, 3] = (0.3, -0.1, 0.2)
    dst = src @ T[:3, :3].T + T[:3, 3]
    dst[:240] = rng.uniform(-0.5, 0.5, (240, 3))  # 60 % wrong matches
    hyps = ransac(src, dst, np.arange(len(src)), RegistrationConfig(), seed=0)
    rot, trans = pose_error(hyps[0][0], T)
    assert rot < 0.01 and trans < 1e-4
    assert hyps[0][1] >= 160
    assert np.allclose(_kabsch(src[None, 240:], dst[None, 240:])[0], T, atol=1e-9)


def test_features_follow_the_surface_not_the_frame() -> None:
    """FPFH of a cloud and of the same cloud moved rigidly agree (the features are what the global match uses)."""
    _, depth = render(T_NOM)
    pts = backproject(depth, K, 3.0)
    cfg = RegistrationConfig()
    a = make_cloud(pts, cfg)
    R = cv2.Rodrigues(np.array([0.1, 0.5, -0.2]))[0]
    b = make_cloud(pts @ R.T + (0.2, 0.0, 0.5), cfg)
    assert a is not None and b is not None
    # voxels fall differently once moved: compare each point's feature with its moved twin's nearest voxel
    moved = a.points @ R.T + (0.2, 0.0, 0.5)
    idx = _Tree(b.points).knn(moved, 1)[0][:, 0]
    near = np.linalg.norm(b.points[idx] - moved, axis=1) < 0.005
    diff = np.abs(a.features[near] - b.features[idx[near]]).sum(axis=1) / 300.0
    assert near.sum() > 100 and np.median(diff) < 0.25
    v = voxel_downsample(pts, 0.05)
    assert len(v) < len(pts) and np.all(np.isfinite(v))


def test_bad_depth_is_one_sentence(scene_estimator: PoseEstimator) -> None:
    rgb, depth = render(look_at([0.8, 0.35, 0.85]))
    with pytest.raises(R2CError, match="no valid value"):
        scene_estimator.estimate(rgb, np.full_like(depth, np.nan), K)
    refs = [render(T_NOM)[0]] * 2
    with pytest.raises(R2CError, match="one depth map per reference"):
        PoseEstimator(refs, K, reference_depths=[depth])
    with pytest.raises(R2CError, match="of its reference's size"):
        PoseEstimator(refs, K, reference_depths=[depth, depth[:64]])
    with pytest.raises(R2CError, match="no valid value"):
        PoseEstimator(refs, K, reference_depths=[depth, np.zeros_like(depth)])


def _write_view(folder: Path, name: str, rgb: np.ndarray, depth: np.ndarray) -> tuple[Path, Path]:
    cv2.imwrite(str(folder / f"{name}.png"), rgb[:, :, ::-1])
    np.save(folder / f"{name}_depth.npy", depth)
    return folder / f"{name}.png", folder / f"{name}_depth.npy"


def test_pose_estimate_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cams = tmp_path / "cams.json"
    cams.write_text(json.dumps({"K_src": K.tolist(), "K_dst": K.tolist(), "dst_size": list(SIZE)}))
    r0 = _write_view(tmp_path, "ref0", *render(T_NOM))
    r1 = _write_view(tmp_path, "ref1", *render(T_NOM, MOVED))
    T_mov = look_at([0.75, 0.45, 0.85])
    rgb, depth = render(T_mov)
    moved = _write_view(tmp_path, "moved", rgb, depth)
    out = tmp_path / "cal.json"
    argv = [
        "pose",
        "estimate",
        "--rgb",
        str(moved[0]),
        "--depth",
        str(moved[1]),
        "--references",
        str(r0[0]),
        str(r1[0]),
        "--reference-depths",
        str(r0[1]),
        str(r1[1]),
        "--intrinsics",
        str(cams),
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    cal = json.loads(out.read_text())
    rot, trans = pose_error(np.array(cal["T_dst_src"]), T_NOM @ np.linalg.inv(T_mov))
    assert rot < 0.3 and trans < 0.005 and cal["confidence"] >= 0.5
    # refused: a featureless plane; one sentence, non-zero exit, nothing written
    plane = _write_view(tmp_path, "plane", *render(T_NOM, [], textured=False, wall=False))
    flat = _write_view(tmp_path, "flat", *render(T_mov, [], textured=False, wall=False))
    out2 = tmp_path / "cal2.json"
    argv2 = ["pose", "estimate", "--rgb", str(flat[0]), "--depth", str(flat[1]), "--references", str(plane[0]),
             "--reference-depths", str(plane[1]), "--intrinsics", str(cams), "--out", str(out2)]  # fmt: skip
    assert main(argv2) != 0 and not out2.exists()
    assert "refused" in capsys.readouterr().err
    # bad input: a missing file, a NaN-only depth, a depth of another size
    nan = tmp_path / "nan.npy"
    np.save(nan, np.full(SIZE, np.nan, np.float32))
    small = tmp_path / "small.npy"
    np.save(small, np.ones((64, 64), np.float32))
    for swap, needle in (({"--depth": str(tmp_path / "missing.png")}, "does not exist"),
                         ({"--depth": str(nan)}, "no valid value"),
                         ({"--depth": str(small)}, "aligned with the image")):  # fmt: skip
        bad = list(argv)
        for flag, value in swap.items():
            bad[bad.index(flag) + 1] = value
        assert main(bad) != 0
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err


def test_estimated_pose_condition_uses_reference_depths() -> None:
    """The rollout's ``-est`` conditions hand the references' depth to the estimator: the view condition then
    finds the moved camera's pose from the first frame."""
    from r2c.libero.env import RGBD
    from r2c.libero.views import ViewCondition

    refs = [render(T_NOM), render(T_NOM, MOVED)]
    cond = ViewCondition("telea-est", K, SIZE, references=[r[0] for r in refs],
                         reference_depths=[r[1] for r in refs])  # fmt: skip
    T_mov = look_at([0.45, -0.75, 0.9])
    rgb, depth = render(T_mov)
    cond.start(RGBD(rgb, depth, K, np.linalg.inv(T_mov)), T_NOM @ np.linalg.inv(T_mov))
    report = cond.summary()
    assert report["pose_ok"] and report["pose_frame"] == 0
    assert report["rotation_error_deg"] < 0.3 and report["translation_error_m"] < 0.005
    assert cond(RGBD(rgb, depth, K, np.linalg.inv(T_mov))).shape == (*SIZE, 3)


@pytest.mark.slow  # LeRobot's import and depth-video decoding: ~10-30 s here
def test_pose_estimate_command_reads_references_from_a_lerobot_dataset(tmp_path: Path) -> None:
    """``--dataset`` takes the references (RGB, depth, intrinsics) from episodes of a recording: a later frame of
    the same static camera comes out at the identity."""
    pytest.importorskip("lerobot")
    from r2c.data.lerobot_source import open_source, read_depth, read_frames, read_intrinsics

    root = Path(__file__).resolve().parents[1] / "datasets" / "examples" / "libero-mini"
    dataset = open_source(None, root)
    src = dataset.episode_source(0, dataset.resolve_camera("observation.images.agentview"), with_depth=True)
    rgb = next(iter(read_frames(src, [20], None)))[1]
    np.save(tmp_path / "moved.npy", read_depth(src, [20], rgb.shape[:2])[0].astype(np.float32))
    cv2.imwrite(str(tmp_path / "moved.png"), rgb[:, :, ::-1])
    k = read_intrinsics(src, [20])[0].tolist()
    (tmp_path / "cams.json").write_text(json.dumps({"K_src": k, "K_dst": k, "dst_size": list(rgb.shape[:2])}))
    out = tmp_path / "cal.json"
    cams = str(tmp_path / "cams.json")
    argv = ["pose", "estimate", "--rgb", str(tmp_path / "moved.png"), "--depth", str(tmp_path / "moved.npy"),
            "--dataset", str(root), "--episodes", "0", "--intrinsics", cams, "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    rot, trans = pose_error(np.array(json.loads(out.read_text())["T_dst_src"]), np.eye(4))
    assert rot < 0.2 and trans < 0.005
    assert main([*argv[:-6], "--episodes", "99", *argv[-4:]]) != 0  # an episode the dataset does not hold


def _slid(T_true: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``T_true`` with the moved camera slid by (dx, dy) metres along the table (world x, y)."""
    S = np.eye(4)
    S[:3, 3] = [dx, dy, 0.0]
    return T_NOM @ S @ np.linalg.inv(T_NOM) @ T_true


@pytest.fixture(scope="module")
def plane_case() -> tuple[PoseEstimator, np.ndarray, np.ndarray, np.ndarray]:
    ref = render(T_NOM, [], wall=False)
    est = PoseEstimator([ref[0], ref[0]], K, reference_depths=[ref[1], ref[1]])
    T_mov = look_at([0.8, 0.35, 0.85])
    rgb, depth = render(T_mov, [], wall=False)
    return est, rgb, depth, T_NOM @ np.linalg.inv(T_mov)


@pytest.mark.parametrize("slide", [(0.03, 0.0), (0.0, -0.03), (0.02, 0.02)])
def test_texture_pins_what_a_plane_leaves_free(plane_case, slide: tuple[float, float]) -> None:
    """A table alone: the depth fits a pose slid along it as well as the right one; the photometric alignment
    of the planar rescue brings the slid pose back and accepts it."""
    est, rgb, depth, T_true = plane_case
    start = _slid(T_true, *slide)
    assert pose_error(start, T_true)[1] > 0.025
    got = est.planar(rgb, depth, K, [start])
    assert got is not None and got.ok, None if got is None else got.reason
    rot, trans = pose_error(got.T_dst_src, T_true)
    assert rot < 0.2 and trans < 0.002, (rot, trans)
    assert got.details["origin"] == "planar" and got.reason.startswith("accepted (plane + texture)")


def test_planar_rescue_refuses_a_flipped_table(plane_case) -> None:
    """Turned 180 degrees the table's depth agrees but its texture does not: nothing is accepted."""
    est, rgb, depth, T_true = plane_case
    flip = np.eye(4)
    flip[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.0, np.pi]))[0]
    assert est.planar(rgb, depth, K, [T_NOM @ flip @ np.linalg.inv(T_NOM) @ T_true]) is None


def test_planar_rescue_undoes_a_runaway_alignment_of_an_anchored_pose(plane_case, monkeypatch) -> None:
    """On faint grain the photometric alignment can run off even from the right pose. A pose of the global
    match (anchored) is then kept as registered and accepted; an unanchored one gets only the alignment's result.
    The synthetic table's texture keeps the real alignment on course, so the run-off is imposed here."""
    est, rgb, depth, T_true = plane_case
    monkeypatch.setattr(est, "_align", lambda rgb, depth, K_src, T: (_slid(T, 0.05, -0.04), {}))
    got = est.planar(rgb, depth, K, [T_true], [True])
    assert got is not None and got.ok, None if got is None else got.reason
    rot, trans = pose_error(got.T_dst_src, T_true)
    assert rot < 1e-6 and trans < 1e-6
    plain = est.planar(rgb, depth, K, [T_true])
    assert plain is None or pose_error(plain.T_dst_src, T_true)[1] > 0.04


@pytest.mark.parametrize("dx", [0.01, 0.02])
def test_polish_removes_a_slide_and_keeps_a_right_pose(scene_estimator: PoseEstimator, dx: float) -> None:
    T_mov = look_at([0.75, 0.45, 0.85])
    rgb, depth = render(T_mov)
    T_true = T_NOM @ np.linalg.inv(T_mov)
    start = _slid(T_true, dx, 0.0)
    T, record = scene_estimator.polish(rgb, depth, K, start)
    assert record["kept"] and record["score_after"] > record["score_before"]
    # Handed the start's agreement (as the estimator hands the registrar's), the polish decides the same.
    g = scene_estimator.geometry
    known = agreement(rgb, depth, K, start, g.references, g.depths, g.K_dst, g.config)
    T_known, record_known = scene_estimator.polish(rgb, depth, K, start, before=known)
    assert record_known == record and np.array_equal(T_known, T)
    assert pose_error(T, T_true)[1] < 0.001
    # At the right pose the polish finds nothing better: the pose stays as it was.
    T_same, record = scene_estimator.polish(rgb, depth, K, T_true)
    assert not record["kept"] and np.array_equal(T_same, T_true)


def test_a_clear_match_passes_with_little_agreement() -> None:
    """Main thresholds no view can reach stand in for a far move (little of the training view agrees): the
    right pose, on which every start ends with no rival elsewhere, is accepted as a clear match; asking for more
    starts than there are refuses the same view."""
    refs = [render(T_NOM), render(T_NOM, MOVED)]
    T_mov = look_at([0.75, 0.45, 0.85])
    rgb, depth = render(T_mov)
    strict = RegistrationConfig(min_share=0.95)

    def estimate(config: RegistrationConfig):
        est = PoseEstimator([r[0] for r in refs], K, reference_depths=[r[1] for r in refs], registration=config)
        return est.estimate(rgb, depth, K)

    clear = estimate(strict)
    rot, trans = pose_error(clear.T_dst_src, T_NOM @ np.linalg.inv(T_mov))
    assert clear.ok and "a clear match" in clear.reason, clear.reason
    assert rot < 0.3 and trans < 0.005
    assert clear.confidence == 0.5 and clear.details["support"] >= 2 and clear.details["rival"] <= 0.25
    unsupported = estimate(replace(strict, clear_min_support=99))
    assert not unsupported.ok and unsupported.reason.startswith("refused"), unsupported.reason


@pytest.mark.parametrize(
    ("share", "corr", "rival", "support", "clear"),
    [
        (0.06, 0.5, 0.0, 2, True),
        (0.04, 0.9, 0.0, 5, False),  # too little agreeing
        (0.3, 0.4, 0.0, 5, False),  # colour does not correlate
        (0.3, 0.9, 0.5, 5, False),  # a pose elsewhere explains the view half as well
        (0.3, 0.9, 0.0, 1, False),  # only one other start ended there
    ],
)
def test_clear_match_needs_agreement_no_rival_and_support(
    share: float, corr: float, rival: float, support: int, clear: bool
) -> None:
    assert clear_match(Agreement(share, share, corr, 0), rival, support, RegistrationConfig()) is clear
