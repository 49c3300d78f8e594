"""View-dependent shading for geometric training pairs: a surface's brightness changes with the camera.

Measured on the development shift set (224x224, displacements 0.3-0.9 m): after re-rendering, the low-pass
brightness of the valid pixels differs from G0's by 12 % (std of the log ratio), walls and table top uniformly
brighter or darker; with the oracle low-pass gain corrected, the restored views gain 0.5-2.1 dB. A quarter of that
variance follows a light carried by the camera (the simulator's headlight; on a robot: the camera's own
exposure, vignetting and non-Lambertian surfaces): the Lambertian term ``n . l`` of each surface point with the
light at the camera centre, over an ambient share ``a`` of light that does not move; corr 0.52, and with
``a = 2`` the fitted scale is 0.9.

So a geometric pair may get, on its valid pixels, the gain ``((a + n . l_virtual) / (a + n . l_G0)) ** k`` that the
virtual camera's move implies for each surface (normals from G0's depth), times a smooth random residual field
for the rest (specular, exposure drift). The target stays G0; the reference (same scene, nominal camera) shows
the right brightness of the static surfaces, which is what a reference-guided model can learn to use.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np


@dataclass(frozen=True)
class ViewShadingConfig:
    """Ranges of one draw: ``ambient`` a, ``exponent`` k, residual log-gain std and its smoothness (a share of
    the image width)."""

    ambient: tuple[float, float] = (1.0, 4.0)
    exponent: tuple[float, float] = (0.5, 1.5)
    residual_std: tuple[float, float] = (0.0, 0.06)
    residual_scale: tuple[float, float] = (0.04, 0.12)


def surface_normals(depth: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3D points and unit normals facing the camera (both float32 (H, W, 3), camera coordinates, metres) of a
    z-depth map (H, W) with intrinsics K; normals from the points' image-space gradients (NaN-free: zero where
    the depth is invalid)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    z = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    points = np.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z], axis=-1)
    normals = np.cross(np.gradient(points, axis=1), np.gradient(points, axis=0))
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-12), 0)
    normals *= -np.sign(np.sum(normals * points, axis=-1, keepdims=True))  # towards the camera
    return points, normals.astype(np.float32)


def apply_view_shading(
    image: np.ndarray,
    valid: np.ndarray,
    depth: np.ndarray,
    k: np.ndarray,
    camera_position: np.ndarray,
    rng: np.random.Generator,
    config: ViewShadingConfig | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """The valid pixels of ``image`` as the camera at ``camera_position`` would light them.

    image: uint8 (H, W, 3) RGB (the degraded input, holes black); valid: bool (H, W); depth: float32 (H, W)
    z-depth of G0 in metres; k: its 3x3 intrinsics; camera_position: (3,) the virtual camera's centre in G0's
    camera coordinates (metres). Returns the new uint8 image (holes unchanged) and the drawn parameters.
    """
    config = config or ViewShadingConfig()
    h, w = valid.shape
    a = float(rng.uniform(*config.ambient))
    power = float(rng.uniform(*config.exponent))
    res_std = float(rng.uniform(*config.residual_std))
    res_sigma = float(rng.uniform(*config.residual_scale)) * w
    points, normals = surface_normals(depth, k)
    to_g0 = -points / np.maximum(np.linalg.norm(points, axis=-1, keepdims=True), 1e-9)
    to_virtual = np.asarray(camera_position, np.float32) - points
    to_virtual /= np.maximum(np.linalg.norm(to_virtual, axis=-1, keepdims=True), 1e-9)
    lit_g0 = np.clip(np.sum(normals * to_g0, axis=-1), 0, 1)
    lit_virtual = np.clip(np.sum(normals * to_virtual, axis=-1), 0, 1)
    log_gain = power * np.log((a + lit_virtual) / (a + lit_g0))
    # Normals are noisy on depth edges and single pixels: a median keeps surfaces' gains and drops the specks.
    log_gain = cv2.medianBlur(log_gain.astype(np.float32), 5)
    if res_std > 0:
        field = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), res_sigma)
        field *= res_std / max(float(field.std()), 1e-9)
        log_gain += field
    gain = np.exp(log_gain)[..., None]
    out = np.clip(image.astype(np.float32) * gain + 0.5, 0, 255).astype(np.uint8)
    out[~valid] = image[~valid]
    params = {
        "ambient": round(a, 6),
        "exponent": round(power, 6),
        "residual_std": round(res_std, 6),
        "residual_sigma_px": round(res_sigma, 3),
        "log_gain_std": round(float(log_gain[valid].std()) if valid.any() else 0.0, 6),
    }
    return out, params


def config_record(config: ViewShadingConfig) -> dict[str, Any]:
    """The configuration as a JSON-serialisable dict."""
    return asdict(config)
