"""What the policy sees under each rollout condition: the moved camera's view, raw or re-rendered and restored.

One :class:`ViewCondition` per condition; :meth:`ViewCondition.start` is called on the first frame of an
episode (it fixes the camera pose, true or estimated, and picks a reference frame), then the condition is called
on every frame. A condition whose pose estimate was refused falls back to the raw view until an estimate is
accepted (it retries every few frames), and says so in its report.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.libero.env import RGBD
from r2c.runtime.inpaint import telea
from r2c.runtime.pipeline import Calibration, RestorePipeline
from r2c.runtime.pose import estimate_pose, pose_error
from r2c.runtime.reference import pick_reference
from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK, reproject
from r2c.runtime.restorer import Restorer

# Restoration methods; each may run with the true or the estimated camera pose.
METHODS: dict[str, str] = {
    "raw": "the moved camera's image as it is",
    "rerender": "re-render into the training camera, holes left black (the paper's view without R2C)",
    "telea": "re-render into the training camera + OpenCV Telea inpainting of the holes",
    "r2c": "re-render + image-only R2C (valid mask as input)",
    "r2c-ref": "re-render + reference-guided R2C, reference picked from training-dataset frames",
}
ESTIMATED_SUFFIX = "-est"  # condition name of a method run with the estimated pose, e.g. "r2c-ref-est"
POSE_RETRY_FRAMES = 5


def parse_condition(name: str) -> tuple[str, bool]:
    """``"r2c-ref-est"`` -> ("r2c-ref", True); unknown names raise ``R2CError``."""
    estimated = name.endswith(ESTIMATED_SUFFIX)
    method = name[: -len(ESTIMATED_SUFFIX)] if estimated else name
    if method not in METHODS or (estimated and method == "raw"):
        known = list(METHODS) + [m + ESTIMATED_SUFFIX for m in METHODS if m != "raw"]
        raise R2CError(f"unknown rollout condition '{name}'; choose from: {', '.join(known)}.")
    return method, estimated


@dataclass
class ViewReport:
    """What a condition did in one episode."""

    pose_ok: bool = True
    pose_frame: int | None = 0  # frame at which the pose used was found (None: never)
    rotation_error_deg: float | None = None
    translation_error_m: float | None = None
    raw_frames: int = 0  # frames shown raw because no pose was accepted yet
    reference_agreement: float | None = None
    restore_ms: list[float] = field(default_factory=list)


class ViewCondition:
    """One condition's view transform.

    Args:
        name: condition name (:data:`METHODS`, optionally with :data:`ESTIMATED_SUFFIX`).
        K: (3, 3) intrinsics of the training camera (the moved camera has the same lens).
        size: (H, W) of the training view.
        restorer: the R2C model of ``r2c`` / ``r2c-ref`` (None for raw and telea).
        references: uint8 (H, W, 3) training-camera frames: candidates for the reference and the pose.
        pose_references: how many of ``references`` the pose estimator matches against.
        fallback: image-only model that restores the frames where ``r2c-ref`` finds no usable reference.
        reference_depths: float32 (H, W) metres, one per reference (or None): the pose estimator then
            registers the moved camera's depth against them too (``estimate_pose(reference_depths=...)``).
    """

    def __init__(
        self,
        name: str,
        K: np.ndarray,
        size: tuple[int, int],
        restorer: Restorer | None = None,
        references: Sequence[np.ndarray] = (),
        pose_references: int = 2,
        fallback: Restorer | None = None,
        reference_depths: Sequence[np.ndarray] | None = None,
    ) -> None:
        self.name = name
        self.method, self.estimated = parse_condition(name)
        if self.method in ("r2c", "r2c-ref") and restorer is None:
            raise R2CError(f"condition '{name}' needs an R2C model.")
        if (self.method == "r2c-ref" or self.estimated) and not references:
            raise R2CError(f"condition '{name}' needs training-camera reference frames.")
        self.K, self.size = np.asarray(K, np.float64), size
        self._pose_reference_count = max(1, pose_references)
        self.set_references(references, reference_depths)
        self._pipeline = (
            None if restorer is None else RestorePipeline(restorer, self._calibration(np.eye(4)), fallback=fallback)
        )
        self._T: np.ndarray | None = None
        self._T_true = np.eye(4)
        self._frame = 0
        self.report = ViewReport()

    def set_references(
        self, references: Sequence[np.ndarray], reference_depths: Sequence[np.ndarray] | None = None
    ) -> None:
        """Offer ``references`` (uint8 (H, W, 3) training-camera frames, with their float32 (H, W) metre
        ``reference_depths`` or None) from the next episode on."""
        if (self.method == "r2c-ref" or self.estimated) and not references:
            raise R2CError(f"condition '{self.name}' needs training-camera reference frames.")
        self.references = list(references)
        self.pose_references = self.references[: self._pose_reference_count]
        self.pose_reference_depths = (
            None if reference_depths is None else list(reference_depths)[: self._pose_reference_count]
        )

    def _calibration(self, T: np.ndarray) -> Calibration:
        return Calibration(self.K, self.K, T, self.size)

    def start(self, view: RGBD, T_dst_src_true: np.ndarray) -> None:
        """Begin an episode on its first frame; ``T_dst_src_true`` is the simulator's moved-to-nominal transform."""
        self.report = ViewReport()
        self._frame = 0
        self._T_true = np.asarray(T_dst_src_true, np.float64)
        self._T = None
        if self.method == "raw":
            return
        if self.estimated:
            self._try_pose(view, 0)
        else:
            self._use_pose(self._T_true, view)

    def _try_pose(self, view: RGBD, frame: int) -> None:
        """Estimate the pose on ``view``, the episode's frame ``frame`` (0 = the first), and use it if accepted."""
        estimate = estimate_pose(view.rgb, view.depth, view.K, self.pose_references, self.K,
                                 reference_depths=self.pose_reference_depths)  # fmt: skip
        if estimate.ok:
            self._use_pose(estimate.T_dst_src, view)
            self.report.pose_frame = frame
            rot, trans = pose_error(estimate.T_dst_src, self._T_true)
            self.report.rotation_error_deg, self.report.translation_error_m = float(rot), float(trans)
        else:
            self.report.pose_ok, self.report.pose_frame = False, None

    def _use_pose(self, T: np.ndarray, view: RGBD) -> None:
        self._T = T
        self.report.pose_ok = True
        if self._pipeline is not None:
            self._pipeline.set_calibration(self._calibration(T))
            if self.method == "r2c-ref":
                first = self._pipeline.rerender(view.rgb, view.depth)
                choice = pick_reference(first.image, first.valid, self.references)
                self._pipeline.set_reference(self.references[choice.index])
                self.report.reference_agreement = float(choice.score)

    def __call__(self, view: RGBD) -> np.ndarray:
        """The uint8 (H, W, 3) image the policy gets for this frame of the moved camera."""
        frame, self._frame = self._frame, self._frame + 1
        if self.method == "raw":
            return view.rgb
        if self._T is None and self.estimated and frame % POSE_RETRY_FRAMES == 0 and frame > 0:
            self._try_pose(view, frame)  # the frame this view is, not self._frame (already the next one)
        if self._T is None:
            self.report.raw_frames += 1
            return view.rgb
        if self.method in ("telea", "rerender"):
            rendered = reproject(view.rgb, view.depth, self.K, self.K, self._T, self.size,
                                 visibility_check=RUNTIME_VISIBILITY_CHECK, interpolation=RUNTIME_INTERPOLATION)
            return rendered.image if self.method == "rerender" else telea(rendered.image, ~rendered.valid)
        assert self._pipeline is not None
        result = self._pipeline.step(view.rgb, view.depth)
        self.report.restore_ms.append(float(result.latency_ms["total"]))
        return result.image

    def summary(self) -> dict[str, Any]:
        """The report as plain JSON values."""
        r = self.report
        ms = float(np.median(r.restore_ms)) if r.restore_ms else None
        return {
            "pose_ok": r.pose_ok, "pose_frame": r.pose_frame, "rotation_error_deg": r.rotation_error_deg,
            "translation_error_m": r.translation_error_m, "raw_frames": r.raw_frames,
            "reference_agreement": r.reference_agreement, "restore_ms_median": ms,
        }  # fmt: skip
