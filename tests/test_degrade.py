"""The appendix degradation: forward-splat warp round trip, contour gaps, clusters, severity and determinism."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from lerobot_fixtures import intrinsics, render_frame

from r2c.data.degrade import (
    AppendixConfig,
    contour_gaps,
    degrade_appendix,
    draw_severity,
    pair_rng,
    splat_round_trip,
)
from r2c.data.degrade_geometric import GeometricConfig, degrade_geometric, look_at

SIZE = (128, 128)
ALWAYS_FULL = AppendixConfig(clean_fraction=0.0, light_fraction=0.0)


def _zoom(factor: float, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    cx, cy = (w - 1) / 2, (h - 1) / 2
    return np.array([[factor, 0, cx * (1 - factor)], [0, factor, cy * (1 - factor)], [0, 0, 1.0]])


def test_identity_warp_keeps_every_pixel():
    assert splat_round_trip(np.eye(3), SIZE).all()


def test_zoom_out_cracks_inside_the_frame():
    # The virtual view sees the scene smaller: several G0 pixels share one virtual pixel, so the way back
    # leaves thin cracks all over the frame, not a solid hole.
    valid = splat_round_trip(_zoom(0.7, SIZE), SIZE)
    centre = valid[32:96, 32:96]
    assert 0.3 < 1 - centre.mean() < 0.7
    # Cracks are thin, not holes: every missing pixel touches a valid one (8-neighbourhood).
    near_valid = cv2.dilate(valid.astype(np.uint8), np.ones((3, 3), np.uint8))[32:96, 32:96] > 0
    assert near_valid.all()


def test_zoom_in_loses_the_border_not_the_centre():
    valid = splat_round_trip(_zoom(1.3, SIZE), SIZE)
    assert valid[40:88, 40:88].mean() > 0.97
    assert valid[:8].mean() < 0.05 and valid[:, -8:].mean() < 0.05


def test_inverse_warp_would_not_crack():
    # The reason for the forward splat: an interpolating inverse warp of the same zoom covers every pixel.
    ones = np.ones(SIZE, dtype=np.uint8)
    h, w = SIZE
    there = cv2.warpPerspective(ones, _zoom(0.7, SIZE), (w, h), flags=cv2.INTER_LINEAR)
    back = cv2.warpPerspective(there, np.linalg.inv(_zoom(0.7, SIZE)), (w, h), flags=cv2.INTER_LINEAR)
    assert back[32:96, 32:96].all()
    assert not splat_round_trip(_zoom(0.7, SIZE), SIZE)[32:96, 32:96].all()


@pytest.mark.parametrize("frame", range(6))
def test_degraded_pixels_are_target_or_black(frame):
    image, _ = render_frame(SIZE, 1, frame)
    result = degrade_appendix(image, pair_rng(3, 1, frame), (0.3, 1.0))
    assert result.mask.dtype == bool and result.mask.shape == SIZE
    assert (result.image[result.mask] == 0).all()
    np.testing.assert_array_equal(result.image[~result.mask], image[~result.mask])
    assert result.params["missing_fraction"] == pytest.approx(result.mask.mean(), abs=1e-6)
    json.dumps(result.params)  # every drawn parameter is recordable


def test_same_seed_same_pair_other_frame_other_pair():
    image, _ = render_frame(SIZE, 0, 0)
    a = degrade_appendix(image, pair_rng(0, 2, 5), (0.5, 1.0), ALWAYS_FULL)
    b = degrade_appendix(image, pair_rng(0, 2, 5), (0.5, 1.0), ALWAYS_FULL)
    c = degrade_appendix(image, pair_rng(0, 2, 6), (0.5, 1.0), ALWAYS_FULL)
    np.testing.assert_array_equal(a.mask, b.mask)
    assert a.params == b.params
    assert (a.mask != c.mask).any()


def test_damage_grows_with_severity():
    image, _ = render_frame(SIZE, 2, 1)

    def mean_missing(s: float) -> float:
        return float(
            np.mean([degrade_appendix(image, pair_rng(0, 0, f), (s, s), ALWAYS_FULL).mask.mean() for f in range(16)])
        )

    low, mid, high = mean_missing(0.15), mean_missing(0.5), mean_missing(0.95)
    assert low < mid < high
    assert high > 2 * low
    assert mean_missing(0.0) == 0.0


def test_gaps_sit_on_contours():
    image, _ = render_frame(SIZE, 0, 2)
    valid = np.ones(SIZE, dtype=bool)
    mask, gaps = contour_gaps(image, valid, np.random.default_rng(0), 1.0, AppendixConfig())
    assert gaps and mask.any()
    edges = cv2.Canny(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), 50, 150) > 0
    for row, col, *_ in gaps:
        assert edges[row, col]
    # Every gap pixel is close to an edge (within a gap's half length plus its offset).
    distance = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, 3)
    assert distance[mask].max() <= 0.5 * AppendixConfig().gap_length[1] * SIZE[0] + 4


def test_share_of_clean_and_light_pairs():
    config = AppendixConfig(clean_fraction=0.2, light_fraction=0.1)
    kinds = [draw_severity(np.random.default_rng(i), (0.5, 1.0), config) for i in range(400)]
    clean = sum(k == "clean" for k, _ in kinds) / len(kinds)
    light = [s for k, s in kinds if k == "light"]
    assert 0.13 < clean < 0.27
    assert light and max(light) <= 1.0 * config.light_scale
    assert all(s == 0.0 for k, s in kinds if k == "clean")
    image, _ = render_frame(SIZE, 0, 0)
    untouched = degrade_appendix(image, np.random.default_rng(0), (0.5, 1.0), AppendixConfig(clean_fraction=1.0))
    assert not untouched.mask.any() and (untouched.image == image).all()


# The geometric degradation (double reprojection through a virtual camera) -------------------------------------
def _scene(size=SIZE, episode=1, frame=3):
    image, depth = render_frame(size, episode, frame)
    return image, depth, intrinsics(size)


def test_look_at_straight_ahead_is_the_identity():
    np.testing.assert_allclose(look_at(np.zeros(3), np.array([0.0, 0.0, 2.0])), np.eye(4), atol=1e-12)
    pose = look_at(np.array([0.3, -0.1, 0.0]), np.array([0.0, 0.0, 1.5]))
    np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-12)
    forward = np.array([0.0, 0.0, 1.5]) - pose[:3, 3]
    np.testing.assert_allclose(pose[:3, 2], forward / np.linalg.norm(forward), atol=1e-12)


def test_geometric_pairs_are_target_or_black_and_grow_with_severity():
    image, depth, k = _scene()
    copies = GeometricConfig(keep_resampling=False)

    def run(s: float, frame: int):
        result = degrade_geometric(image, depth, k, pair_rng(0, 0, frame), (s, s), copies, shares=ALWAYS_FULL)
        assert result is not None and result.params["degradation"] == "geometric"
        assert (result.image[result.mask] == 0).all()
        np.testing.assert_array_equal(result.image[~result.mask], image[~result.mask])
        json.dumps(result.params)
        return result

    assert not run(0.0, 0).mask.any()  # an unmoved virtual camera gives the frame back whole
    means = [np.mean([run(s, f).mask.mean() for f in range(8)]) for s in (0.1, 0.4, 1.0)]
    assert means[0] < means[1] < means[2]
    moved = run(0.6, 2)
    assert moved.params["shift_m"] == pytest.approx(0.6 * GeometricConfig().max_shift_m, rel=1e-6)


def test_geometric_valid_pixels_carry_the_round_trip_by_default():
    # What the runtime's valid pixels carry (nearest-pixel resampling, crack-closing copies), not copies of G0:
    # the same draw differs from the target on some valid pixels, and only there does it differ from the copy.
    image, depth, k = _scene()
    kept = degrade_geometric(image, depth, k, pair_rng(0, 0, 5), (0.6, 0.6), shares=ALWAYS_FULL)
    copied = degrade_geometric(
        image, depth, k, pair_rng(0, 0, 5), (0.6, 0.6), GeometricConfig(keep_resampling=False), shares=ALWAYS_FULL
    )
    assert kept is not None and copied is not None
    np.testing.assert_array_equal(kept.mask, copied.mask)
    valid = ~kept.mask
    changed = (kept.image != image).any(axis=2) & valid
    assert 0 < changed.sum() < 0.2 * valid.sum()
    assert (kept.image[kept.mask] == 0).all()


def test_geometric_bilinear_round_trip_keeps_the_mask_and_is_recorded_only_when_on():
    # Same draw, same holes. A nearest round trip gives most surviving pixels back exactly (each point lands
    # where it came from); the bilinear one reads them at sub-pixel positions in both passes, so they carry the
    # interpolation a runtime re-render has: near the target, rarely equal. The store records the option only
    # when it is not the default, so stores built before it keep their build.json.
    from r2c.data.degrade_geometric import config_record

    image, depth, k = _scene()
    near = degrade_geometric(image, depth, k, pair_rng(0, 0, 5), (0.6, 0.6), shares=ALWAYS_FULL)
    bil = degrade_geometric(
        image, depth, k, pair_rng(0, 0, 5), (0.6, 0.6), GeometricConfig(interpolation="bilinear"),
        shares=ALWAYS_FULL,
    )  # fmt: skip
    assert near is not None and bil is not None
    np.testing.assert_array_equal(near.mask, bil.mask)
    valid = ~bil.mask
    assert (bil.image[valid] != near.image[valid]).any()
    err = lambda im: np.abs(im.astype(int) - image.astype(int))[valid].mean()  # noqa: E731
    exact = lambda im: (im == image).all(axis=2)[valid].mean()  # noqa: E731
    assert exact(near.image) > 0.9 and exact(bil.image) < 0.7
    assert err(near.image) < err(bil.image) < 8
    assert "interpolation" not in config_record(GeometricConfig())
    assert config_record(GeometricConfig(interpolation="bilinear"))["interpolation"] == "bilinear"


def test_geometric_holes_open_at_depth_edges():
    # Away from the image border, what the virtual camera could not see gathers next to depth discontinuities
    # (disocclusions): nearly twice as many holes lie in a band around them as the band's share of the image.
    image, depth, k = _scene()
    edges = cv2.dilate((np.abs(cv2.Laplacian(depth, cv2.CV_32F)) > 0.05).astype(np.uint8), np.ones((15, 15)))
    inner = np.s_[16:-16, 16:-16]
    near, total = 0, 0
    for f in range(8):
        result = degrade_geometric(image, depth, k, pair_rng(1, 0, f), (0.4, 0.4), shares=ALWAYS_FULL)
        holes = result.mask[inner]
        near += int((holes & (edges[inner] > 0)).sum())
        total += int(holes.sum())
    band = float((edges[inner] > 0).mean())
    assert total > 0 and near / total > 1.8 * band


def test_geometric_needs_depth():
    image, depth, k = _scene()
    assert degrade_geometric(image, np.zeros_like(depth), k, pair_rng(0, 0, 0), (0.5, 0.5)) is None


def test_geometric_counts_infinite_depth_as_invalid():
    # +inf (and NaN) is "no surface", as in the runtime: a frame that is mostly inf falls back to the appendix
    # degradation, and a few inf pixels do not drag the scene centre (the virtual camera's aim) to infinity.
    image, depth, k = _scene()
    far = np.full_like(depth, np.inf)
    far[:2] = depth[:2]  # 1.6 % finite: below min_valid_depth (5 %)
    for frame in range(4):
        assert degrade_geometric(image, far, k, pair_rng(0, 0, frame), (0.5, 0.5), shares=ALWAYS_FULL) is None
    holey = depth.copy()
    holey[np.arange(len(depth)) % 3 != 0] = np.inf  # two rows in three: a median over all pixels would be inf
    result = degrade_geometric(image, holey, k, pair_rng(0, 0, 0), (0.5, 0.5), shares=ALWAYS_FULL)
    assert result is not None and np.isfinite(result.params["scene_centre_m"]).all()


# View-dependent shading (r2c.data.view_shading) ---------------------------------------------------------------
def test_view_shading_follows_the_light_at_the_camera():
    from r2c.data.view_shading import ViewShadingConfig, apply_view_shading

    h, w = 48, 64
    k = intrinsics((h, w))
    depth = np.full((h, w), 1.0, np.float32)  # a wall facing the camera
    image = np.full((h, w, 3), 120, np.uint8)
    valid = np.ones((h, w), bool)
    valid[:4] = False
    image[:4] = 0
    no_residual = ViewShadingConfig(residual_std=(0.0, 0.0))
    # A camera at G0's centre lights every surface as G0 did: nothing changes.
    same, _ = apply_view_shading(image, valid, depth, k, np.zeros(3), np.random.default_rng(0), no_residual)
    np.testing.assert_array_equal(same, image)
    # Moved sideways, the light meets the wall more obliquely: darker, more so the farther it moves; holes stay.
    means = []
    for x in (0.3, 0.8):
        out, params = apply_view_shading(image, valid, depth, k, np.array([x, 0.0, 0.0]), np.random.default_rng(0),
                                         no_residual)  # fmt: skip
        assert (out[~valid] == 0).all() and params["ambient"] >= 1.0
        means.append(out[valid].mean())
    assert means[1] < means[0] < 120
    again, _ = apply_view_shading(image, valid, depth, k, np.array([0.3, 0.0, 0.0]), np.random.default_rng(0))
    np.testing.assert_array_equal(
        again, apply_view_shading(image, valid, depth, k, np.array([0.3, 0.0, 0.0]), np.random.default_rng(0))[0]
    )


def test_geometric_view_shading_changes_only_the_valid_colours_and_is_recorded():
    from r2c.data.degrade_geometric import config_record

    image, depth, k = _scene()
    plain = degrade_geometric(image, depth, k, pair_rng(0, 0, 5), (0.8, 0.8), shares=ALWAYS_FULL)
    shaded = degrade_geometric(
        image, depth, k, pair_rng(0, 0, 5), (0.8, 0.8), GeometricConfig(view_shading=1.0), shares=ALWAYS_FULL
    )
    assert plain is not None and shaded is not None
    np.testing.assert_array_equal(plain.mask, shaded.mask)  # same virtual camera, same holes
    assert plain.params["shift_m"] == shaded.params["shift_m"]
    assert "view_shading" not in plain.params and {"ambient", "exponent"} <= set(shaded.params["view_shading"])
    assert (shaded.image[shaded.mask] == 0).all()
    assert (shaded.image[~shaded.mask] != plain.image[~shaded.mask]).any()
    json.dumps(shaded.params)
    assert "view_shading" not in config_record(GeometricConfig())
    assert config_record(GeometricConfig(view_shading=0.5))["view_shading"] == 0.5
