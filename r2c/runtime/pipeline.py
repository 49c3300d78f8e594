"""The robot step: shifted RGB-D + calibration in, restored training-view image out (numpy, OpenCV, ORT only).

    rgb, depth (shifted external camera) --reproject--> training-view re-render (holes black) + valid mask
                                          --Restorer--> restored training view, fed to the policy
                      (reference-guided models also get a reference frame of the training camera)

Each stage is timed (wall clock, milliseconds) so a robot can log what the view restoration adds per step.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from r2c.errors import R2CError
from r2c.runtime.beside import run_beside
from r2c.runtime.depth_clean import DepthCleanConfig, clean_depth
from r2c.runtime.keep_valid import KEEP_VALID_BELOW, keep_valid_pixels
from r2c.runtime.reference import MIN_REFERENCE_AGREEMENT, usable_reference
from r2c.runtime.reproject import (
    INTERPOLATIONS,
    RUNTIME_INTERPOLATION,
    RUNTIME_VISIBILITY_CHECK,
    Reprojection,
    _check_images,
    _check_size,
    reproject,
)
from r2c.runtime.restorer import Restorer
from r2c.runtime.shading import DEFAULT_SHADING, ShadingConfig, correct_shading


@dataclass(frozen=True)
class Calibration:
    """Where the shifted camera is relative to the training camera.

    K_src: 3x3 intrinsics of the shifted (current) camera. K_dst: 3x3 intrinsics of the training camera.
    T_dst_src: 4x4 rigid transform from shifted-camera to training-camera coordinates (metres).
    dst_size: (height, width) of the training view in pixels (what the policy was trained on).

    Checked at construction (so a bad calibration file fails when loaded, not at the first robot step): finite
    values, pinhole intrinsics (fx, fy > 0, last row [0, 0, 1]), a rigid pose (last row [0, 0, 0, 1], rotation
    orthonormal within :data:`ROTATION_TOLERANCE` with determinant +1) and two positive integers for the size.
    A rotation within that tolerance but not within :func:`r2c.runtime.reproject`'s stricter one (e.g. one
    written with 4 decimals) is replaced by its nearest rotation, so the re-render accepts it.
    """

    K_src: np.ndarray
    K_dst: np.ndarray
    T_dst_src: np.ndarray
    dst_size: tuple[int, int]

    def __post_init__(self) -> None:
        for name, shape in (("K_src", (3, 3)), ("K_dst", (3, 3)), ("T_dst_src", (4, 4))):
            try:
                value = np.asarray(getattr(self, name), dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise R2CError(f"calibration {name} must be a {shape[0]}x{shape[1]} matrix of numbers.") from err
            if value.shape != shape:
                raise R2CError(f"calibration {name} must be {shape[0]}x{shape[1]}, got shape {value.shape}.")
            # NaN/inf passed every check below and failed only inside reproject, at the first robot step.
            if not np.all(np.isfinite(value)):
                raise R2CError(f"calibration {name} contains NaN or infinite values.")
            object.__setattr__(self, name, value)
        for name in ("K_src", "K_dst"):
            k = getattr(self, name)
            if k[0, 0] <= 0 or k[1, 1] <= 0 or k[1, 0] != 0 or not np.allclose(k[2], (0.0, 0.0, 1.0)):
                raise R2CError(
                    f"calibration {name} must be pinhole intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
                    "fx, fy > 0."
                )
        object.__setattr__(self, "T_dst_src", _rigid(self.T_dst_src))
        try:
            size = _check_size(self.dst_size)
        except R2CError as err:
            raise R2CError(f"calibration {err}") from None  # same sentence as reproject's, named as calibration
        object.__setattr__(self, "dst_size", size)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Calibration:
        """From ``{"K_src": 3x3, "K_dst": 3x3, "T_dst_src": 4x4, "dst_size": [H, W]}`` (nested lists)."""
        if not isinstance(data, dict):
            raise R2CError(f"a calibration must be a JSON object with K_src, K_dst, T_dst_src and dst_size, got "
                           f"{type(data).__name__}.")  # fmt: skip
        missing = [k for k in ("K_src", "K_dst", "T_dst_src", "dst_size") if k not in data]
        if missing:
            raise R2CError(f"calibration is missing {', '.join(missing)}.")
        return cls(data["K_src"], data["K_dst"], data["T_dst_src"], data["dst_size"])  # __post_init__ checks all

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """Read a calibration JSON file (the format of :meth:`to_dict`)."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError) as err:
            raise R2CError(f"cannot read calibration {path}: {err}") from err

    def to_dict(self) -> dict[str, Any]:
        return {
            "K_src": self.K_src.tolist(),
            "K_dst": self.K_dst.tolist(),
            "T_dst_src": self.T_dst_src.tolist(),
            "dst_size": list(self.dst_size),
        }


# How far a calibration's rotation may be from orthonormal (max |R R^T - I|) and still be taken as a rotation.
ROTATION_TOLERANCE = 1e-3
_REPROJECT_TOLERANCE = 1e-5  # what r2c.runtime.reproject accepts as it is (its _check_pose)


def _rigid(T: np.ndarray) -> np.ndarray:
    """float64 (4, 4) ``T`` checked as a rigid transform; a rotation off by at most ROTATION_TOLERANCE (rounded
    decimals) is snapped to the nearest proper rotation (SVD) so that reproject accepts it at every step."""
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0)):
        raise R2CError(f"calibration T_dst_src must have the last row [0, 0, 0, 1], got {T[3].tolist()}.")
    rot = T[:3, :3]
    error = float(np.abs(rot @ rot.T - np.eye(3)).max())
    if error > ROTATION_TOLERANCE or np.linalg.det(rot) <= 0:
        raise R2CError(
            f"calibration T_dst_src is not rigid: its rotation must be orthonormal with determinant +1 (off by "
            f"{error:.2g}, determinant {np.linalg.det(rot):.3g})."
        )
    if error <= _REPROJECT_TOLERANCE:
        return T  # unchanged: a saved calibration round-trips exactly
    u, _, vt = np.linalg.svd(rot)
    out = T.copy()
    out[:3, :3] = u @ vt
    return out


@dataclass(frozen=True)
class StepResult:
    """One restored view.

    image: uint8 (H', W', 3) restored training-view RGB (what the policy sees).
    latency_ms: wall-clock milliseconds of ``reproject``, ``restore`` and ``total`` (the whole step).
    reprojection: the intermediate re-render (image with black holes, valid mask, depth, filled mask) when
        asked for with ``return_intermediate=True``, else None.
    """

    image: np.ndarray
    latency_ms: dict[str, float] = field(default_factory=dict)
    reprojection: Reprojection | None = None
    # the reference's agreement with the re-render (None: none given; 0.0 also when the re-render had no
    # comparable area, e.g. an all-invalid depth frame: then no reference is used)
    reference_agreement: float | None = None
    reference_used: bool = False  # False when there was none or it did not fit the view (see usable_reference)
    fallback_used: bool = False  # True when the pipeline's image-only fallback model restored this view

    @property
    def rerender(self) -> np.ndarray | None:
        """The re-rendered image before restoration (uint8, holes black), if kept."""
        return None if self.reprojection is None else self.reprojection.image

    @property
    def valid(self) -> np.ndarray | None:
        """Bool (H', W') mask of re-rendered pixels (False = hole the restorer filled), if kept."""
        return None if self.reprojection is None else self.reprojection.valid


def restore_rendered(
    restorer: Restorer, image: np.ndarray, valid: np.ndarray, reference: np.ndarray | None, *,
    fallback: Restorer | None = None, shading: ShadingConfig | None = DEFAULT_SHADING,
    keep_valid_below: float = KEEP_VALID_BELOW, shaded: np.ndarray | None = None,
) -> tuple[np.ndarray, bool]:
    """Restore one re-render as :class:`RestorePipeline` does: the restoration step on its own, shared with
    ``r2c eval`` so that both measure and run the same thing.

    image: uint8 (H, W, 3) re-render; valid: bool (H, W) its valid mask; reference: uint8 (H, W, 3) training-camera
    frame that already passed the agreement gate, or None. A reference-guided ``restorer`` left without a reference
    hands the view to the image-only ``fallback`` when there is one; with a reference, the valid pixels first get
    its ``shading`` (None = as re-rendered). An image-only restoration keeps the re-render's valid pixels when fewer
    than ``keep_valid_below`` of the pixels are missing. Each model gets the inputs it takes (``Restorer.inputs``).
    ``shaded``: ``correct_shading(image, valid, reference, shading)`` when the caller computed it already (beside
    the gate, :class:`RestorePipeline`); None = computed here.
    Returns the uint8 (H, W, 3) restored view and whether the fallback restored it.
    """
    inputs = getattr(restorer, "inputs", ("image",))  # duck-typed restorers may predate the inputs
    use_fallback = fallback is not None and "reference" in inputs and reference is None
    if use_fallback:
        assert fallback is not None
        restorer, inputs = fallback, fallback.inputs
    given = {"valid": valid} if "valid" in inputs else {}
    if "reference" not in inputs:
        return keep_valid_pixels(image, valid, restorer.restore(image, **given), keep_valid_below), use_fallback
    if reference is not None and shading is not None:
        image = shaded if shaded is not None else correct_shading(image, valid, reference, shading)
    return restorer.restore(image, reference=reference, **given), use_fallback


class RestorePipeline:
    """Reprojection followed by R2C restoration, with per-stage latency.

    Args:
        restorer: a :class:`Restorer` or the path of an exported .onnx model.
        calibration: the camera geometry (see :class:`Calibration`); replace it with :meth:`set_calibration`.
        max_gap, depth_tolerance: crack closing of :func:`r2c.runtime.reproject`.
        visibility_check: drop to holes the re-rendered pixels that a surface the moved camera never saw may
            hide (:func:`r2c.runtime.visibility.unseen_occlusion`, 1-2.5 ms at 224x224); without it the z-buffer
            shows the background through such surfaces, confidently wrong. On by default.
        interpolation: how re-rendered pixels get their colour (:func:`r2c.runtime.reproject`): ``"bilinear"``
            (default) reads each surface point at its sub-pixel position in the moved camera's image (~1 ms at
            224x224; +0.2-1.0 dB after restoration on our development views), ``"nearest"`` keeps the splat's.
        threads: ONNX Runtime intra-op threads when ``restorer`` is a path (None = ORT default).
        reference: uint8 (H', W', 3) frame of the training camera (e.g. from ``r2c reference``), given to models
            that take one (``"reference" in restorer.inputs``); None = no reference. Replace it with
            :meth:`set_reference`.
        reference_min_agreement: a reference agreeing with less of the re-render's valid area than this
            (:func:`r2c.runtime.reference.reference_agreement`, ~1 ms) is not used for that step, so a frame of
            another scene is never copied into the holes; ``StepResult.reference_used`` reports it.
        depth_cleaning: clean real sensor depth before the re-render (flying pixels, small holes;
            :func:`r2c.runtime.depth_clean.clean_depth`, ~5-7 ms CPU at 224x224); None = use it as it is.
        fallback: an image-only model (a :class:`Restorer` or .onnx path) that restores the steps where a
            reference-guided ``restorer`` gets no usable reference: such a model is trained for the
            no-reference case only and does better there than the reference model run without one.
        shading: before a reference-guided model restores a step with a usable reference, the re-render's valid
            pixels get the reference's low-pass shading (:func:`r2c.runtime.shading.correct_shading`, ~2 ms): a
            moved camera sees surfaces under another light; None = leave them as re-rendered.
        keep_valid_below: when an image-only model (``restorer`` or ``fallback``) restores a step with fewer than
            this share of pixels missing, the re-render's valid pixels are kept and only the holes come from the
            model (:func:`r2c.runtime.keep_valid.keep_valid_pixels`): after a small move they are right already.
            0 = always the model's output.
        parallel: run the stages of a step that do not depend on each other on a second thread
            (:mod:`r2c.runtime.beside`): the visibility check beside the sub-pixel colour, the reference's
            shading correction beside its agreement gate. 1-2 ms less per step at 224x224 when a second core is
            free; the same outputs. False = everything on the calling thread.

    The re-render's valid mask is passed to every model that takes one.
    """

    def __init__(
        self,
        restorer: Restorer | str | os.PathLike[str],
        calibration: Calibration,
        *,
        max_gap: int = 2,
        depth_tolerance: float = 0.03,
        visibility_check: bool = RUNTIME_VISIBILITY_CHECK,
        interpolation: str = RUNTIME_INTERPOLATION,
        threads: int | None = None,
        reference: np.ndarray | None = None,
        reference_min_agreement: float = MIN_REFERENCE_AGREEMENT,
        depth_cleaning: DepthCleanConfig | None = None,
        fallback: Restorer | str | os.PathLike[str] | None = None,
        shading: ShadingConfig | None = DEFAULT_SHADING,
        keep_valid_below: float = KEEP_VALID_BELOW,
        parallel: bool = True,
    ) -> None:
        self.parallel = bool(parallel)
        if not 0.0 <= keep_valid_below <= 1.0:
            raise R2CError(f"keep_valid_below is a share of pixels in [0, 1], got {keep_valid_below}.")
        self.keep_valid_below = float(keep_valid_below)
        if shading is not None and not isinstance(shading, ShadingConfig):
            raise R2CError(f"shading must be a ShadingConfig or None, got {type(shading).__name__}.")
        self.shading = shading
        self.reference_min_agreement = float(reference_min_agreement)
        self.depth_cleaning = depth_cleaning
        self.restorer = restorer if isinstance(restorer, Restorer) else Restorer(restorer, threads=threads)
        if not isinstance(calibration, Calibration):
            raise R2CError(f"calibration must be a Calibration, got {type(calibration).__name__}.")
        if fallback is not None and not isinstance(fallback, Restorer):
            fallback = Restorer(fallback, threads=threads)
        self.fallback = fallback
        if self.fallback is not None and "reference" in self.fallback.inputs:
            raise R2CError("the fallback model must be an image-only model (it restores the steps with no reference).")
        self.calibration = calibration
        self.max_gap = max_gap
        self.depth_tolerance = depth_tolerance
        self.visibility_check = bool(visibility_check)
        if interpolation not in INTERPOLATIONS:
            raise R2CError(f"interpolation takes one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}.")
        self.interpolation = interpolation
        self.reference: np.ndarray | None = None
        self.set_reference(reference)

    def set_reference(self, reference: np.ndarray | None) -> None:
        """Use ``reference`` (uint8 (H', W', 3) at the calibration's ``dst_size``, or None) from the next step on."""
        if reference is not None:
            h, w = self.calibration.dst_size
            if not isinstance(reference, np.ndarray) or reference.dtype != np.uint8 or reference.shape != (h, w, 3):
                desc = f"{reference.dtype} {reference.shape}" if isinstance(reference, np.ndarray) else type(reference)
                raise R2CError(f"the reference must be a uint8 ({h}, {w}, 3) training-camera frame, got {desc}.")
        self.reference = reference

    def set_calibration(self, calibration: Calibration) -> None:
        """Use a new camera geometry from the next step on (e.g. after re-estimating the camera pose)."""
        if not isinstance(calibration, Calibration):
            raise R2CError(f"calibration must be a Calibration, got {type(calibration).__name__}.")
        self.calibration = calibration

    def rerender(self, rgb: np.ndarray, depth: np.ndarray) -> Reprojection:
        """Only the geometric stage: the shifted RGB-D re-rendered in the training camera."""
        cal = self.calibration
        return reproject(
            rgb, depth, cal.K_src, cal.K_dst, cal.T_dst_src, cal.dst_size,
            max_gap=self.max_gap, depth_tolerance=self.depth_tolerance, visibility_check=self.visibility_check,
            interpolation=self.interpolation, parallel=self.parallel,
        )

    def step(self, rgb: np.ndarray, depth: np.ndarray, *, return_intermediate: bool = False) -> StepResult:
        """Restore one observation of the shifted camera.

        Args:
            rgb: uint8 (H, W, 3) RGB of the shifted camera, H, W >= 1.
            depth: float (H, W) or (H, W, 1) z-depth in metres aligned with ``rgb`` (<= 0, NaN, inf = no
                measurement). An all-invalid frame (a dropped depth frame, a covered lens) is restored without
                a reference (``reference_used`` False; the fallback model restores it when there is one).
            return_intermediate: also return the re-render (image, valid mask, depth).

        Returns:
            :class:`StepResult` with the uint8 (H', W', 3) restored view and the stage latencies in ms.

        Raises:
            R2CError: on an empty frame or a wrong dtype or shape (one sentence naming it).
        """
        t0 = time.perf_counter()
        # Check first: an empty frame reached OpenCV raw in the depth cleaning (an assertion, not a sentence).
        rgb, depth = _check_images(rgb, depth)
        if self.depth_cleaning is not None:
            depth = clean_depth(depth, self.depth_cleaning, rgb)
        tc = time.perf_counter()
        rendered = self.rerender(rgb, depth)
        t1 = time.perf_counter()
        reference, agreement, shaded = None, None, None
        if "reference" in self.restorer.inputs:
            pending = None
            if self.parallel and self.reference is not None and self.shading is not None:
                # What the model gets if the gate keeps the reference, computed while the gate decides.
                pending = run_beside(correct_shading, rendered.image, rendered.valid, self.reference, self.shading)
            reference, agreement = usable_reference(
                rendered.image, rendered.valid, self.reference, self.reference_min_agreement
            )
            shaded = None if pending is None else pending.result()
        restored, fallback = restore_rendered(
            self.restorer, rendered.image, rendered.valid, reference, fallback=self.fallback, shading=self.shading,
            keep_valid_below=self.keep_valid_below, shaded=shaded,
        )
        t2 = time.perf_counter()
        latency = {"reproject": (t1 - tc) * 1e3, "restore": (t2 - t1) * 1e3, "total": (t2 - t0) * 1e3}
        if self.depth_cleaning is not None:
            latency["clean"] = (tc - t0) * 1e3
        return StepResult(
            image=restored, latency_ms=latency, reprojection=rendered if return_intermediate else None,
            reference_agreement=agreement, reference_used=reference is not None, fallback_used=fallback,
        )  # fmt: skip

    __call__ = step
