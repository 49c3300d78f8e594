"""r2c.runtime: what a robot computer installs. numpy, OpenCV and ONNX Runtime only; never torch.

Names are loaded lazily from their modules (one job each).
"""

from __future__ import annotations

from r2c.lazy import lazy_getattr

# Imported eagerly: the function shares its name with its module, and importing the submodule rebinds the
# package attribute ``reproject`` to the module; binding the function here afterwards keeps it the function.
from r2c.runtime.reproject import Reprojection as Reprojection
from r2c.runtime.reproject import reproject as reproject

_EXPORTS: dict[str, str] = {
    "reproject": "r2c.runtime.reproject",
    "Reprojection": "r2c.runtime.reproject",
    "scale_intrinsics": "r2c.runtime.reproject",
    "Restorer": "r2c.runtime.restorer",
    "ETCA": "r2c.runtime.etca",
    "ETCAConfig": "r2c.runtime.etca",
    "Alignment": "r2c.runtime.etca",
    "AsyncExecutor": "r2c.runtime.executor",
    "ExecutorConfig": "r2c.runtime.executor",
    "ExecutionLog": "r2c.runtime.executor",
    "SimClock": "r2c.runtime.executor",
    "WallClock": "r2c.runtime.executor",
    "Calibration": "r2c.runtime.pipeline",
    "RestorePipeline": "r2c.runtime.pipeline",
    "restore_rendered": "r2c.runtime.pipeline",
    "DepthCleanConfig": "r2c.runtime.depth_clean",
    "clean_depth": "r2c.runtime.depth_clean",
    "StepResult": "r2c.runtime.pipeline",
    "ReferenceChoice": "r2c.runtime.reference",
    "ReferenceScorer": "r2c.runtime.reference",
    "reference_agreement": "r2c.runtime.reference",
    "pick_reference": "r2c.runtime.reference",
    "pick_typical": "r2c.runtime.reference",
    "load_reference": "r2c.runtime.reference",
    "save_reference": "r2c.runtime.reference",
    "load_provenance": "r2c.runtime.reference",
    "ShadingConfig": "r2c.runtime.shading",
    "shading_gain": "r2c.runtime.shading",
    "correct_shading": "r2c.runtime.shading",
    "keep_valid_pixels": "r2c.runtime.keep_valid",
    "telea": "r2c.runtime.inpaint",
    "estimate_pose": "r2c.runtime.pose",
    "PoseEstimate": "r2c.runtime.pose",
    "PoseEstimator": "r2c.runtime.pose",
    "PoseConfig": "r2c.runtime.pose",
    "PoseTracker": "r2c.runtime.pose",
    "TrackStatus": "r2c.runtime.pose",
    "TrackStep": "r2c.runtime.pose",
    "pose_error": "r2c.runtime.pose",
    "RegistrationConfig": "r2c.runtime.registration",
    "CharucoSpec": "r2c.runtime.charuco",
    "estimate_pose_charuco": "r2c.runtime.charuco",
    "board_pose": "r2c.runtime.charuco",
    "render_board": "r2c.runtime.charuco",
    "write_board": "r2c.runtime.charuco",
}

__all__ = list(_EXPORTS)

__getattr__ = lazy_getattr(__name__, _EXPORTS)
