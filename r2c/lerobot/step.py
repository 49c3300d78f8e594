"""The ``r2c_restore`` processor step: a shifted camera's RGB-D in, the restored training view out.

Placed in a LeRobot policy preprocessor before the normaliser, it replaces ``observation.images.<camera>`` by
R2C's restoration of that camera's view re-rendered into the training camera (``r2c.runtime.RestorePipeline``),
sample by sample, and leaves every other key as it was (the depth too). Its configuration is plain JSON
(``get_config``), so it saves and loads with the pipeline (``save_pretrained`` / ``from_pretrained``, where
``overrides={"r2c_restore": {...}}`` can point the paths elsewhere on another machine).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from r2c.errors import R2CError
from r2c.lerobot.layout import depth_to_metres, images_to_uint8, uint8_to_images
from r2c.runtime.pipeline import Calibration, RestorePipeline
from r2c.runtime.reference import load_reference
from r2c.runtime.reproject import IMPLAUSIBLE_DEPTH_M, _check_size, scale_intrinsics

REGISTRY_NAME = "r2c_restore"
# Where the shifted camera's pose comes from. Only the calibration in this release; pose estimation
# (r2c.runtime.estimate_pose from the live RGB-D and reference frames) will be another value here.
POSE_SOURCES = ("calibration",)
DEPTH_UNITS = {"m": 1.0, "mm": 1e-3}
# A median valid depth below this (metres) after a "mm" conversion means the depth was in metres already.
SMALLEST_PLAUSIBLE_DEPTH_M = 0.02
# The unit is judged on a frame with at least this share of valid depth (a dropped frame says nothing).
UNIT_CHECK_MIN_VALID = 0.1


def check_depth_unit(depth_m: np.ndarray, unit: str, key: str) -> bool:
    """Refuse (R2CError, one sentence) depth whose median valid value, once converted with ``unit`` to metres
    (``depth_m``: float32 (B, H, W) metres), is implausible for a camera: above 20 m (millimetres read as metres)
    or, for ``unit="mm"``, below 0.02 m (metres read as millimetres). Returns True when the frame had enough
    valid depth (at least :data:`UNIT_CHECK_MIN_VALID` of it) to judge the unit, False when it had not."""
    h, w = depth_m.shape[-2:]
    stride = max(1, min(h, w) // 64)  # about 64x64 samples a frame: tens of microseconds
    sample = depth_m[..., ::stride, ::stride]
    valid = sample[np.isfinite(sample) & (sample > 0)]
    if valid.size == 0 or valid.size < UNIT_CHECK_MIN_VALID * sample.size:
        return False
    median = float(np.median(valid))
    if median > IMPLAUSIBLE_DEPTH_M:
        hint = "check the depth camera's unit"
        if unit == "m":
            hint = (
                "it looks like millimetres: set depth_unit='mm' (LeRobotDataset gives millimetres unless "
                "depth_output_unit='m')"
            )
        raise R2CError(f"r2c_restore: {key} has a median depth of {median:.4g} m with depth_unit={unit!r}, "
                       f"implausible for a camera; {hint}.")  # fmt: skip
    if unit == "mm" and median < SMALLEST_PLAUSIBLE_DEPTH_M:
        raise R2CError(f"r2c_restore: {key} has a median depth of {median:.4g} m with depth_unit='mm', implausible "
                       "for a camera; it looks like metres already: set depth_unit='m'.")  # fmt: skip
    return True


def _calibration_of(value: Any) -> tuple[Calibration, str | dict[str, Any]]:
    """A Calibration and its JSON form (a path stays a path; inline arrays become nested lists)."""
    if isinstance(value, Calibration):
        return value, value.to_dict()
    if isinstance(value, str | os.PathLike):
        return Calibration.load(value), os.fspath(value)
    if isinstance(value, dict):
        cal = Calibration.from_dict(value)
        return cal, cal.to_dict()
    raise R2CError(
        "r2c_restore needs calibration= a Calibration JSON path or a dict with K_src, K_dst, T_dst_src and "
        f"dst_size, got {type(value).__name__}."
    )


@ProcessorStepRegistry.register(name=REGISTRY_NAME)
@dataclass
class R2CRestoreStep(ObservationProcessorStep):
    """Restore ``observation.images.<camera>`` from the shifted camera's RGB-D (LeRobot processor step).

    Config (all JSON, saved with the pipeline):
        model: path of an exported R2C .onnx model (``r2c export onnx``), e.g. ``export/r2c-fast-libero.onnx``.
        camera: camera name; the step reads ``observation.images.<camera>`` (float (B, 3, H, W) or (3, H, W) in
            [0, 1]) and ``depth_key`` and writes the restored image back under the image key.
        calibration: a Calibration JSON path, or a dict ``{"K_src", "K_dst", "T_dst_src", "dst_size"}`` (nested
            lists; see :class:`r2c.runtime.Calibration`). K_src belongs to images of ``src_size``.
        reference: optional path of a training-camera reference PNG (``r2c reference``) for reference-guided
            models, at ``dst_size``.
        threads: ONNX Runtime intra-op threads (None = ORT's default).
        pose: where the camera pose comes from; only ``"calibration"`` for now (pose estimation is a later value).
        depth_key: the depth's key; None = ``observation.depth.<camera>`` (a LeRobot robot's depth camera is an
            ``observation.images.<name>`` key of shape (H, W, 1): name it here).
        depth_unit: ``"m"`` or ``"mm"`` (LeRobotDataset returns depth in mm unless ``depth_output_unit="m"``).
            The first observation with enough valid depth is checked against it (:func:`check_depth_unit`): a
            median depth beyond 20 m in metres, or under 0.02 m from millimetres, is refused with one sentence.
        src_size: [H, W] of the images K_src was calibrated at; None = the depth's size. When the image arrives at
            another size (LeRobot's async server resizes images to the policy's shape), K_src is scaled to it and
            the depth is resized to it (nearest neighbour, so no depth is invented between surfaces).

    The restored image has the training view's size (``dst_size``) and the input's dtype and device.
    """

    model: str | None = None
    camera: str = "agentview"
    calibration: str | dict[str, Any] | None = None
    reference: str | None = None
    threads: int | None = None
    pose: str = "calibration"
    depth_key: str | None = None
    depth_unit: str = "m"
    src_size: list[int] | None = None
    _pipeline: RestorePipeline = field(init=False, repr=False, compare=False)
    _base: Calibration = field(init=False, repr=False, compare=False)
    _unit_checked: bool = field(default=False, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.pose not in POSE_SOURCES:
            raise R2CError(
                f"r2c_restore pose={self.pose!r} is not available; use pose='calibration' (pose estimation is "
                "not wired into the step yet)."
            )
        if self.depth_unit not in DEPTH_UNITS:
            raise R2CError(f"r2c_restore depth_unit must be 'm' or 'mm', got {self.depth_unit!r}.")
        if not self.model:
            raise R2CError("r2c_restore needs model= the path of an exported R2C .onnx model.")
        if self.calibration is None:
            raise R2CError(
                "r2c_restore needs calibration= a Calibration JSON path or inline K_src/K_dst/T_dst_src/dst_size."
            )
        if self.src_size is not None:
            try:
                self.src_size = list(_check_size(self.src_size))
            except R2CError:
                raise R2CError(
                    f"r2c_restore src_size must be [height, width], two positive integers, got {self.src_size!r}."
                ) from None
        self.model = os.fspath(self.model)
        self._base, self.calibration = _calibration_of(self.calibration)
        ref = None
        if self.reference is not None:
            self.reference = os.fspath(self.reference)
            ref = load_reference(self.reference, size=self._base.dst_size)
        self._pipeline = RestorePipeline(self.model, self._base, reference=ref, threads=self.threads)

    @property
    def image_key(self) -> str:
        return f"observation.images.{self.camera}"

    @property
    def resolved_depth_key(self) -> str:
        return self.depth_key or f"observation.depth.{self.camera}"

    @property
    def pipeline(self) -> RestorePipeline:
        """The runtime pipeline the step runs (its Restorer, current Calibration and reference)."""
        return self._pipeline

    def _calibration_for(self, image_size: tuple[int, int], depth_size: tuple[int, int]) -> Calibration:
        src = tuple(self.src_size) if self.src_size is not None else depth_size
        if src == image_size:
            return self._base
        base = self._base
        return Calibration(scale_intrinsics(base.K_src, src, image_size), base.K_dst, base.T_dst_src, base.dst_size)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        """Replace the camera's image by its restored training view; every other key is returned unchanged."""
        key, dkey = self.image_key, self.resolved_depth_key
        for needed in (key, dkey):
            if needed not in observation:
                have = ", ".join(sorted(observation))
                raise R2CError(f"r2c_restore: the observation has no {needed} (it has {have}).")
        image = observation[key]
        rgb, batched = images_to_uint8(image, key)
        depth = depth_to_metres(observation[dkey], dkey, batched, rgb.shape[0], DEPTH_UNITS[self.depth_unit])
        # The default unit is metres but LeRobotDataset gives millimetres: refuse a wrong unit, which reproject
        # would only warn about and re-render as a scene a kilometre away. Judged once, on the first frames with
        # enough valid depth, so a later dropped or saturated frame does not stop the robot.
        if not self._unit_checked:
            self._unit_checked = check_depth_unit(depth, self.depth_unit, dkey)
        size = rgb.shape[1:3]
        cal = self._calibration_for(size, depth.shape[1:3])
        if cal is not self._pipeline.calibration:
            self._pipeline.set_calibration(cal)
        restored = []
        for frame, frame_depth in zip(rgb, depth, strict=True):
            if frame_depth.shape != size:
                frame_depth = cv2.resize(frame_depth, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
            restored.append(self._pipeline.step(frame, frame_depth).image)
        observation[key] = uint8_to_images(np.stack(restored), image, batched)
        return observation

    def get_config(self) -> dict[str, Any]:
        """The constructor's arguments as JSON (paths as strings, an inline calibration as nested lists)."""
        return {
            "model": self.model,
            "camera": self.camera,
            "calibration": self.calibration,
            "reference": self.reference,
            "threads": self.threads,
            "pose": self.pose,
            "depth_key": self.depth_key,
            "depth_unit": self.depth_unit,
            "src_size": self.src_size,
        }

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """The image feature keeps its key and type; its shape becomes (C, H', W') of the training view."""
        out = {kind: dict(group) for kind, group in features.items()}
        obs = out.get(PipelineFeatureType.OBSERVATION, {})
        if self.image_key in obs:
            feat = obs[self.image_key]
            channels = feat.shape[0] if len(feat.shape) == 3 else 3
            obs[self.image_key] = PolicyFeature(type=feat.type, shape=(channels, *self._base.dst_size))
        return out

