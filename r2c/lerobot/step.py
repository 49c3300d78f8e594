"""The ``r2c_restore`` processor step: a shifted camera's RGB-D in, the restored training view out.

Placed in a LeRobot policy preprocessor before the normaliser, it replaces ``observation.images.<camera>`` by
R2C's restoration of that camera's view re-rendered into the training camera (``r2c.runtime.RestorePipeline``),
sample by sample, and leaves every other key as it was (the depth too). The camera's pose comes from a calibration
(``pose="calibration"``: ``r2c pose charuco`` or ``r2c pose estimate`` wrote it) or is found and tracked live from
the frames (``pose="estimated"``: :class:`r2c.runtime.PoseTracker` against training-camera references with their
depth). Its configuration is plain JSON
(``get_config``), so it saves and loads with the pipeline (``save_pretrained`` / ``from_pretrained``, where
``overrides={"r2c_restore": {...}}`` can point the paths elsewhere on another machine).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry

from r2c.errors import R2CError
from r2c.lerobot.layout import depth_to_metres, images_to_uint8, uint8_to_images
from r2c.runtime.pipeline import Calibration, RestorePipeline
from r2c.runtime.pose import PoseTracker, TrackStatus, TrackStep
from r2c.runtime.reference import load_reference
from r2c.runtime.reproject import IMPLAUSIBLE_DEPTH_M, _check_size, scale_intrinsics
from r2c.runtime.rgbd_files import read_depth, read_rgb

REGISTRY_NAME = "r2c_restore"
# Where the shifted camera's pose comes from: a calibration file, or estimated and tracked from the live frames.
POSE_SOURCES = ("calibration", "estimated")
DEPTH_UNITS = {"m": 1.0, "mm": 1e-3}
# A median valid depth below this (metres) after a "mm" conversion means the depth was in metres already.
SMALLEST_PLAUSIBLE_DEPTH_M = 0.02
# The unit is judged on a frame with at least this share of valid depth (a dropped frame says nothing).
UNIT_CHECK_MIN_VALID = 0.1

log = logging.getLogger(__name__)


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


def _calibration_of(value: Any, pose_free: bool = False) -> tuple[Calibration, str | dict[str, Any]]:
    """A Calibration and its JSON form (a path stays a path; inline arrays become nested lists). ``pose_free``:
    the pose is estimated, so a calibration without ``T_dst_src`` (the intrinsics JSON of ``r2c pose estimate``)
    is taken, with the identity standing in until the first estimate."""
    if isinstance(value, Calibration):
        return value, value.to_dict()
    if isinstance(value, str | os.PathLike):
        if not pose_free:
            return Calibration.load(value), os.fspath(value)
        try:
            data = json.loads(Path(value).read_text())
        except (OSError, ValueError) as err:
            raise R2CError(f"cannot read calibration {os.fspath(value)}: {err}") from err
        return Calibration.from_dict(_pose_placeholder(data)), os.fspath(value)
    if isinstance(value, dict):
        cal = Calibration.from_dict(_pose_placeholder(value) if pose_free else value)
        return cal, {k: v for k, v in cal.to_dict().items() if k in value}
    raise R2CError(
        "r2c_restore needs calibration= a Calibration JSON path or a dict with K_src, K_dst, T_dst_src and "
        f"dst_size, got {type(value).__name__}."
    )


def _pose_placeholder(data: Any) -> Any:
    if isinstance(data, dict) and "T_dst_src" not in data:
        return {**data, "T_dst_src": np.eye(4).tolist()}
    return data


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
        pose: where the camera pose comes from: ``"calibration"`` (its ``T_dst_src``) or ``"estimated"``: found
            from the frames by :class:`r2c.runtime.PoseTracker` against ``pose_references`` (the calibration then
            needs only K_src, K_dst and dst_size, the intrinsics JSON of ``r2c pose estimate``), kept while the view
            agrees with it and re-estimated when it stops agreeing (the camera was moved again). Until a pose is
            accepted, and while none is, the camera's image is passed on resized to ``dst_size``, unrestored, as
            LeRobot's env does without r2c; :attr:`pose_state` says which (a robot loop may hold instead).
        pose_references: for ``pose="estimated"``: paths of training-camera RGB images of the same workspace at
            other moments (a training dataset's frames), at ``dst_size`` with intrinsics K_dst; two to four.
        pose_reference_depths: their depths, one per reference, aligned: a uint16 PNG in millimetres (0 = none) or
            a float ``.npy`` in metres.
        pose_every: while no pose is accepted, an estimate (1-3 s on a 2-core CPU) is tried on every this-many-th
            frame; the frames between pass through as above.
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
    pose_references: list[str] | None = None
    pose_reference_depths: list[str] | None = None
    pose_every: int = 5
    _pipeline: RestorePipeline = field(init=False, repr=False, compare=False)
    _base: Calibration = field(init=False, repr=False, compare=False)
    _unit_checked: bool = field(default=False, init=False, repr=False, compare=False)
    _pose_frames: tuple[list[np.ndarray], list[np.ndarray]] | None = field(
        default=None, init=False, repr=False, compare=False
    )
    _tracker: PoseTracker | None = field(default=None, init=False, repr=False, compare=False)
    _pose_state: TrackStep | None = field(default=None, init=False, repr=False, compare=False)
    _since_try: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.pose not in POSE_SOURCES:
            raise R2CError(f"r2c_restore pose={self.pose!r} is not a pose source; use pose='calibration' or "
                           "pose='estimated'.")  # fmt: skip
        estimated = self.pose == "estimated"
        if not estimated and (self.pose_references or self.pose_reference_depths):
            raise R2CError("r2c_restore pose_references are for pose='estimated'; with pose='calibration' the "
                           "calibration's T_dst_src is the pose.")  # fmt: skip
        if isinstance(self.pose_every, bool) or not isinstance(self.pose_every, int) or self.pose_every < 1:
            raise R2CError(f"r2c_restore pose_every must be a positive number of frames, got {self.pose_every!r}.")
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
        self._base, self.calibration = _calibration_of(self.calibration, pose_free=estimated)
        if estimated:
            self._pose_frames = self._read_pose_references()
        ref = None
        if self.reference is not None:
            self.reference = os.fspath(self.reference)
            ref = load_reference(self.reference, size=self._base.dst_size)
        self._pipeline = RestorePipeline(self.model, self._base, reference=ref, threads=self.threads)

    def _read_pose_references(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The references' RGB and depth, read and checked once (sizes: each image at dst_size, its depth too)."""
        refs, depths = list(self.pose_references or []), list(self.pose_reference_depths or [])
        if not refs:
            raise R2CError("r2c_restore pose='estimated' needs pose_references= training-camera RGB images of the "
                           "same workspace, with pose_reference_depths= their depths.")  # fmt: skip
        if len(depths) != len(refs):
            raise R2CError(f"r2c_restore pose_reference_depths must name one depth per reference ({len(refs)}), "
                           f"got {len(depths)}.")  # fmt: skip
        self.pose_references = [os.fspath(p) for p in refs]
        self.pose_reference_depths = [os.fspath(p) for p in depths]
        rgbs = [read_rgb(p, "r2c_restore pose reference") for p in self.pose_references]
        ds = [read_depth(p, "r2c_restore pose reference depth") for p in self.pose_reference_depths]
        size = self._base.dst_size
        for path, rgb, depth in zip(self.pose_references, rgbs, ds, strict=True):
            if rgb.shape[:2] != size or depth.shape != size:
                got = f"{rgb.shape[0]}x{rgb.shape[1]} and {depth.shape[0]}x{depth.shape[1]}"
                raise R2CError(f"r2c_restore pose reference {path} and its depth must be {size[0]}x{size[1]} like "
                               f"dst_size, got {got}.")  # fmt: skip
        return rgbs, ds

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

    @property
    def pose_state(self) -> TrackStep | None:
        """With ``pose="estimated"``: the tracker's last step (``T_dst_src`` None: the last frame passed through
        unrestored, no pose being accepted); None before the first estimate and with ``pose="calibration"``."""
        return self._pose_state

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
        if self.pose == "calibration" and cal is not self._pipeline.calibration:
            self._pipeline.set_calibration(cal)
        restored = []
        for frame, frame_depth in zip(rgb, depth, strict=True):
            if frame_depth.shape != size:
                frame_depth = cv2.resize(frame_depth, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
            if self.pose == "estimated" and not self._track(frame, frame_depth, cal):
                h, w = self._base.dst_size
                restored.append(cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA) if (h, w) != size else frame)
                continue
            restored.append(self._pipeline.step(frame, frame_depth).image)
        observation[key] = uint8_to_images(np.stack(restored), image, batched)
        return observation

    def _track(self, frame: np.ndarray, depth: np.ndarray, cal: Calibration) -> bool:
        """Keep, find or re-find the pose for one frame (uint8 (H, W, 3), float32 (H, W) metres) and give it to
        the pipeline; False when no pose is in use for this frame."""
        if self._tracker is None or not np.array_equal(self._tracker.K_src, cal.K_src):
            assert self._pose_frames is not None
            refs, depths = self._pose_frames
            self._tracker = PoseTracker(refs, cal.K_dst, cal.K_src, dst_size=cal.dst_size, reference_depths=depths)
            self._since_try = 0
        tracker = self._tracker
        if tracker.T_dst_src is None:
            self._since_try += 1
            if self._since_try < self.pose_every and self._pose_state is not None:
                return False
            self._since_try = 0
        state = tracker.step(frame, depth)
        previous, self._pose_state = self._pose_state, state
        if state.changed or previous is None or previous.status != state.status:
            warn = state.status in (TrackStatus.REFUSED, TrackStatus.LOST)
            log.log(logging.WARNING if warn else logging.INFO, "r2c_restore: %s", state.message)
        if state.T_dst_src is None:
            return False
        if state.changed:
            self._pipeline.set_calibration(tracker.calibration())
        return True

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
            "pose_references": self.pose_references,
            "pose_reference_depths": self.pose_reference_depths,
            "pose_every": self.pose_every,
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

