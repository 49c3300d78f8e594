"""Pairs from posed RGB-D views of a static scene: the runtime's own re-render of one view into another's camera.

A demo-frame pair imitates a re-render (a round trip through a virtual camera built from G0's own points). A
posed-view pair *is* one: the colour and depth of a view that a real (or simulated) moved camera recorded go
through exactly the steps :class:`r2c.runtime.RestorePipeline` runs before its restorer, into the camera of
another view of the same scene, whose own image is the target:

    source RGB-D (K_src) --[clean_depth, real depth only]--> reproject(visibility check, bilinear colour)
                         --> input (holes black), missing mask = ~valid;  target = the destination view's RGB

The re-render settings are read from ``RestorePipeline.__init__``'s defaults (:func:`pipeline_rerender_settings`),
so the pairs follow the runtime when its defaults change. The reference's shading
(:func:`r2c.runtime.shading.correct_shading`) is applied where the runtime applies it, just before the model: at
training time by the datamodule (``data.shading``), behind the same agreement gate, as for every other pair.

Where the views come from (see :mod:`r2c.data.posed_build`):
- a camera-shift set of ``r2c libero shifts``: each shifted RGB-D view re-rendered into the scene's nominal
  camera, target the nominal view;
- a LeRobot dataset recorded by a moving RGB-D camera with a pose per frame (a handheld sweep of the workspace):
  frame i re-rendered into frame j's camera, target frame j.
"""

from __future__ import annotations

import functools
import inspect
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.runtime.depth_clean import DepthCleanConfig, clean_depth
from r2c.runtime.reproject import Reprojection, _check_images, reproject

# The RestorePipeline arguments that decide the re-render (RestorePipeline.rerender passes them to reproject).
RERENDER_ARGUMENTS = ("max_gap", "depth_tolerance", "visibility_check", "interpolation")


@functools.cache
def pipeline_rerender_settings() -> dict[str, Any]:
    """``{max_gap, depth_tolerance, visibility_check, interpolation}``: the defaults of
    :class:`r2c.runtime.RestorePipeline`, i.e. what its :meth:`~r2c.runtime.RestorePipeline.rerender` runs at a
    robot (read from its signature, never restated here)."""
    from r2c.runtime.pipeline import RestorePipeline

    parameters = inspect.signature(RestorePipeline.__init__).parameters
    return {name: parameters[name].default for name in RERENDER_ARGUMENTS}


def valid_depth_share(depth: np.ndarray) -> float:
    """Share of pixels of a float (H, W) depth map in metres with a measurement (finite and > 0)."""
    return float((np.isfinite(depth) & (depth > 0)).mean()) if depth.size else 0.0


def rerender_view(
    rgb: np.ndarray,
    depth: np.ndarray,
    K_src: np.ndarray,
    K_dst: np.ndarray,
    T_dst_src: np.ndarray,
    dst_size: tuple[int, int],
    depth_cleaning: DepthCleanConfig | None = None,
) -> Reprojection:
    """One view re-rendered into another camera as ``RestorePipeline.step`` does before its restorer.

    Args:
        rgb: uint8 (H, W, 3) colour of the source view.
        depth: float (H, W) z-depth of the source view in metres (<= 0, NaN, inf = no measurement).
        K_src, K_dst: float (3, 3) pinhole intrinsics of the source and destination cameras (OpenCV convention).
        T_dst_src: float (4, 4) rigid transform, source-camera -> destination-camera coordinates, metres.
        dst_size: (H', W') of the destination view in pixels.
        depth_cleaning: :func:`r2c.runtime.depth_clean.clean_depth` settings for real sensor depth (as
            ``RestorePipeline(depth_cleaning=...)``); None for simulator depth (the pipeline's default).

    Returns:
        The :class:`r2c.runtime.Reprojection`: ``image`` uint8 (H', W', 3) with black holes, ``valid`` bool
        (H', W'), ``depth`` float32 (H', W') metres.

    Raises:
        R2CError: a bad calibration, image or depth (the runtime's own sentences).
    """
    from r2c.runtime.pipeline import Calibration

    calibration = Calibration(K_src, K_dst, T_dst_src, tuple(dst_size))  # the runtime's checks (and rotation snap)
    rgb, depth = _check_images(rgb, depth)
    if depth_cleaning is not None:
        depth = clean_depth(depth, depth_cleaning, rgb)
    return reproject(
        rgb, depth, calibration.K_src, calibration.K_dst, calibration.T_dst_src, calibration.dst_size,
        **pipeline_rerender_settings(),
    )  # fmt: skip


def posed_pair_params(
    rendered: Reprojection, T_dst_src: np.ndarray, depth_cleaning: DepthCleanConfig | None, **source: Any
) -> dict[str, Any]:
    """The degradation parameters of a posed-view pair for its ``meta``: ``degradation`` ("posed-view"),
    ``kind`` ("full"), ``severity`` (the camera move in metres, capped at 1; comparable with the demo pairs'
    ``shift_m``), ``shift_m`` and ``rotation_deg`` of the move, the row-major ``T_dst_src``, the re-render
    settings, whether the depth was cleaned, ``missing_fraction``, plus ``source`` (what view went where)."""
    T = np.asarray(T_dst_src, dtype=np.float64)
    shift = float(np.linalg.norm(T[:3, 3]))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return {
        "degradation": "posed-view",
        "kind": "full",
        "severity": round(min(shift, 1.0), 6),
        "shift_m": round(shift, 6),
        "rotation_deg": round(angle, 4),
        "T_dst_src": [round(float(v), 9) for v in T.reshape(-1)],
        "rerender": dict(pipeline_rerender_settings()),
        "depth_cleaning": depth_cleaning is not None,
        "missing_fraction": round(1.0 - float(rendered.valid.mean()), 6),
        **source,
    }


def relative_pose(T_world_src: np.ndarray, T_world_dst: np.ndarray) -> np.ndarray:
    """T_dst_src (float64 (4, 4)) from two camera poses T_world_cam (OpenCV camera -> world, metres)."""
    return np.linalg.inv(np.asarray(T_world_dst, np.float64)) @ np.asarray(T_world_src, np.float64)


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(distance between the camera centres in metres, angle between the orientations in degrees) of two
    T_world_cam poses (float (4, 4))."""
    rel = relative_pose(T_a, T_b)
    angle = float(np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return float(np.linalg.norm(np.asarray(T_a)[:3, 3] - np.asarray(T_b)[:3, 3])), angle


def check_pose_row(values: Any, what: str) -> np.ndarray:
    """A per-frame pose cell (16 numbers, row-major T_world_cam) as float64 (4, 4); R2CError naming ``what``
    when it is not 16 numbers."""
    try:
        pose = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise R2CError(f"{what} holds a pose that is not numbers.") from None
    if pose.size != 16:
        raise R2CError(f"{what} holds {pose.size} pose values, not 16 (a row-major 4x4 T_world_cam).")
    return pose.reshape(4, 4)
