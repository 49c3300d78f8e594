"""The RGB-D noise model (r2c.data.depth_noise), the runtime's depth cleaning and their uses."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from r2c.data.depth_noise import DepthNoiseConfig, add_depth_noise, noisy_depth
from r2c.errors import R2CError
from r2c.runtime.depth_clean import DepthCleanConfig, clean_depth, fill_small_holes, flying_pixels

OFF = dict(
    sigma_1m=0.0, quant_1m=0.0, flying=0.0, edge_holes=0.0, dark_holes=0.0, bright_holes=0.0, dropout=0.0,
    misregistration=0.0,
)  # fmt: skip


def box_scene(h: int = 96, w: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """A grey wall at 2 m with a brighter box at 1 m in the middle: (rgb uint8, depth float32 metres)."""
    depth = np.full((h, w), 2.0, np.float32)
    rgb = np.full((h, w, 3), 120, np.uint8)
    depth[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4] = 1.0
    rgb[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4] = (200, 60, 60)
    return rgb, depth


def edge_mask(depth: np.ndarray) -> np.ndarray:
    import cv2

    k = np.ones((3, 3), np.uint8)
    return cv2.dilate(depth, k) > 1.05 * cv2.erode(depth, k)


def test_severity_zero_is_the_identity_and_draws_nothing() -> None:
    rgb, depth = box_scene()
    depth[0, 0] = np.nan  # even invalid values come back as they were
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    out, params = add_depth_noise(depth, rgb, rng, DepthNoiseConfig(severity=0.0))
    np.testing.assert_array_equal(out, depth)
    assert out is not depth and params == {"severity": 0.0}
    assert rng.bit_generator.state == state


def test_noise_is_seeded() -> None:
    rgb, depth = box_scene()
    a, pa = noisy_depth(depth, rgb, 0.7, [3, 1])
    b, pb = noisy_depth(depth, rgb, 0.7, [3, 1])
    c, _ = noisy_depth(depth, rgb, 0.7, [3, 2])
    np.testing.assert_array_equal(a, b)
    assert pa == pb
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.shape == depth.shape
    json.dumps(pa)  # the drawn parameters go into manifests


def test_axial_noise_grows_quadratically_with_distance() -> None:
    h, w = 200, 200
    depth = np.tile(np.where(np.arange(w) < w // 2, 1.0, 2.0).astype(np.float32), (h, 1))
    out, _ = noisy_depth(depth, None, 1.0, 0, **{**OFF, "sigma_1m": 0.006, "correlated_share": 0.0})
    near = (out - depth)[:, 10 : w // 2 - 10].std()
    far = (out - depth)[:, w // 2 + 10 : -10].std()
    assert near == pytest.approx(0.006, rel=0.1)
    assert far / near == pytest.approx(4.0, rel=0.15)  # sigma ~ z^2


def test_quantisation_steps_grow_with_distance() -> None:
    depth = np.linspace(0.5, 3.0, 5000, dtype=np.float32).reshape(50, 100)
    out, _ = noisy_depth(depth, None, 1.0, 0, **{**OFF, "quant_1m": 0.004})
    levels_near = np.unique(out[(depth > 0.9) & (depth < 1.1)])
    levels_far = np.unique(out[(depth > 2.7) & (depth < 2.9)])
    assert np.median(np.diff(levels_near)) == pytest.approx(0.004, rel=0.15)
    assert np.median(np.diff(levels_far)) == pytest.approx(0.004 * 2.8**2, rel=0.15)


def test_holes_follow_dark_and_saturated_pixels_and_edges() -> None:
    rgb, depth = box_scene()
    rgb[:10, :10] = 5  # dark patch on the wall
    rgb[:10, -10:] = 255  # saturated (specular) patch
    out, _ = noisy_depth(depth, rgb, 1.0, 0, **{**OFF, "dark_holes": 0.8, "bright_holes": 0.8})
    assert (out[:10, :10] == 0).mean() > 0.5 and (out[:10, -10:] == 0).mean() > 0.5
    assert (out[20:-20, 20:-20] == 0).mean() == 0
    shadow, _ = noisy_depth(depth, rgb, 1.0, 0, **{**OFF, "edge_holes": 1.0})
    lost = shadow == 0
    assert lost.any() and np.all(depth[lost] == 2.0)  # the stereo shadow is on the background side


def test_misregistration_shifts_depth_against_rgb() -> None:
    rgb, depth = box_scene(128, 128)
    out, params = noisy_depth(depth, rgb, 1.0, 5, **{**OFF, "misregistration": 0.02})
    dx, dy = params["misregistration_px"]
    assert max(abs(dx), abs(dy)) >= 0.5
    moved = np.roll(depth, (round(dy), round(dx)), axis=(0, 1))
    inner = np.s_[5:-5, 5:-5]
    np.testing.assert_array_equal(out[inner], moved[inner])


def test_flying_pixels_appear_at_edges_and_cleaning_removes_most() -> None:
    rgb, depth = box_scene()
    out, params = noisy_depth(depth, rgb, 1.0, 0, **{**OFF, "flying": 1.0})
    edges = edge_mask(depth)
    flying = (out > 1.02) & (out < 1.96)
    assert flying.sum() > 0.5 * edges.sum() and not (flying & ~edges).any()
    assert params["flying_fraction"] > 0
    cleaned = clean_depth(out, DepthCleanConfig(), rgb)
    still = (cleaned > 1.02) & (cleaned < 1.96)
    assert still.sum() < 0.2 * flying.sum()
    # Snapped onto the surface they show (by colour): the box's pixels to 1 m, the wall's to 2 m.
    fixed = flying & ~still & (cleaned > 0)
    assert np.mean(np.abs(cleaned[fixed] - depth[fixed]) < 0.01) > 0.9


def test_cleaning_leaves_clean_depth_alone() -> None:
    rgb, depth = box_scene()
    ramp = depth + np.linspace(0, 0.2, depth.shape[1], dtype=np.float32)  # a sloped wall and box
    for d in (depth, ramp):
        assert not flying_pixels(d).any()
        # The smoothing pass leaves a plane where it is, but at the image border (mirrored there) a slope of
        # 2.1 mm per pixel may move by less than one pixel's worth.
        np.testing.assert_allclose(clean_depth(d, DepthCleanConfig(), rgb), d, atol=2e-3)
    np.testing.assert_array_equal(clean_depth(depth, DepthCleanConfig(), rgb), depth)


def test_smoothing_lowers_axial_noise_without_mixing_surfaces() -> None:
    from r2c.runtime.depth_clean import smooth_surfaces

    _, depth = box_scene()
    rng = np.random.default_rng(0)
    noisy = (depth + rng.normal(0, 0.004, depth.shape)).astype(np.float32)
    noisy[5:8, 5:8] = 0
    out = smooth_surfaces(noisy)
    assert np.abs(out - depth)[noisy > 0].std() < 0.6 * np.abs(noisy - depth)[noisy > 0].std()
    assert np.all(out[5:8, 5:8] == 0)  # holes stay holes
    assert np.abs(out - depth)[noisy > 0].max() < 0.05  # nothing pulled across the 1 m box edge
    np.testing.assert_array_equal(smooth_surfaces(noisy, DepthCleanConfig(smooth_depth_sigma=0)), noisy)


def test_holes_are_filled_only_when_small() -> None:
    _, depth = box_scene()
    holey = depth.copy()
    holey[10:13, 10:13] = 0  # 9 px inside the wall
    holey[40:42, 40:42] = 0  # 4 px inside the box
    holey[60:80, 5:20] = 0  # 300 px: left for the restorer
    out = fill_small_holes(holey, DepthCleanConfig(max_hole=16))
    np.testing.assert_allclose(out[10:13, 10:13], 2.0)
    np.testing.assert_allclose(out[40:42, 40:42], 1.0)
    assert np.all(out[60:80, 5:20] == 0)
    np.testing.assert_array_equal(out[holey > 0], holey[holey > 0])


def test_small_holes_at_an_edge_never_mix_the_two_surfaces() -> None:
    rgb, depth = box_scene()
    holey = depth.copy()
    holey[23:25, 30:34] = 0  # straddles the box's top edge (row 24): wall above, box below
    for fill in ("guided", "far"):
        out = clean_depth(holey, DepthCleanConfig(edge_fill=fill), rgb if fill == "guided" else None)
        assert set(np.unique(out[23:25, 30:34])) <= {1.0, 2.0}
    guided = clean_depth(holey, DepthCleanConfig(edge_fill="guided"), rgb)
    np.testing.assert_array_equal(guided, depth)  # colour says which surface each pixel shows
    none = clean_depth(holey, DepthCleanConfig(edge_fill="none"), rgb)
    assert np.all(none[23:25, 30:34] == 0)


def test_bad_settings_are_one_sentence() -> None:
    with pytest.raises(R2CError, match="severity"):
        DepthNoiseConfig(severity=1.5)
    with pytest.raises(R2CError, match="edge_fill"):
        DepthCleanConfig(edge_fill="nearest")
    with pytest.raises(R2CError, match="float"):
        clean_depth(np.zeros((4, 4), np.uint16))


def test_geometric_degradation_default_unchanged_and_noise_option() -> None:
    from r2c.data.degrade import AppendixConfig
    from r2c.data.degrade_geometric import GeometricConfig, config_record, degrade_geometric

    rgb, depth = box_scene(64, 64)
    k = np.array([[80.0, 0, 31.5], [0, 80.0, 31.5], [0, 0, 1]])
    assert "depth_noise" not in config_record(GeometricConfig())  # old stores keep their identity
    assert config_record(GeometricConfig(depth_noise=0.5))["depth_noise"] == 0.5

    def run(config: GeometricConfig):
        full = AppendixConfig(clean_fraction=0.0, light_fraction=0.0)
        return degrade_geometric(rgb, depth, k, np.random.default_rng(1), (0.6, 0.6), config, shares=full)

    plain, noisy = run(GeometricConfig()), run(GeometricConfig(depth_noise=1.0))
    assert "depth_noise" not in plain.params
    assert noisy.params["depth_noise"]["severity"] == 1.0
    assert noisy.params["shift_m"] == plain.params["shift_m"]  # the same virtual camera
    assert not np.array_equal(noisy.mask, plain.mask)


def test_shift_set_flag_recorded() -> None:
    from r2c.libero.shifts import build_parser, noisy_view_depth

    rgb, depth = box_scene()
    same, params = noisy_view_depth(depth, rgb, 0.0, seed=7, index=3)
    assert same is depth and params is None
    noisy, params = noisy_view_depth(depth, rgb, 0.5, seed=7, index=3)
    again, _ = noisy_view_depth(depth, rgb, 0.5, seed=7, index=3)
    np.testing.assert_array_equal(noisy, again)
    assert params["severity"] == 0.5 and not np.array_equal(noisy, depth)
    assert build_parser().parse_args(["--out", "x"]).depth_noise == 0.0
    assert build_parser().parse_args(["--out", "x", "--depth-noise", "0.3"]).depth_noise == 0.3


def test_modules_import_without_torch() -> None:
    code = "import sys; sys.modules['torch'] = None\nimport r2c.data.depth_noise, r2c.runtime.depth_clean\n"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bench_depth_scores_restorepipelines_own_rerender(tmp_path: Path) -> None:
    """The bench re-renders as RestorePipeline does by default; --splat gives the plain splat's other figures."""
    import inspect

    from r2c.benchmarks import depth as bench
    from r2c.runtime import RestorePipeline
    from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK

    defaults = inspect.signature(RestorePipeline.__init__).parameters
    assert (RUNTIME_VISIBILITY_CHECK, RUNTIME_INTERPOLATION) == (True, "bilinear")
    assert defaults["visibility_check"].default == RUNTIME_VISIBILITY_CHECK
    assert defaults["interpolation"].default == RUNTIME_INTERPOLATION
    shifts = Path(__file__).resolve().parents[1] / "datasets" / "examples" / "shifts-mini"
    figures = {}
    for name, extra in (("pipeline", []), ("splat", ["--splat"])):
        out = tmp_path / f"{name}.json"
        assert bench.main([str(shifts), "--family", "shift", "--json", str(out), *extra]) == 0
        figures[name] = json.loads(out.read_text())
    pipe = {(v["scene"], v["item"]): v for v in figures["pipeline"]["views"]}
    splat = {(v["scene"], v["item"]): v for v in figures["splat"]["views"]}
    assert pipe.keys() == splat.keys()
    moved = [k for k, v in pipe.items() if v["displacement"] > 0]
    assert moved
    # The visibility check turns pixels a hidden surface may cover into holes: never fewer holes than the splat.
    assert all(pipe[k]["clean_holes"] >= splat[k]["clean_holes"] for k in moved)
    assert any(abs(pipe[k]["clean"] - splat[k]["clean"]) > 1e-3 for k in moved)
