"""The geometric degradation: a double reprojection through a random virtual camera (needs depth + intrinsics).

For a frame G0 with z-depth D0 (metres) and intrinsics K0, a virtual camera is placed at a severity-scaled
distance from the original one (0 to ``max_shift_m``), aimed back at the scene's centre (the median of the
frame's 3D points). G0 is re-rendered into it with the runtime's own :func:`r2c.runtime.reproject`, and that
re-render (with its depth) is re-rendered back into the original camera. What survives the round trip is
exactly what the runtime's re-render would show of a view that moved that far: real disocclusions (surfaces
the virtual camera did not see), cracks (where it saw the scene from farther or more obliquely) and out-of-view
regions, in the pixel grid of G0. Missing pixels are black. By default the surviving pixels keep what the round
trip made of them (``keep_resampling``): nearest-pixel resampling twice, crack-closing copies of neighbours and
the small misalignments of two reprojections, which is what the runtime's valid pixels carry too (with
``interpolation="bilinear"`` both passes read colours at sub-pixel positions, as ``RestorePipeline`` does; with
``visibility_check`` the return pass also drops what an unseen surface may hide, as the runtime does). With
``keep_resampling=False`` they are copies of G0 (0.1.0's pairs, kept for the ablation). With
``depth_noise`` > 0 the frame's depth is first corrupted like a real RGB-D sensor's (:mod:`r2c.data.depth_noise`),
so the pairs also show what noisy depth does to a re-render (the target stays the clean G0).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from r2c.data.degrade import AppendixConfig, Degradation, draw_severity
from r2c.data.depth_noise import DepthNoiseConfig, add_depth_noise
from r2c.data.view_shading import apply_view_shading


@dataclass(frozen=True)
class GeometricConfig:
    """Ranges of the geometric degradation; the displacement scales linearly with the pair's severity."""

    max_shift_m: float = 0.5  # virtual camera displacement at severity 1, metres
    forward_scale: float = 0.5  # share of a displacement allowed along the optical axis (into the scene)
    min_valid_depth: float = 0.05  # frames with less valid depth than this share fall back to the appendix warp
    max_gap: int = 2  # reproject()'s crack closing, as the runtime uses it
    depth_tolerance: float = 0.03
    keep_resampling: bool = True  # valid pixels carry the round trip's values (False: copies of G0)
    # Real-sensor depth (r2c.data.depth_noise) at this severity before the round trip; 0 = simulator depth.
    depth_noise: float = 0.0
    # Colour of the round trip's pixels (reproject's ``interpolation``): "bilinear" as RestorePipeline renders;
    # "nearest" (the default, which keeps stores built before it byte-identical) as 0.1.0 did.
    interpolation: str = "nearest"
    # Probability that a damaged pair's valid pixels get the brightness change the virtual camera's move implies
    # (r2c.data.view_shading); 0 = off, the stores built before it.
    view_shading: float = 0.0
    # The return pass (virtual camera -> G0's camera, the runtime's re-render direction) drops to holes the pixels
    # a surface the virtual camera never saw may hide (reproject's visibility check, r2c.runtime.visibility), as
    # RestorePipeline does; False (the default) keeps stores built before it byte-identical.
    visibility_check: bool = False


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """bool mask of the pixels with a real surface: finite and positive depth (the runtime's convention; +inf and
    NaN are invalid, not infinitely far)."""
    return np.isfinite(depth) & (depth > 0)


def scene_centre(depth: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Median 3D point (metres, camera coordinates) of the valid pixels of ``depth`` (H, W) float32 with K (3x3)."""
    rows, cols = np.nonzero(valid_depth(depth))
    z = depth[rows, cols].astype(np.float64)
    x = (cols - k[0, 2]) / k[0, 0] * z
    y = (rows - k[1, 2]) / k[1, 1] * z
    return np.array([np.median(x), np.median(y), np.median(z)])


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_cam_virtual (4x4): a virtual camera at ``position`` looking at ``target`` (both in the original camera's
    coordinates, OpenCV axes), with no roll relative to the original camera (its x axis stays horizontal)."""
    forward = target - position
    forward /= np.linalg.norm(forward)
    down = np.array([0.0, 1.0, 0.0])
    right = np.cross(down, forward)
    if np.linalg.norm(right) < 1e-6:  # looking straight up or down: any horizontal right vector
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    new_down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, new_down, forward, position
    return pose


def sample_virtual_camera(
    rng: np.random.Generator, centre: np.ndarray, severity: float, config: GeometricConfig
) -> tuple[np.ndarray, dict[str, Any]]:
    """T_cam_virtual of a camera displaced by ``severity * max_shift_m`` in a random direction (the component
    along the optical axis scaled by ``forward_scale``), aimed at ``centre``; and the drawn parameters."""
    direction = rng.normal(size=3)
    direction[2] *= config.forward_scale
    direction /= np.linalg.norm(direction)
    distance = severity * config.max_shift_m
    position = direction * distance
    # Never let the camera reach the scene centre itself.
    reach = float(np.linalg.norm(centre))
    if distance > 0.8 * reach:
        position *= 0.8 * reach / distance
    pose = look_at(position, centre)
    return pose, {
        "shift_m": round(float(np.linalg.norm(position)), 6),
        "shift_direction": [round(float(v), 6) for v in direction],
        "scene_centre_m": [round(float(v), 6) for v in centre],
        "T_cam_virtual": [float(v) for v in pose.reshape(-1)],
    }


def degrade_geometric(
    image: np.ndarray,
    depth: np.ndarray,
    k: np.ndarray,
    rng: np.random.Generator,
    severity: tuple[float, float],
    config: GeometricConfig | None = None,
    shares: AppendixConfig | None = None,
) -> Degradation | None:
    """The double-reprojection degradation of one frame.

    image: uint8 (H, W, 3) RGB G0; depth: float32 (H, W) z-depth in metres aligned with it (<= 0, NaN and inf
    invalid); k: 3x3 intrinsics of that image. severity: (lo, hi) in [0, 1], drawn per frame, with the clean and
    light shares of ``shares`` (default :class:`AppendixConfig`'s). Returns the degraded image, mask and
    parameters, or None when the frame has too little valid depth (the caller then uses the appendix degradation).
    """
    from r2c.runtime import reproject

    config = config or GeometricConfig()
    shares = shares or AppendixConfig()
    h, w = image.shape[:2]
    if depth.shape != (h, w):
        raise ValueError(f"depth {depth.shape} is not aligned with the image {image.shape}")
    if float(valid_depth(depth).mean()) < config.min_valid_depth:
        return None
    kind, s = draw_severity(rng, severity, shares)
    params: dict[str, Any] = {"degradation": "geometric", "kind": kind, "severity": s}
    if kind == "clean":
        params.update(missing_fraction=0.0, shift_m=0.0)
        return Degradation(image.copy(), np.zeros((h, w), dtype=bool), params)
    centre = scene_centre(depth, k)
    cam_virtual, drawn = sample_virtual_camera(rng, centre, s, config)
    clean_depth = depth
    if config.depth_noise > 0:
        # Its own generator, drawn after the camera: the same pair gets the same virtual camera with or without.
        noise_rng = np.random.default_rng(int(rng.integers(2**63)))
        depth, noise = add_depth_noise(depth, image, noise_rng, DepthNoiseConfig(severity=config.depth_noise))
        params["depth_noise"] = noise
    virtual_cam = np.linalg.inv(cam_virtual)
    options = {
        "max_gap": config.max_gap,
        "depth_tolerance": config.depth_tolerance,
        "interpolation": config.interpolation,
    }
    there = reproject(image, depth, k, k, virtual_cam, (h, w), **options)
    back = reproject(there.image, there.depth, k, k, cam_virtual, (h, w), **options,
                     visibility_check=config.visibility_check)
    mask = ~back.valid
    degraded = back.image.copy() if config.keep_resampling else image.copy()
    degraded[mask] = 0
    if config.view_shading > 0:
        # Its own generator, like the depth noise's: switching it on changes nothing else of the pair.
        shade_rng = np.random.default_rng(int(rng.integers(2**63)))
        if shade_rng.random() < config.view_shading:
            degraded, shading = apply_view_shading(degraded, ~mask, clean_depth, k, cam_virtual[:3, 3], shade_rng)
            params["view_shading"] = shading
    params.update(
        drawn,
        virtual_missing_fraction=round(1.0 - float(there.valid.mean()), 6),
        missing_fraction=round(float(mask.mean()), 6),
    )
    return Degradation(degraded, mask, params)


def config_record(config: GeometricConfig) -> dict[str, Any]:
    """The configuration as a JSON-serialisable dict (``depth_noise``, ``view_shading`` and ``visibility_check``
    only when on, ``interpolation`` only when not "nearest", so stores built before they existed keep their
    identity)."""
    record = asdict(config)
    if not config.visibility_check:
        record.pop("visibility_check")
    if not config.depth_noise:
        record.pop("depth_noise")
    if config.interpolation == "nearest":
        record.pop("interpolation")
    if not config.view_shading:
        record.pop("view_shading")
    return record
