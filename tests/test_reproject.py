"""r2c.runtime.reproject against scenes whose images at both poses are computed analytically here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from r2c.errors import R2CError
from r2c.runtime import Reprojection, reproject


def intrinsics(f: float, h: int, w: int) -> np.ndarray:
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def pose(rotation_deg: tuple[float, float, float] = (0, 0, 0), t: tuple[float, float, float] = (0, 0, 0)):
    rx, ry, rz = np.deg2rad(rotation_deg)
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    r = (
        np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        @ np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    )
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


def coord_image(h: int, w: int) -> np.ndarray:
    """Colour that encodes the source pixel: R = column, G = row (both < 256), B = 255."""
    v, u = np.mgrid[0:h, 0:w]
    return np.stack([u, v, np.full_like(u, 255)], axis=-1).astype(np.uint8)


def dst_rays(k: np.ndarray, h: int, w: int) -> np.ndarray:
    """(h, w, 3) unnormalised rays K^-1 [u, v, 1] of the destination pixels."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(k).T


def plane_truth(k_src, k_dst, t_dst_src, z0: float, src_hw, dst_hw):
    """Exact destination depth and continuous source pixel of the plane z_src = z0 seen from the destination.

    A destination ray r (dst coordinates) hits the plane at s r with (R^T (s r - t))_z = z0.
    Returns depth (inf where the ray misses or the hit is outside the source image), src_u, src_v.
    """
    rot, t = t_dst_src[:3, :3], t_dst_src[:3, 3]
    rays = dst_rays(k_dst, *dst_hw)
    rz = rays @ rot[:, 2]  # (R^T r)_z
    s = (z0 + t @ rot[:, 2]) / rz
    x_dst = rays * s[..., None]
    x_src = (x_dst - t) @ rot  # R^T (x - t), row-vector form
    uvw = x_src @ k_src.T
    su, sv = uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2]
    depth = x_dst[..., 2]
    inside = (s > 0) & (su > -0.5) & (su < src_hw[1] - 0.5) & (sv > -0.5) & (sv < src_hw[0] - 0.5)
    return np.where(inside, depth, np.inf), su, sv


# ----------------------------------------------------------------------------------------------- identity


@pytest.mark.parametrize(("h", "w"), [(37, 53), (120, 300)])
def test_identity_returns_the_input_exactly(h: int, w: int) -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 4.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.1] = 0  # sensor dropouts
    ok = depth > 0
    k = intrinsics(60.0, h, w)
    raw = reproject(rgb, depth, k, k, np.eye(4), (h, w), max_gap=0)
    assert isinstance(raw, Reprojection)
    assert raw.image.dtype == np.uint8 and raw.image.shape == (h, w, 3)
    assert raw.depth.dtype == np.float32 and raw.valid.dtype == bool and raw.filled.dtype == bool
    np.testing.assert_array_equal(raw.valid, ok)
    np.testing.assert_array_equal(raw.depth, depth)
    np.testing.assert_array_equal(raw.image[ok], rgb[ok])
    assert not raw.image[~ok].any() and not raw.filled.any()
    # With crack closing the valid input is still returned exactly; only dropouts may be bridged.
    out = reproject(rgb, depth, k, k, np.eye(4), (h, w))
    assert out.valid[ok].all() and not out.filled[ok].any()
    np.testing.assert_array_equal(out.depth[ok], depth[ok])
    np.testing.assert_array_equal(out.image[ok], rgb[ok])
    assert (out.filled == (out.valid & ~ok)).all()


# ----------------------------------------------------------------------------------------------- geometry


@pytest.mark.parametrize(
    ("rotation", "translation"),
    [((0, 0, 0), (0.05, -0.03, 0.0)), ((4, -6, 3), (0.08, 0.02, -0.05)), ((-3, 8, 0), (-0.1, 0.0, 0.1))],
)
def test_plane_matches_the_analytic_view(rotation, translation) -> None:
    h, w = 120, 160
    k_src, k_dst = intrinsics(140.0, h, w), intrinsics(120.0, 100, 150)
    t = pose(rotation, translation)
    z0 = 1.5
    out = reproject(coord_image(h, w), np.full((h, w), z0, np.float32), k_src, k_dst, t, (100, 150))
    true_depth, su, sv = plane_truth(k_src, k_dst, t, z0, (h, w), (100, 150))
    seen = np.isfinite(true_depth)
    # Away from the edge of the source footprint every pixel is rendered, at the analytic depth.
    interior = seen & (su > 1.5) & (su < w - 2.5) & (sv > 1.5) & (sv < h - 2.5)
    assert out.valid[interior].all()
    # Nothing outside the analytic footprint (a pixel's centre may miss the plane while a point lands in it).
    near_seen = cv2.dilate(seen.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert not out.valid[~near_seen].any()
    np.testing.assert_allclose(out.depth[interior], true_depth[interior], rtol=0.031)  # crack fill: <= tolerance
    # The colour names the source pixel that was drawn: it is the one the analytic ray hits (nearest-pixel
    # splat: within a pixel; crack closing copies a neighbour: within two), and a splatted pixel holds exactly
    # that source point's depth in the destination camera (equation 1, computed here in float64).
    got_u, got_v = out.image[..., 0].astype(float), out.image[..., 1].astype(float)
    splatted = interior & ~out.filled
    x_src = z0 * np.stack([got_u, got_v, np.ones_like(got_u)], -1) @ np.linalg.inv(k_src).T
    point_depth = (x_src @ t[:3, :3].T + t[:3, 3])[..., 2]
    np.testing.assert_allclose(out.depth[splatted], point_depth[splatted], rtol=1e-5)
    err = np.hypot(got_u - su, got_v - sv)
    assert err[splatted].max() < 1.0
    assert err[interior].max() < 2.5


def test_magnifying_view_cracks_are_closed() -> None:
    """The destination moves 0.6 m towards a plane at 1.5 m: 1.7x magnification, a 1-pixel splat cracks."""
    h = w = 96
    k = intrinsics(90.0, h, w)
    t = pose((0, 3, 0), (0.0, 0.0, -0.6))
    depth = np.full((h, w), 1.5, np.float32)
    true_depth, su, sv = plane_truth(k, k, t, 1.5, (h, w), (h, w))
    interior = np.isfinite(true_depth) & (su > 1.5) & (su < w - 2.5) & (sv > 1.5) & (sv < h - 2.5)
    raw = reproject(coord_image(h, w), depth, k, k, t, (h, w), max_gap=0)
    closed = reproject(coord_image(h, w), depth, k, k, t, (h, w))
    assert (~raw.valid[interior]).mean() > 0.3  # the problem is real
    edge = np.zeros((h, w), bool)
    edge[[0, -1]], edge[:, [0, -1]] = True, True
    assert closed.valid[interior & ~edge].all()  # and gone (the outermost image row/column may keep a few)
    assert closed.valid[interior].mean() > 0.998
    drawn = interior & closed.valid
    np.testing.assert_allclose(closed.depth[drawn], true_depth[drawn], rtol=0.031)
    err = np.hypot(closed.image[..., 0] - su, closed.image[..., 1] - sv)
    assert err[drawn].max() < 2.5


def box_scene(h: int, w: int):
    """Background plane at 2 m, a fronto-parallel square at 1 m covering source pixels [40, 80) x [50, 100)."""
    depth = np.full((h, w), 2.0, np.float32)
    depth[40:80, 50:100] = 1.0
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 2] = 50  # background blue
    rgb[40:80, 50:100] = (255, 0, 0)  # box red
    return rgb, depth


def box_truth(k, t_x: float, t_z: float, h: int, w: int):
    """Destination (translated by (t_x, 0, t_z), no rotation) depth: box, background, or disoccluded (nan)."""
    rays = dst_rays(k, h, w)
    truth = np.full((h, w), np.nan)
    # Box face: z_src = 1 -> z_dst = 1 + t_z; source pixel of the hit must be inside the box's source square.
    for z_src, box in ((2.0, False), (1.0, True)):
        z_dst = z_src + t_z
        x_src = rays * z_dst - np.array([t_x, 0.0, t_z])
        uvw = x_src @ k.T
        su, sv = uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2]
        in_src = (su > -0.5) & (su < w - 0.5) & (sv > -0.5) & (sv < h - 0.5)
        in_box = (su >= 49.5) & (su < 99.5) & (sv >= 39.5) & (sv < 79.5)
        if box:
            truth[in_box] = z_dst
        else:
            # The background is visible in the destination where the box is not in front of it, and known
            # only where the source saw it (not hidden behind the box there).
            truth[np.isnan(truth) & in_src & ~in_box] = z_dst
    box_ray = np.isclose(truth, 1.0 + t_z)
    return truth, box_ray


@pytest.mark.parametrize(("t_x", "t_z"), [(0.12, 0.0), (-0.12, 0.0), (0.08, -0.4)])
def test_box_occludes_disoccludes_and_never_smears(t_x: float, t_z: float) -> None:
    h, w = 120, 150
    k = intrinsics(100.0, h, w)
    rgb, depth = box_scene(h, w)
    out = reproject(rgb, depth, k, k, pose(t=(t_x, 0.0, t_z)), (h, w))
    truth, box = box_truth(k, t_x, t_z, h, w)
    # One-pixel band around the true silhouette where nearest-pixel rounding may go either way.
    box8 = box.astype(np.uint8)
    band = (cv2.dilate(box8, np.ones((3, 3), np.uint8)) - cv2.erode(box8, np.ones((3, 3), np.uint8))) > 0
    border = np.zeros((h, w), bool)
    border[:3], border[-3:], border[:, :3], border[:, -3:] = True, True, True, True
    check = ~band & ~border
    fg = out.valid & np.isclose(out.depth, 1.0 + t_z, rtol=0.031)
    # The box is drawn where it truly is, in red, and nowhere else (no smear into background or holes).
    assert fg[box & check].all()
    assert (out.image[box & check] == (255, 0, 0)).all()
    assert not fg[~box & check].any()
    # Background that the source saw is drawn at its depth; disoccluded pixels stay holes.
    seen_bg = ~box & np.isfinite(truth) & check
    assert out.valid[seen_bg].mean() > 0.99
    np.testing.assert_allclose(out.depth[seen_bg & out.valid], truth[seen_bg & out.valid], rtol=0.031)
    disoccluded = np.isnan(truth) & check
    if t_z == 0.0:
        assert disoccluded.sum() > 100  # the scene really has a disocclusion strip
    assert not out.valid[disoccluded].any()


# ----------------------------------------------------------------------------------------------- z-buffer


@pytest.mark.parametrize("baseline", [0.1, -0.1])
@pytest.mark.parametrize("max_gap", [0, 2])
def test_nearest_surface_wins_whatever_the_order(baseline: float, max_gap: int) -> None:
    """Destination = source moved by -baseline along x: a point at depth z shifts by f * baseline / z pixels.

    In each row a near point (z = 0.5, shift 20) and a far point (z = 1, shift 10) land on the same pixel; with
    a positive baseline the near one comes first in memory, with a negative one it comes last.
    """
    h, w, f = 8, 64, 100.0
    k = intrinsics(f, h, w)
    depth = np.zeros((h, w), np.float32)
    rgb = np.zeros((h, w, 3), np.uint8)
    s = 1 if baseline > 0 else -1
    near_u, far_u = (10, 20) if s > 0 else (50, 40)
    target = near_u + s * 20
    assert far_u + s * 10 == target
    depth[:, near_u], rgb[:, near_u] = 0.5, (200, 10, 10)
    depth[:, far_u], rgb[:, far_u] = 1.0, (10, 10, 200)
    out = reproject(rgb, depth, k, k, pose(t=(baseline, 0.0, 0.0)), (h, w), max_gap=max_gap)
    np.testing.assert_allclose(out.depth[:, target], 0.5, rtol=1e-6)
    assert (out.image[:, target] == (200, 10, 10)).all()
    assert out.valid.sum() == h  # the far point is hidden, nothing else drawn


def test_crack_closing_hides_background_seen_through_a_magnified_surface() -> None:
    """Moving towards the box magnifies it 1.7x; background points land in its cracks and must not show."""
    h, w = 120, 150
    k = intrinsics(100.0, h, w)
    rgb, depth = box_scene(h, w)
    out = reproject(rgb, depth, k, k, pose(t=(0.0, 0.0, -0.4)), (h, w))
    raw = reproject(rgb, depth, k, k, pose(t=(0.0, 0.0, -0.4)), (h, w), max_gap=0)
    _, box = box_truth(k, 0.0, -0.4, h, w)
    inner = cv2.erode(box.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert (raw.valid[inner] & (raw.depth[inner] > 1.2)).any()  # background leaked through the cracks
    np.testing.assert_allclose(out.depth[inner], 0.6, rtol=0.031)
    assert (out.image[inner] == (255, 0, 0)).all()


# ----------------------------------------------------------------------------------------------- invalid depth


def test_invalid_depth_is_ignored() -> None:
    rng = np.random.default_rng(1)
    h, w = 40, 50
    k = intrinsics(50.0, h, w)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(1.0, 2.0, (h, w)).astype(np.float32)
    bad = rng.random((h, w)) < 0.3
    codes = np.array([np.nan, np.inf, -np.inf, 0.0, -1.0, -0.5], np.float32)
    noisy = depth.copy()
    noisy[bad] = codes[rng.integers(0, len(codes), bad.sum())]
    # Behind the source by 2 m: a negative depth would land in front of this destination if it were used.
    t = pose((2, -3, 1), (0.02, 0.01, 2.0))
    zeroed = np.where(bad, 0, depth).astype(np.float32)
    a = reproject(rgb, noisy, k, k, t, (h, w))
    b = reproject(rgb, zeroed, k, k, t, (h, w))
    for name in ("image", "valid", "depth", "filled"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    ident = reproject(rgb, noisy, k, k, np.eye(4), (h, w))
    np.testing.assert_array_equal(ident.valid, ~bad)
    assert np.all(ident.depth[bad] == 0) and not ident.image[bad].any()
    assert np.isfinite(ident.depth).all()


def test_all_invalid_gives_an_empty_view() -> None:
    k = intrinsics(30.0, 20, 30)
    out = reproject(np.zeros((20, 30, 3), np.uint8), np.full((20, 30), np.nan, np.float32), k, k, np.eye(4), (10, 12))
    assert out.image.shape == (10, 12, 3) and not out.valid.any() and not out.depth.any()
    assert out.hole_fraction == 1.0


def test_dst_size_is_height_width() -> None:
    k = intrinsics(30.0, 20, 30)
    out = reproject(np.zeros((20, 30, 3), np.uint8), np.ones((20, 30), np.float32), k, k, np.eye(4), (25, 35))
    assert out.image.shape == (25, 35, 3) and out.valid.shape == (25, 35) and out.depth.shape == (25, 35)
    # The same camera renders into the top-left 20 x 30 of a larger canvas; the rest is empty.
    assert out.valid[:20, :30].all() and not out.valid[20:].any() and not out.valid[:, 30:].any()


# ----------------------------------------------------------------------------------------------- reference


@pytest.mark.parametrize("pose_name", ["shift", "closer"])
def test_matches_the_straightforward_numpy_reference(pose_name: str) -> None:
    """The optimised implementation equals the plain numpy one of the benchmark (same algorithm, float64)."""
    from r2c.benchmarks.reproject import POSES, reproject_numpy, synthetic_scene

    rgb, depth, k = synthetic_scene(96, 128, seed=3)
    args = (rgb, depth, k, k, POSES[pose_name], (90, 120))
    fast, ref = reproject(*args), reproject_numpy(*args)
    same = np.all(fast.image == ref.image, axis=-1) & (fast.valid == ref.valid)
    assert same.mean() > 0.999  # float32 vs float64 rounding may move a point across a pixel border
    both = fast.valid & ref.valid
    np.testing.assert_allclose(fast.depth[both & same], ref.depth[both & same], rtol=1e-5)


# ----------------------------------------------------------------------------------------------- errors


GOOD = {
    "rgb": np.zeros((6, 8, 3), np.uint8),
    "depth": np.ones((6, 8), np.float32),
    "K_src": intrinsics(10.0, 6, 8),
    "K_dst": intrinsics(10.0, 6, 8),
    "T_dst_src": np.eye(4),
    "dst_size": (6, 8),
}


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("rgb", np.zeros((6, 8, 3), np.float32), "rgb must be a uint8"),
        ("rgb", np.zeros((6, 8), np.uint8), "rgb must be a uint8"),
        ("rgb", [[0]], "rgb must be a uint8"),
        ("depth", np.ones((6, 8), np.uint16), "depth must be a float"),
        ("depth", np.ones((6, 9), np.float32), "must be aligned"),
        ("K_src", np.eye(2), "K_src must be a 3x3"),
        ("K_dst", np.array([[10, 0, 4], [0, -10, 3], [0, 0, 1.0]]), "K_dst must be a pinhole"),
        ("K_src", np.full((3, 3), np.nan), "NaN or infinite"),
        ("T_dst_src", np.eye(3), "T_dst_src must be a 4x4"),
        ("T_dst_src", np.diag([2.0, 1, 1, 1]), "rigid"),
        ("T_dst_src", np.diag([-1.0, 1, 1, 1]), "reflection"),
        ("dst_size", (6,), r"dst_size must be \(height, width\)"),
        ("dst_size", (0, 8), r"dst_size must be \(height, width\)"),
        ("dst_size", (6.5, 8), r"dst_size must be \(height, width\)"),
        ("dst_size", "6x8", r"dst_size must be \(height, width\)"),
    ],
)
def test_bad_input_raises_one_clear_error(field: str, value: object, message: str) -> None:
    args = dict(GOOD, **{field: value})
    with pytest.raises(R2CError, match=message):
        reproject(**args)


def test_bad_options_raise() -> None:
    with pytest.raises(R2CError, match="max_gap"):
        reproject(**GOOD, max_gap=-1)
    with pytest.raises(R2CError, match="depth_tolerance"):
        reproject(**GOOD, depth_tolerance=0.0)


def test_depth_with_channel_axis_and_float64_is_accepted() -> None:
    out = reproject(**dict(GOOD, depth=np.ones((6, 8, 1), np.float64)))
    assert out.valid.all()


@pytest.mark.parametrize("hw", [(0, 0), (0, 8), (6, 0)])
def test_empty_source_image_is_one_clear_error(hw: tuple[int, int]) -> None:
    with pytest.raises(R2CError, match=r"rgb is empty \(\d+x\d+\)"):
        reproject(**dict(GOOD, rgb=np.zeros((*hw, 3), np.uint8), depth=np.ones(hw, np.float32)))


def test_millimetre_depth_passed_as_metres_warns(recwarn) -> None:
    from r2c.runtime.reproject import DepthUnitWarning

    reproject(**dict(GOOD, depth=np.full((6, 8), 1.5, np.float32)))  # metres: quiet
    reproject(**dict(GOOD, depth=np.full((6, 8), np.inf, np.float32)))  # nothing valid: quiet
    assert not [w for w in recwarn if issubclass(w.category, DepthUnitWarning)]
    with pytest.warns(DepthUnitWarning, match="beyond 20 m.*metres"):
        reproject(**dict(GOOD, depth=np.full((6, 8), 1500.0, np.float32)))  # millimetres


# ----------------------------------------------------------------------------------------------- visibility


def test_visibility_check_drops_what_an_unseen_surface_hides() -> None:
    # Rendered LIBERO views (shifts-mini): where the z-buffer shows a surface behind the one G0 sees (the
    # moved camera never saw the nearer one), the check must find it; a camera that did not move, or only
    # turned about its centre, sees along its own rays and loses nothing.
    from pathlib import Path

    from r2c.evaluation.shiftset import ShiftSet

    shifts = ShiftSet(Path(__file__).resolve().parents[1] / "datasets" / "examples" / "shifts-mini")
    flagged = flagged_behind = kept = kept_behind = 0
    err_flagged, err_kept = [], []
    for item in shifts:
        size = item.nominal_rgb.shape[:2]
        args = (item.shifted_rgb, item.depth, item.K_src, item.K_dst, item.T_dst_src, size)
        plain, checked = reproject(*args), reproject(*args, visibility_check=True)
        dropped = plain.valid & ~checked.valid
        assert not (checked.valid & ~plain.valid).any()  # the check only removes pixels
        assert (checked.image[dropped] == 0).all() and (checked.depth[dropped] == 0).all()
        if item.family == "yawpitch" or item.displacement == 0.0:
            assert not dropped.any(), item.item
            continue
        if item.family != "shift" or item.displacement < 0.25:
            continue
        behind = (plain.depth > 1.05 * item.nominal_depth) & (item.nominal_depth > 0)
        err = np.abs(plain.image.astype(int) - item.nominal_rgb.astype(int)).mean(axis=2)
        flagged += dropped.sum()
        flagged_behind += (dropped & behind).sum()
        kept += checked.valid.sum()
        kept_behind += (checked.valid & behind).sum()
        err_flagged.append(err[dropped])
        err_kept.append(err[checked.valid])
    assert flagged > 1000
    # Half the dropped pixels show a surface behind G0's (the rest lie in the same unseen space), against a
    # few percent of the kept ones; and what is dropped is far more wrong than what is kept.
    assert flagged_behind / flagged > 0.4 and kept_behind / kept < 0.1
    assert np.concatenate(err_flagged).mean() > 2 * np.concatenate(err_kept).mean()


def test_parallel_rerender_is_the_serial_one() -> None:
    # The visibility check on a worker thread beside the sub-pixel colour (RestorePipeline's default), and the
    # serial path, must both give the definition's bytes: drop the hidden pixels, then resample the rest.
    from pathlib import Path

    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime.resample import resample_colours

    shifts = ShiftSet(Path(__file__).resolve().parents[1] / "datasets" / "examples" / "shifts-mini", family="shift")
    hidden = 0
    for item in shifts:
        args = (item.shifted_rgb, item.depth, item.K_src, item.K_dst, item.T_dst_src, item.nominal_rgb.shape[:2])
        want = reproject(*args, visibility_check=True)  # nearest colours, hidden pixels dropped
        image = want.image.copy()
        resample_colours(image, want.valid, want.depth, item.shifted_rgb, item.depth, item.K_src, item.K_dst,
                         item.T_dst_src, 0.03)  # fmt: skip
        opts = {"visibility_check": True, "interpolation": "bilinear"}
        for got in (reproject(*args, **opts), reproject(*args, **opts, parallel=True)):
            np.testing.assert_array_equal(got.image, image, err_msg=item.item)
            for name in ("valid", "depth", "filled"):
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=f"{item.item} {name}")
        hidden += int((reproject(*args).valid & ~want.valid).sum())
    assert hidden > 1000


def _occlusion_one_by_one(depth_src, K_src, depth_dst, valid_dst, K_dst, T_dst_src, tol=0.03):
    """The visibility test written out per pixel and per fraction, as its docstring states it."""
    T = np.linalg.inv(T_dst_src)
    seen = np.where(np.isfinite(depth_src) & (depth_src > 0), depth_src, 0.0)
    hs, ws = depth_src.shape
    out = np.zeros(valid_dst.shape, bool)
    for v, u in zip(*np.nonzero(valid_dst), strict=True):
        ray = np.linalg.inv(K_dst) @ (u, v, 1.0) * depth_dst[v, u]
        for s in (0.5, 0.7, 0.85, 0.93):
            q = T[:3, :3] @ (s * ray) + T[:3, 3]
            if q[2] <= 1e-3:
                continue  # behind the moved camera: out of its view, empty
            x = K_src @ (q / q[2])
            c, r = int(np.rint(x[0])), int(np.rint(x[1]))
            if not (0 <= c < ws and 0 <= r < hs):
                continue
            around = seen[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].max()  # the farthest surface within a pixel
            out[v, u] |= around > 0 and q[2] > around * (1 + tol)
    return out


@pytest.mark.parametrize(
    "move", [((0, 10, 0), (0.3, 0.0, -0.3)), ((0, 25, 0), (0.45, 0.0, 0.1)), ((0, -15, 0), (-0.3, 0.05, 0.7))]
)
def test_visibility_check_matches_the_test_done_pixel_by_pixel(move) -> None:
    # A box before a wall seen by a camera moved back, round the scene, and forward into it (some lines of
    # sight then pass behind the moved camera, many leave its image): the vectorised check must flag exactly the
    # pixels the per-pixel test flags.
    from r2c.runtime.visibility import unseen_occlusion

    h, w = 24, 32
    k = intrinsics(30.0, h, w)
    depth_src = np.full((h, w), 2.0, np.float32)
    depth_src[8:16, 10:20] = 1.4
    depth_src[0, :5] = np.nan
    depth_src[3, 3] = -1.0
    rng = np.random.default_rng(3)
    depth_dst = (1.2 + 1.5 * rng.random((h, w))).astype(np.float32)
    valid = rng.random((h, w)) > 0.2
    T = pose(*move)
    got = unseen_occlusion(depth_src, k, depth_dst, valid, k, T)
    want = _occlusion_one_by_one(depth_src, k, depth_dst, valid, k, T)
    assert want.any()
    assert np.array_equal(got, want)


# ----------------------------------------------------------------------------------------------- interpolation


def texture_at(u: np.ndarray, v: np.ndarray, period: float = 9.3) -> np.ndarray:
    """float (..., 3) sinusoidal texture at continuous pixel positions, varying over a few pixels so that half a
    pixel of offset shows."""
    r = 127.5 + 120 * np.sin(2 * np.pi * u / period)
    g = 127.5 + 120 * np.sin(2 * np.pi * v / (period * 1.3))
    b = 127.5 + 120 * np.sin(2 * np.pi * (u + v) / (period * 1.7))
    return np.stack([r, g, b], -1)


def smooth_texture(h: int, w: int) -> np.ndarray:
    """uint8 (h, w, 3): :func:`texture_at` at the pixel centres."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return texture_at(u, v).round().astype(np.uint8)


@pytest.mark.parametrize("t", [(0.013, 0.007, 0.0), (0.021, -0.004, -0.05)])
def test_bilinear_reads_the_surface_point_at_its_subpixel_position(t) -> None:
    # A fronto-parallel textured plane: the true destination colour is the texture at the continuous source
    # position of each destination pixel. The splat is up to half a pixel off (and crack closing copies a
    # neighbour); bilinear reading must be much closer, with the same validity and depth.
    h, w = 60, 80
    k = intrinsics(90.0, h, w)
    tex = smooth_texture(h, w)
    depth = np.ones((h, w), np.float32)
    t_dst_src = pose(t=t)
    near = reproject(tex, depth, k, k, t_dst_src, (h, w))
    bil = reproject(tex, depth, k, k, t_dst_src, (h, w), interpolation="bilinear")
    np.testing.assert_array_equal(near.valid, bil.valid)
    np.testing.assert_array_equal(near.depth, bil.depth)
    _, su, sv = plane_truth(k, k, t_dst_src, 1.0, (h, w), (h, w))
    inner = bil.valid & (su > 1) & (su < w - 2) & (sv > 1) & (sv < h - 2)
    truth = texture_at(su, sv)
    err_near = np.abs(near.image.astype(np.float32) - truth)[inner].mean()
    err_bil = np.abs(bil.image.astype(np.float32) - truth)[inner].mean()
    assert inner.sum() > 0.8 * h * w
    assert err_bil < 0.35 * err_near, (err_bil, err_near)


def test_bilinear_never_mixes_two_surfaces_and_keeps_identity_exact() -> None:
    # A red box in front of a blue wall, seen from a camera moved sideways: every re-rendered colour is one
    # of the two (a sample straddling the silhouette keeps the splat's colour); an unmoved camera gets its input.
    h, w = 120, 150
    k = intrinsics(100.0, h, w)
    rgb, depth = box_scene(h, w)
    out = reproject(rgb, depth, k, k, pose(t=(0.0731, 0.0217, 0.0)), (h, w), interpolation="bilinear")
    colours = {tuple(c) for c in out.image[out.valid].reshape(-1, 3)}
    assert colours <= {tuple(c) for c in rgb.reshape(-1, 3)}
    tex = smooth_texture(h, w)
    same = reproject(tex, depth, k, k, np.eye(4), (h, w), interpolation="bilinear")
    np.testing.assert_array_equal(same.image, tex)


def test_unknown_interpolation_is_one_clear_error() -> None:
    with pytest.raises(R2CError, match="interpolation takes one of nearest, bilinear"):
        reproject(**GOOD, interpolation="cubic")


def test_parallel_rerender_works_in_a_forked_child() -> None:
    # The worker thread does not survive a fork; a child must start its own instead of waiting on the parent's.
    import multiprocessing

    from r2c.benchmarks.reproject import POSES, synthetic_scene

    rgb, depth, k = synthetic_scene(48, 64, seed=1)
    opts = {"visibility_check": True, "interpolation": "bilinear", "parallel": True}
    here = reproject(rgb, depth, k, k, POSES["shift"], (48, 64), **opts)  # starts the parent's worker thread
    with multiprocessing.get_context("fork").Pool(1) as pool:
        there = pool.apply_async(reproject, (rgb, depth, k, k, POSES["shift"], (48, 64)), opts).get(timeout=60)
    np.testing.assert_array_equal(there.image, here.image)
    np.testing.assert_array_equal(there.valid, here.valid)
