"""The moved camera's pose from its RGB-D and nominal-view reference frames (markerless; numpy + OpenCV only).

    moved RGB-D ──SIFT──> keypoints lifted to 3D with the moved camera's depth
    references  ──SIFT──> 2D keypoints in the training camera          ──ratio test──> 3D-2D matches
    ──PnP-RANSAC (EPnP) + LM, pooled and per reference──> up to three distinct first poses
    ──direct alignment, coarse to fine: the moved view's pixels, lifted with its depth and moved by the pose,
      must land on the same grey level in the references (robust Gauss-Newton on the 6 pose parameters);
      pixels hidden behind another surface at that pose (z-test against the re-render of
      :func:`r2c.runtime.reproject`), pixels where the references disagree among themselves (what moves in
      this workspace) and large residuals (what moved since: Tukey weights) do not count──> refined pose
    ──verification: share of the final re-render's valid pixels whose grey level agrees with the best
      reference, the fitted pixels, their spread and the covered area──> confidence in [0, 1], ``ok`` or a
      refusal with its reason

Why align densely after matching: across a large viewpoint change SIFT leaves few, imprecise matches, most of
them on objects that moved; the direct alignment uses every textured static pixel (the table's grain, walls,
the robot's base) and so is precise where the first pose is merely close. The same re-render measured against
the references is the honest check of the result: a wrong pose does not make the re-render look like the
training view.

Reference frames are fixed on a robot, so their features are computed once (:class:`PoseEstimator`);
:func:`estimate_pose` keeps a small cache of estimators keyed by the references' bytes.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import cv2
import numpy as np

from r2c.errors import R2CError
from r2c.runtime.registration import (
    Agreement,
    GeometricRegistrar,
    RegistrationConfig,
    agreement,
    agreement_confidence,
    pose_distance,
    poses_apart,
)
from r2c.runtime.reproject import reproject


@dataclass(frozen=True)
class PoseConfig:
    """Settings of the markerless estimator (defaults tuned on the shifts-dev224 set, never on held-out views).

    Features: SIFT with ``features`` keypoints and ``contrast_threshold`` on images upsampled ``upsample``
    times, Lowe ratio ``ratio``. First pose: EPnP RANSAC at ``ransac_px`` (pixels of the training view),
    ``ransac_iterations``, at least ``min_inliers``; up to ``hypotheses`` distinct first poses are refined.
    Refinement: ``align_iterations`` Gauss-Newton steps per pyramid level. Acceptance: ``min_confidence``;
    the photometric agreement counts pixels within ``agree_levels`` 8-bit grey levels.

    With reference depths (the geometric path): ``polish`` aligns the accepted geometric pose photometrically
    and keeps the result when it stays within ``polish_max_deg`` / ``polish_max_m`` and raises the geometric
    agreement score by at least the factor ``polish_gain`` without lowering the colour correlation. Where the
    depth alone leaves directions free (a plane: a floor seen from far round), the best ``planar_candidates``
    geometric poses are aligned photometrically (the texture pins what the plane leaves free) and the best is
    accepted with at least ``planar_min_share`` of the training view agreeing in depth and colour and a colour
    correlation of ``planar_min_correlation`` (stricter than the geometric check's: on a plane, depth agrees
    almost anywhere).
    """

    features: int = 4000
    contrast_threshold: float = 0.01
    upsample: int = 2
    ratio: float = 0.75
    ransac_px: float = 1.5
    ransac_iterations: int = 1000
    min_inliers: int = 12
    hypotheses: int = 3
    agree_levels: float = 12.0
    align_iterations: int = 10
    occlusion_ratio: float = 1.02
    min_confidence: float = 0.65
    # Chosen on the ablation's shifts-dev224-og (docs/build-pairs.md): the polish took geometric poses 10-38 mm off
    # (fixtures placed a centimetre elsewhere at the references' moments) to 2-5 mm on textured floors; on faint
    # table grain it runs off, and the score test refuses that. On planes, right poses kept share >= 0.40 and
    # correlation >= 0.79, wrong ones share <= 0.20 and correlation <= 0.77.
    polish: bool = True
    polish_max_deg: float = 2.0
    polish_max_m: float = 0.04
    polish_gain: float = 1.005
    planar_candidates: int = 3
    planar_min_share: float = 0.3
    planar_min_correlation: float = 0.8


@dataclass(frozen=True)
class PoseEstimate:
    """The moved camera's pose and how far to trust it.

    Attributes:
        T_dst_src: float64 (4, 4), moved (source) camera -> training (destination) camera, metres, as for
            :func:`r2c.runtime.reproject`. Identity when nothing was found; never use it when ``ok`` is False.
        ok: True when the estimate passed verification (confidence at least the configured threshold).
        confidence: float in [0, 1] (see :func:`confidence_from`).
        reason: one sentence: what was found, or why the estimate was refused.
        inliers: tracked correspondences that support the final pose.
        agreement: share of the final re-render's valid pixels that agree with the best reference, [0, 1].
        coverage: share of the training view covered by the final re-render, [0, 1].
        details: timings (ms) and per-stage figures, for logs and benchmarks; ``refined`` lists every refined
            first pose as (T_dst_src, confidence), the chosen one among them.
    """

    T_dst_src: np.ndarray
    ok: bool
    confidence: float
    reason: str
    inliers: int = 0
    agreement: float = 0.0
    coverage: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------- small helpers


def _grey(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def _pose_matrix(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).ravel()
    return T


def _rvec_tvec(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0], T[:3, 3].reshape(3, 1).copy()


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) between two 4x4 rigid transforms."""
    d = np.linalg.inv(T_true) @ T_est
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos))), float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))


def _check_rgb(image: object, what: str) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        desc = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise R2CError(f"{what} must be a uint8 (H, W, 3) RGB image, got {desc}.")
    if image.shape[0] < 1 or image.shape[1] < 1:  # OpenCV would assert in cvtColor instead of saying so
        raise R2CError(f"{what} is empty ({image.shape[0]}x{image.shape[1]}); it needs at least one pixel.")
    return np.ascontiguousarray(image)


def _check_fits(k: np.ndarray, size: tuple[int, ...], k_name: str, what: str) -> None:
    """Refuse intrinsics ``k`` (3, 3) whose principal point lies outside the middle half of the image of ``size``
    (H, W) they belong to: they were calibrated at another image size, and the estimate would fail later with a
    misleading reason (too few matches, low agreement). Real cameras put it within a few % of the centre."""
    h, w = int(size[0]), int(size[1])
    cx, cy = float(k[0, 2]), float(k[1, 2])
    if abs(cx - (w - 1) / 2) > w / 4 or abs(cy - (h - 1) / 2) > h / 4:
        raise R2CError(
            f"{what} is {h}x{w} but {k_name} has its principal point at ({cx:g}, {cy:g}), far from that image's "
            f"centre: give {k_name} for images of {h}x{w} (r2c.runtime.reproject.scale_intrinsics rescales it)."
        )


def _check_k(k: object, what: str) -> np.ndarray:
    arr = np.asarray(k, dtype=np.float64)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)) or arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise R2CError(f"{what} must be a 3x3 pinhole intrinsic matrix with fx, fy > 0.")
    return arr


@dataclass
class _Features:
    points: np.ndarray  # float32 (N, 2), pixel coordinates at the original resolution
    descriptors: np.ndarray  # float32 (N, 128)


class _SiftExtractor:
    def __init__(self, config: PoseConfig) -> None:
        self.config = config
        self.sift = cv2.SIFT_create(nfeatures=config.features, contrastThreshold=config.contrast_threshold)

    def __call__(self, grey: np.ndarray, mask: np.ndarray | None = None) -> _Features:
        s = self.config.upsample
        big = cv2.resize(grey, None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR) if s != 1 else grey
        big_mask = None
        if mask is not None:
            big_mask = cv2.resize(
                mask.astype(np.uint8) * 255, (big.shape[1], big.shape[0]), interpolation=cv2.INTER_NEAREST
            )
        kps, desc = self.sift.detectAndCompute(big, big_mask)
        if desc is None or not kps:
            return _Features(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32))
        pts = np.array([kp.pt for kp in kps], np.float32)
        # cv2.resize maps pixel centres: original = (upsampled + 0.5) / s - 0.5
        pts = (pts + 0.5) / s - 0.5
        return _Features(pts, desc.astype(np.float32))


def _lift(
    points: np.ndarray, depth: np.ndarray, K: np.ndarray, edge_tolerance: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """3D points (M, 3) in the camera of ``depth`` for the pixel ``points`` (N, 2) with a reliable depth, and
    the bool (N,) mask of which. A point is dropped where its 3x3 neighbourhood spans more than
    ``edge_tolerance`` relative depth (a silhouette: the keypoint may belong to either surface)."""
    h, w = depth.shape
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    dmax = cv2.dilate(d, np.ones((3, 3), np.uint8))
    dmin = cv2.erode(np.where(d > 0, d, np.float32(1e9)).astype(np.float32), np.ones((3, 3), np.uint8))
    u = np.clip(np.rint(points[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(points[:, 1]).astype(int), 0, h - 1)
    z = d[v, u]
    keep = (z > 0) & (dmax[v, u] - dmin[v, u] < edge_tolerance * np.maximum(z, 1e-6))
    pts = points[keep].astype(np.float64)
    z = z[keep].astype(np.float64)
    x = (pts[:, 0] - K[0, 2] - K[0, 1] * (pts[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0] * z
    y = (pts[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1), keep


def _pnp_ransac(
    obj: np.ndarray, img: np.ndarray, K: np.ndarray, px: float, iterations: int, guess: np.ndarray | None = None
) -> tuple[np.ndarray | None, np.ndarray]:
    """EPnP RANSAC then LM on the inliers; (T (4, 4) or None, bool inlier mask (N,))."""
    n = len(obj)
    none = np.zeros(n, bool)
    if n < 6:
        return None, none
    obj32 = np.ascontiguousarray(obj, np.float64).reshape(-1, 1, 3)
    img32 = np.ascontiguousarray(img, np.float64).reshape(-1, 1, 2)
    try:
        if guess is not None:
            rvec, tvec = _rvec_tvec(guess)
            ok, rvec, tvec, idx = cv2.solvePnPRansac(
                obj32,
                img32,
                K,
                None,
                rvec,
                tvec,
                useExtrinsicGuess=True,
                iterationsCount=iterations,
                reprojectionError=px,
                confidence=0.999,
                flags=cv2.SOLVEPNP_ITERATIVE,
            )
        else:
            ok, rvec, tvec, idx = cv2.solvePnPRansac(
                obj32,
                img32,
                K,
                None,
                iterationsCount=iterations,
                reprojectionError=px,
                confidence=0.999,
                flags=cv2.SOLVEPNP_EPNP,
            )
    except cv2.error:
        return None, none
    if not ok or idx is None or len(idx) < 6:
        return None, none
    mask = np.zeros(n, bool)
    mask[idx.ravel()] = True
    with contextlib.suppress(cv2.error):  # LM may refuse a degenerate inlier set: keep the RANSAC pose
        rvec, tvec = cv2.solvePnPRefineLM(obj32[mask], img32[mask], K, None, rvec, tvec)
    T = _pose_matrix(rvec, tvec)
    # Re-score every correspondence with the refined pose: the inliers the final pose actually explains.
    proj = cv2.projectPoints(obj32, rvec, tvec, K, None)[0].reshape(-1, 2)
    err = np.linalg.norm(proj - img.reshape(-1, 2), axis=1)
    z = (obj @ T[:3, :3].T + T[:3, 3])[:, 2]
    return T, (err < px) & (z > 0)


def _spread(points: np.ndarray, size: tuple[int, int], cells: int = 4) -> float:
    """Share of a ``cells`` x ``cells`` grid over the image that holds at least one of ``points`` (N, 2)."""
    if len(points) == 0:
        return 0.0
    h, w = size
    cx = np.clip((points[:, 0] / w * cells).astype(int), 0, cells - 1)
    cy = np.clip((points[:, 1] / h * cells).astype(int), 0, cells - 1)
    return len(np.unique(cy * cells + cx)) / (cells * cells)


def _exp_se3(xi: np.ndarray) -> np.ndarray:
    """4x4 rigid transform of the twist ``xi`` = (omega, v) (first-order translation is enough for GN steps)."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(xi[:3].reshape(3, 1))[0]
    T[:3, 3] = xi[3:]
    return T


def _textured(grey: np.ndarray, levels_per_px: float = 6.0) -> np.ndarray:
    """Bool (H, W): pixels whose blurred grey gradient exceeds ``levels_per_px`` 8-bit levels per pixel."""
    g = cv2.GaussianBlur(grey, (3, 3), 0).astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    mag = np.hypot(gx, gy)
    return mag > levels_per_px


def _static_masks(greys: list[np.ndarray], levels: float = 16.0, grow: int = 7) -> list[np.ndarray]:
    """Per reference, uint8 (H, W) 1 where its content agrees with another reference (blurred grey within
    ``levels``; disagreement grown by ``grow`` pixels): what did not move between the references' moments,
    most likely the static workspace. All ones with a single reference (nothing to compare with)."""
    if len(greys) < 2:
        return [np.ones_like(greys[0])]
    blurred = [cv2.GaussianBlur(g, (5, 5), 0).astype(np.int16) for g in greys]
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
    out = []
    for k, b in enumerate(blurred):
        agree = np.zeros(b.shape, bool)
        for j, o in enumerate(blurred):
            if j != k:
                agree |= np.abs(b - o) < levels
        moved = cv2.dilate((~agree).astype(np.uint8), kernel)
        out.append((1 - moved).astype(np.uint8))
    return out


def _sample(images: tuple[np.ndarray, ...], u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """Bilinear samples (float64 (N,)) of float32 images at pixel positions ``u``, ``v`` (N,)."""
    n = len(u)
    cols = 1024  # cv2.remap wants maps narrower than 32767 columns: fold the points into rows
    pad = (-n) % cols
    mu = np.pad(u.astype(np.float32), (0, pad)).reshape(-1, cols)
    mv = np.pad(v.astype(np.float32), (0, pad)).reshape(-1, cols)
    return [cv2.remap(im, mu, mv, cv2.INTER_LINEAR).ravel()[:n].astype(np.float64) for im in images]


def _gauss_newton_step(X, Is, refs, K, T, tukey_c: float = 4.685):
    """One robust Gauss-Newton step of the photometric error; (xi (6,) or None, (inliers, spread))."""
    Y = X @ T[:3, :3].T + T[:3, 3]
    z = Y[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = K[0, 0] * Y[:, 0] / zs + K[0, 2]
    v = K[1, 1] * Y[:, 1] / zs + K[1, 2]
    Js, rs, uvs = [], [], []
    ws = []
    for img, gx, gy, static in refs:
        h, w = img.shape
        inside = front & (u >= 1) & (u <= w - 2) & (v >= 1) & (v <= h - 2)
        if inside.sum() < 50:
            continue
        Ir, Gx, Gy, St = _sample((img, gx, gy, static), u[inside], v[inside])
        ws.append(St)
        Yi, zi = Y[inside], z[inside]
        a = Gx * K[0, 0] / zi
        b = Gy * K[1, 1] / zi
        c = -(a * Yi[:, 0] + b * Yi[:, 1]) / zi
        dY = np.stack([a, b, c], 1)  # d(residual)/dY
        # dY/d(omega) = -[Y]x  ->  dr/domega = Y x dY ; dr/dv = dY
        Jw = np.cross(Yi, dY)
        Js.append(np.concatenate([Jw, dY], 1))
        rs.append(Ir - Is[inside])
        uvs.append(np.stack([u[inside] / w, v[inside] / h], 1))
    if not Js:
        return None, (0, 0.0)
    J = np.concatenate(Js)
    r = np.concatenate(rs)
    sigma = 1.4826 * np.median(np.abs(r)) + 1.0
    x = r / (tukey_c * sigma)
    wgt = np.where(np.abs(x) < 1, (1 - x**2) ** 2, 0.0) * np.concatenate(ws)
    H = (J * wgt[:, None]).T @ J
    g = (J * wgt[:, None]).T @ r
    try:
        xi = -np.linalg.solve(H + 1e-6 * np.eye(6) * np.trace(H), g)
    except np.linalg.LinAlgError:
        return None, (0, 0.0)
    good = wgt > 0.5
    return xi, (good, np.concatenate(uvs))


def confidence_from(agreement: float, inliers: int, spread: float, coverage: float) -> float:
    """Confidence in [0, 1] of a refined pose.

    ``agreement``: share of the re-render's textured static pixels agreeing with the best reference (the
    dominant term: a wrong pose does not put the edges of the workspace where the training view has them;
    0.6 or less gives 0, 0.85 or more 1); ``inliers``: tracked correspondences supporting the
    pose; ``spread``: share of a 4x4 image grid holding inliers (a pose fixed by one corner of the image is
    weak); ``coverage``: share of the training view the re-render covers. Each term saturates; the product
    is low when any one of them is.
    """
    a = float(np.clip((agreement - 0.6) / 0.25, 0.0, 1.0))
    n = float(np.clip(inliers / 80.0, 0.0, 1.0))
    s = float(np.clip(spread / 0.4, 0.0, 1.0))
    c = float(np.clip(coverage / 0.25, 0.0, 1.0))
    return float(a * np.sqrt(n) * np.sqrt(s) * np.sqrt(c))


def _check_reference_depths(depths: object, references: list[np.ndarray]) -> list[np.ndarray]:
    """The references' depths as float32 (H', W') metres, one per reference, each with some valid value."""
    if isinstance(depths, np.ndarray) and depths.ndim == 2:
        depths = [depths]
    if not isinstance(depths, Sequence | np.ndarray) or len(depths) != len(references):
        n = len(depths) if isinstance(depths, Sequence | np.ndarray) else type(depths).__name__
        raise R2CError(f"reference_depths must hold one depth map per reference ({len(references)}), got {n}.")
    out = []
    for k, (d, r) in enumerate(zip(depths, references, strict=True)):
        if not isinstance(d, np.ndarray) or d.dtype.kind != "f" or d.shape != r.shape[:2]:
            desc = f"{d.dtype} {d.shape}" if isinstance(d, np.ndarray) else type(d).__name__
            raise R2CError(f"reference depth {k} must be a float (H, W) array in metres of its reference's size "
                           f"{r.shape[0]}x{r.shape[1]}, got {desc}.")  # fmt: skip
        if not np.any(np.isfinite(d) & (d > 0)):
            raise R2CError(f"reference depth {k} has no valid value (all <= 0, NaN or inf).")
        out.append(np.ascontiguousarray(d, np.float32))
    return out


# ----------------------------------------------------------------------------------------------- the estimator


class PoseEstimator:
    """Markerless pose of a moved camera against fixed nominal-view references.

    Args:
        references: uint8 (H', W', 3) RGB frames of the training camera (one or more; other moments of the
            same workspace: what moved since is tolerated), all of the same size.
        K_dst: (3, 3) intrinsics of the training camera.
        config: :class:`PoseConfig`.

    ``estimate(rgb, depth, K_src)`` returns a :class:`PoseEstimate`; reference features are computed once here.
    """

    def __init__(
        self,
        references: Sequence[np.ndarray],
        K_dst: np.ndarray,
        config: PoseConfig | None = None,
        *,
        reference_depths: Sequence[np.ndarray] | None = None,
        registration: RegistrationConfig | None = None,
    ) -> None:
        if isinstance(references, np.ndarray) and references.ndim == 3:
            references = [references]
        refs = [_check_rgb(r, f"reference {i}") for i, r in enumerate(references)]
        if not refs:
            raise R2CError("estimate_pose needs at least one reference frame of the training camera.")
        if any(r.shape != refs[0].shape for r in refs):
            raise R2CError("all reference frames must have the same size (the training view's).")
        self.config = config or PoseConfig()
        self.K_dst = _check_k(K_dst, "K_dst")
        _check_fits(self.K_dst, refs[0].shape, "K_dst", "the reference")
        self.references = refs
        self.size = refs[0].shape[:2]
        self.greys = [_grey(r) for r in refs]
        self.static = _static_masks(self.greys)
        self.textured = [_textured(g) for g in self.greys]
        self._extract = _SiftExtractor(self.config)
        self.features = [self._extract(g) for g in self.greys]
        self._matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.geometry: GeometricRegistrar | None = None
        if reference_depths is not None:
            depths = _check_reference_depths(reference_depths, refs)
            self.geometry = GeometricRegistrar(refs, depths, self.K_dst, registration)

    # ----- stage 1: feature matches -> first poses
    def _matches(self, moved: _Features, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """3D (moved camera) / 2D (training view) pairs from every reference, and the reference index of each."""
        objs, imgs, which = [], [], []
        for k, ref in enumerate(self.features):
            if len(ref.descriptors) < 2 or len(moved.descriptors) < 2:
                continue
            pairs = self._matcher.knnMatch(moved.descriptors, ref.descriptors, k=2)
            good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.config.ratio * p[1].distance]
            if not good:
                continue
            qi = np.array([m.queryIdx for m in good])
            ti = np.array([m.trainIdx for m in good])
            objs.append(xyz[qi])
            imgs.append(ref.points[ti])
            which.append(np.full(len(good), k))
        if not objs:
            return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, int)
        return np.concatenate(objs), np.concatenate(imgs).astype(np.float64), np.concatenate(which)

    def _first_poses(self, obj: np.ndarray, img: np.ndarray, which: np.ndarray) -> list[tuple[np.ndarray, int]]:
        """Candidate first poses with their inlier counts, best first: all references pooled, then each alone,
        then a looser threshold (wide baselines give imprecise matches)."""
        cfg = self.config
        cands: list[tuple[np.ndarray, int]] = []
        trials = [(np.ones(len(obj), bool), cfg.ransac_px), (np.ones(len(obj), bool), 3.0 * cfg.ransac_px)]
        for sel, px in trials:
            T, inl = _pnp_ransac(obj[sel], img[sel], self.K_dst, px, cfg.ransac_iterations)
            if T is None or inl.sum() < cfg.min_inliers:
                continue
            if any(max(pose_error(T, c)[0] / 1.0, pose_error(T, c)[1] / 0.02) < 1.0 for c, _ in cands):
                continue  # the same pose found again
            cands.append((T, int(inl.sum())))
        cands.sort(key=lambda c: -c[1])
        return cands[: cfg.hypotheses]

    # ----- stage 2: direct alignment of the re-render with the references
    def _render(self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, T: np.ndarray):
        return reproject(rgb, depth, K_src, self.K_dst, T, self.size, max_gap=2)

    def agreement(self, render: np.ndarray, valid: np.ndarray) -> tuple[float, int]:
        """Best share over the references of the re-render's valid pixels within ``agree_levels`` (on lightly
        blurred grey images, which absorbs resampling), and which reference gave it. Where the references
        disagree among themselves (what moves in this workspace) is left out, so the share measures the
        static workspace: near 1 at the right pose whatever the objects and the arm do."""
        g = cv2.GaussianBlur(_grey(render), (3, 3), 0).astype(np.int16)
        best, which = 0.0, 0
        for k, ref in enumerate(self.greys):
            # Textured pixels only: a flat table agrees with almost any pose, an edge only with the right one.
            region = valid & (self.static[k] > 0) & self.textured[k]
            if np.count_nonzero(region) < 0.2 * max(1, np.count_nonzero(valid)):
                region = valid  # the references disagree nearly everywhere: compare on everything
            n = int(np.count_nonzero(region))
            if n == 0:
                continue
            r = cv2.GaussianBlur(ref, (3, 3), 0).astype(np.int16)
            share = float(np.count_nonzero((np.abs(g - r) < self.config.agree_levels) & region)) / n
            if share > best:
                best, which = share, k
        return best, which

    def _refine(self, rgb, depth, K_src, T):
        T, stats = self._align(rgb, depth, K_src, T)
        r = self._render(rgb, depth, K_src, T)
        agree, _ = self.agreement(r.image, r.valid)
        coverage = float(np.count_nonzero(r.valid)) / r.valid.size
        return T, stats["inliers"], stats["spread"], agree, coverage

    def _visible(self, rgb, depth, K_src, T, uu, vv) -> np.ndarray:
        """Bool (N,): source pixels (uu, vv) that are the nearest surface where pose ``T`` puts them in the
        training view (a point hidden there behind another surface has nothing to match in the reference)."""
        r = self._render(rgb, depth, K_src, T)
        zb = np.where(r.valid, r.depth, np.inf).astype(np.float32)
        zb = cv2.erode(zb, np.ones((3, 3), np.uint8))  # nearest surface in the 3x3 neighbourhood
        z = depth[vv, uu].astype(np.float64)
        X = np.stack([(uu - K_src[0, 2]) / K_src[0, 0] * z, (vv - K_src[1, 2]) / K_src[1, 1] * z, z], 1)
        Y = X @ T[:3, :3].T + T[:3, 3]
        zs = np.where(Y[:, 2] > 1e-3, Y[:, 2], 1.0)
        K = self.K_dst
        u = np.clip(np.rint(K[0, 0] * Y[:, 0] / zs + K[0, 2]).astype(int), 0, self.size[1] - 1)
        v = np.clip(np.rint(K[1, 1] * Y[:, 1] / zs + K[1, 2]).astype(int), 0, self.size[0] - 1)
        with np.errstate(over="ignore", invalid="ignore"):
            return Y[:, 2] <= zb[v, u] * self.config.occlusion_ratio + 0.01

    def _align(self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, T: np.ndarray):
        """Direct photometric alignment, coarse to fine: the moved view's pixels, lifted with its depth and
        moved by ``T``, should land on the same grey level in every reference. Gauss-Newton on the 6 pose
        parameters (left update ``T <- exp(xi) T``) with Tukey weights, so pixels of what moved (large
        residuals) get weight 0 and the pose is fitted to the pixels that agree."""
        cfg = self.config
        grey = _grey(rgb).astype(np.float32)
        d = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
        levels = max(1, int(np.floor(np.log2(min(self.size) / 40.0))) + 1)
        last = None
        for level in range(levels - 1, -1, -1):
            f = 0.5**level
            # source: every (2^level)-th pixel with depth and some texture
            step = 2**level
            gs = cv2.GaussianBlur(grey, (0, 0), 0.6 * step) if level else grey
            sub = gs[::step, ::step]
            dz = d[::step, ::step]
            vs, us = np.nonzero(dz > 0)
            gx = cv2.Sobel(sub, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
            gy = cv2.Sobel(sub, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
            mag = np.hypot(gx, gy)[vs, us]
            keep = mag > 1.0
            if level == 0:
                keep &= ((vs + us) % 2) == 0  # a checkerboard half of the finest pixels: as precise, twice as fast
            vs, us = vs[keep], us[keep]
            z = dz[vs, us].astype(np.float64)
            uu, vv = us * step, vs * step
            X = np.stack([(uu - K_src[0, 2]) / K_src[0, 0] * z, (vv - K_src[1, 2]) / K_src[1, 1] * z, z], 1)
            Is = sub[vs, us].astype(np.float64)
            Kl = self.K_dst.copy()
            Kl[:2] *= f
            Kl[0, 2] = (self.K_dst[0, 2] + 0.5) * f - 0.5
            Kl[1, 2] = (self.K_dst[1, 2] + 0.5) * f - 0.5
            refs = []
            for g, m in zip(self.greys, self.static, strict=True):
                rl = g.astype(np.float32)
                ml = m.astype(np.float32)
                for _ in range(level):
                    rl = cv2.pyrDown(rl)
                    ml = cv2.pyrDown(ml)
                refs.append(
                    (
                        rl,
                        cv2.Sobel(rl, cv2.CV_32F, 1, 0, ksize=3, scale=0.125),
                        cv2.Sobel(rl, cv2.CV_32F, 0, 1, ksize=3, scale=0.125),
                        ml,
                    )
                )
            for i in range(cfg.align_iterations):
                if i % 5 == 0:
                    visible = self._visible(rgb, d, K_src, T, uu, vv)
                xi, stats = _gauss_newton_step(X[visible], Is[visible], refs, Kl, T)
                if xi is None:
                    break
                T = _exp_se3(xi) @ T
                last = stats
                if np.linalg.norm(xi[:3]) < 1e-5 and np.linalg.norm(xi[3:]) < 1e-5:
                    break
        if last is None:
            return T, {"inliers": 0, "spread": 0.0}
        good, uv = last
        return T, {"inliers": int(np.count_nonzero(good)), "spread": _spread(uv[good], (1, 1))}

    def estimate(self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray) -> PoseEstimate:
        """The moved camera's pose: ``rgb`` uint8 (H, W, 3), ``depth`` float (H, W) metres aligned with it
        (<= 0, NaN, inf = none), ``K_src`` (3, 3) its intrinsics. Never raises on a hard view: refuses it.

        Without reference depths this is the appearance path alone. With them, appearance and geometry each
        propose poses, the geometric check (depth and colour agreement, per-reference consistency) refines
        and picks among all of them, or refuses; only where the depth cannot pin the pose (a plane) does the
        appearance path's own verdict stand. ``details["appearance"]`` holds the appearance path's estimate."""
        t0 = time.perf_counter()
        rgb = _check_rgb(rgb, "rgb")
        if not isinstance(depth, np.ndarray) or depth.dtype.kind != "f" or depth.shape[:2] != rgb.shape[:2]:
            raise R2CError("depth must be a float (H, W) array in metres aligned with rgb.")
        depth = np.ascontiguousarray(depth.reshape(rgb.shape[:2]), np.float32)
        K_src = _check_k(K_src, "K_src")
        # A wrong pairing of intrinsics and image size used to end as "too few consistent feature matches".
        _check_fits(K_src, rgb.shape, "K_src", "rgb")
        if rgb.shape[:2] != self.size and np.array_equal(K_src, self.K_dst):
            raise R2CError(
                f"rgb is {rgb.shape[0]}x{rgb.shape[1]} and the references {self.size[0]}x{self.size[1]} but K_src "
                "and K_dst are the same matrix: one of them belongs to images of another size (scale it with "
                "r2c.runtime.reproject.scale_intrinsics, or resize the images)."
            )
        if not np.any(np.isfinite(depth) & (depth > 0)):
            raise R2CError("depth has no valid value (all <= 0, NaN or inf): the pose needs the moved camera's depth.")
        appearance = self._appearance(rgb, depth, K_src, t0)
        if self.geometry is None:
            return appearance
        return self._combine(rgb, depth, K_src, appearance, t0)

    def _combine(
        self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, appearance: PoseEstimate, t0: float
    ) -> PoseEstimate:
        """The geometric path with the appearance path's poses among its candidates, and the verdict."""
        assert self.geometry is not None
        candidates = [T for T, _ in appearance.details.get("refined", [])]
        geo = self.geometry.register(rgb, depth, K_src, candidates)
        details: dict[str, Any] = {
            **geo.details,
            "appearance": {"ok": appearance.ok, "confidence": appearance.confidence, "reason": appearance.reason,
                           "T_dst_src": appearance.T_dst_src, "ms": appearance.details.get("ms", {})},
            "geometry": {"ok": geo.ok, "confidence": geo.confidence, "reason": geo.reason,
                         "degenerate": geo.degenerate},
            "refined": list(geo.details.get("refined", [])) + list(appearance.details.get("refined", [])),
        }  # fmt: skip
        details["ms"] = {**geo.details.get("ms", {}), "appearance": appearance.details.get("ms", {}).get("total", 0.0),
                         "total": (time.perf_counter() - t0) * 1e3}  # fmt: skip
        if geo.degenerate:
            # The depth leaves directions free (a plane): the texture may pin them, from the geometric poses.
            planar = None
            if not appearance.ok:
                refined = [T for T, _ in geo.details.get("refined", [])]
                planar = self.planar(rgb, depth, K_src, refined, geo.anchored)
            if planar is not None:
                details.update(planar.details, ms={**details["ms"], "total": (time.perf_counter() - t0) * 1e3})
                return replace(planar, inliers=appearance.inliers, details=details)
            # Otherwise only appearance can speak, with its own check.
            reason = f"{appearance.reason.rstrip('.')} (appearance only: {geo.reason.removeprefix('refused: ')})"
            return replace(appearance, reason=reason, details=details)
        T, reason = geo.T_dst_src, geo.reason
        share = float(geo.details.get("share", 0.0))
        if geo.ok and self.config.polish and geo.details.get("origin") == "geometry":
            # The registrar scored its pick already: the polish starts from that agreement.
            T, polished = self.polish(rgb, depth, K_src, T, before=geo.agreement)
            details["polished"] = polished
            if polished["kept"]:
                share = polished["share"]
                reason = f"{reason.rstrip('.')}; photometric polish moved it {polished['moved_mm']:.1f} mm."
        details["ms"]["total"] = (time.perf_counter() - t0) * 1e3
        return PoseEstimate(
            T,
            geo.ok,
            geo.confidence,
            reason,
            inliers=appearance.inliers,
            agreement=share,
            coverage=float(geo.details.get("depth_share", 0.0)),
            details=details,
        )

    def _geometric_agreement(
        self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, T: np.ndarray
    ) -> Agreement:
        g = self.geometry
        assert g is not None
        return agreement(rgb, depth, K_src, T, g.references, g.depths, g.K_dst, g.config)

    def polish(
        self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, T: np.ndarray, before: Agreement | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A geometric pose ``T`` (4x4) aligned photometrically, kept only when it stays near and agrees better.

        The geometric fit follows what the references' moments placed differently (a fixture a centimetre
        elsewhere); the static texture (a floor's planks) does not move. Returns the pose to use and a record
        (``kept``, ``moved_deg``, ``moved_mm``, scores before and after). ``before``: ``T``'s agreement when
        already known (computed here otherwise)."""
        cfg = self.config
        if before is None:
            before = self._geometric_agreement(rgb, depth, K_src, T)
        Tp, _ = self._align(rgb, depth, K_src, T)
        rot, trans = pose_distance(Tp, T)
        after = self._geometric_agreement(rgb, depth, K_src, Tp)
        kept = bool(
            rot <= cfg.polish_max_deg
            and trans <= cfg.polish_max_m
            and after.score >= before.score * cfg.polish_gain
            and after.correlation >= before.correlation
        )
        record = {"kept": kept, "moved_deg": rot, "moved_mm": trans * 1e3, "score_before": before.score,
                  "score_after": after.score, "share": after.share if kept else before.share}  # fmt: skip
        return (Tp if kept else T), record

    def planar(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        K_src: np.ndarray,
        candidates: Sequence[np.ndarray],
        anchored: Sequence[bool] = (),
    ) -> PoseEstimate | None:
        """Where the depth is a plane (or too little structure), the geometric ``candidates`` (4x4 each, best
        first) aligned photometrically; the best by the geometric agreement score, accepted under the planar
        thresholds of :class:`PoseConfig`; None when none passes.

        ``anchored[i]`` (default False) marks a candidate of the depth features' global match. Such a pose rests
        on correspondences off the plane too, so where the alignment lowers its agreement (on faint grain it runs
        off even from the right pose) it is kept as registered. A pose that ICP alone brought onto the plane has
        no such anchor: on the development views those slid up to 0.67 m along a floor whose texture repeats,
        agreeing there better than the right pose, and only the alignment's verdict counts for them."""
        cfg = self.config
        distinct: list[tuple[np.ndarray, bool]] = []
        for i, T in enumerate(candidates):
            if all(poses_apart(T, k, 1.0, 0.01) for k, _ in distinct):
                distinct.append((np.asarray(T, np.float64), i < len(anchored) and bool(anchored[i])))
            if len(distinct) >= cfg.planar_candidates:
                break
        best: tuple[float, np.ndarray, Any] | None = None
        for T, anchor in distinct:
            Tp, _ = self._align(rgb, depth, K_src, T)
            ag = self._geometric_agreement(rgb, depth, K_src, Tp)
            if anchor:
                ag0 = self._geometric_agreement(rgb, depth, K_src, T)
                if ag0.score > ag.score:
                    Tp, ag = T, ag0
            if best is None or ag.score > best[0]:
                best = (ag.score, Tp, ag)
        if best is None:
            return None
        _, T, ag = best
        if ag.share < cfg.planar_min_share or ag.correlation < cfg.planar_min_correlation:
            return None
        assert self.geometry is not None
        planar_check = replace(self.geometry.config, min_share=cfg.planar_min_share,
                               min_correlation=cfg.planar_min_correlation)  # fmt: skip
        conf = agreement_confidence(ag, True, planar_check)
        reason = (f"accepted (plane + texture): the depth alone leaves the pose free, the texture pins it: "
                  f"{ag.share:.0%} of the training view agrees in depth and colour, colour correlation "
                  f"{ag.correlation:.2f}, confidence {conf:.2f}.")  # fmt: skip
        details = {"origin": "planar", "share": ag.share, "depth_share": ag.depth_share,
                   "correlation": ag.correlation, "reference": ag.reference}  # fmt: skip
        return PoseEstimate(T, True, conf, reason, agreement=ag.share, coverage=ag.depth_share, details=details)

    def _appearance(self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, t0: float) -> PoseEstimate:
        """The appearance path (SIFT + PnP + direct photometric alignment) on checked inputs."""
        cfg = self.config
        feats = self._extract(_grey(rgb))
        xyz, keep = _lift(feats.points, depth, K_src)
        moved = _Features(feats.points[keep], feats.descriptors[keep])
        obj, img, which = self._matches(moved, xyz)
        t1 = time.perf_counter()
        cands = self._first_poses(obj, img, which)
        t2 = time.perf_counter()
        details: dict[str, Any] = {"keypoints": len(feats.points), "matches": len(obj)}
        if not cands:
            details["ms"] = {"total": (time.perf_counter() - t0) * 1e3}
            return PoseEstimate(
                np.eye(4),
                False,
                0.0,
                f"refused: too few consistent feature matches with the references ({len(obj)} matches, none "
                f"giving {cfg.min_inliers} PnP inliers); the view may show another scene or too little texture.",
                details=details,
            )
        best: tuple[float, Any] | None = None
        refined: list[tuple[np.ndarray, float]] = []
        for T0, n0 in cands:
            T, inl, spread, agree, cov = self._refine(rgb, depth, K_src, T0)
            conf = confidence_from(agree, inl, spread, cov)
            refined.append((T, conf))
            if best is None or conf > best[0]:
                best = (conf, (T, inl, spread, agree, cov, n0))
            if conf >= 0.9:
                break  # clearly right: skip the other hypotheses
        assert best is not None
        conf, (T, inl, spread, agree, cov, n0) = best
        t3 = time.perf_counter()
        details.update(
            first_inliers=n0,
            hypotheses=len(cands),
            spread=spread,
            refined=refined,
            ms={
                "features": (t1 - t0) * 1e3,
                "first": (t2 - t1) * 1e3,
                "refine": (t3 - t2) * 1e3,
                "total": (t3 - t0) * 1e3,
            },
        )
        ok = conf >= cfg.min_confidence
        summary = f"{agree:.0%} of the re-render agrees with the references ({inl} pixels fit), confidence {conf:.2f}"
        reason = f"accepted: {summary}." if ok else f"refused: {summary} (needs {cfg.min_confidence:.2f})."
        return PoseEstimate(T, ok, conf, reason, inliers=inl, agreement=agree, coverage=cov, details=details)


_ESTIMATORS: OrderedDict[bytes, PoseEstimator] = OrderedDict()
_ESTIMATORS_SIZE = 4
# estimate_pose may run in several threads at once (as reproject and resample can): without the lock, one thread's
# eviction between another's get and move_to_end raised KeyError. Estimators are built outside it (SIFT: ms).
_ESTIMATORS_LOCK = threading.Lock()


def estimate_pose(
    rgb: np.ndarray,
    depth: np.ndarray,
    K_src: np.ndarray,
    references: Sequence[np.ndarray],
    K_dst: np.ndarray,
    config: PoseConfig | None = None,
    *,
    reference_depths: Sequence[np.ndarray] | None = None,
) -> PoseEstimate:
    """The moved camera's pose ``T_dst_src`` from its RGB-D and nominal-view reference frames.

    Args:
        rgb: uint8 (H, W, 3) RGB of the moved camera, H, W >= 1.
        depth: float (H, W) z-depth in metres aligned with ``rgb`` (<= 0, NaN, inf = no measurement).
        K_src: (3, 3) intrinsics of the moved camera, for images of H x W.
        references: uint8 (H', W', 3) frames of the training camera (a list; or one image), all one size; H', W'
            may differ from H, W when ``K_dst`` is the training camera's intrinsics at H' x W'.
        K_dst: (3, 3) intrinsics of the training camera, for images of H' x W'.
        config: :class:`PoseConfig` (None = defaults).
        reference_depths: float (H', W') z-depth in metres of each reference, in the same order (<= 0, NaN,
            inf = none); with them the geometric path runs beside the appearance path (see
            :meth:`PoseEstimator.estimate`).

    Raises:
        R2CError: on an empty image, a wrong dtype or shape, a depth without any valid value, reference depths
        that do not match the references, or intrinsics that do not fit their image's size (principal point
        outside the middle half of the image, or one matrix for two image sizes).

    Returns:
        :class:`PoseEstimate`; use ``T_dst_src`` only when ``ok`` is True. Reference features are cached across
        calls with the same references (a :class:`PoseEstimator` is the explicit form).
    """
    if isinstance(references, np.ndarray) and references.ndim == 3:
        references = [references]
    h = hashlib.sha1()
    for r in references:
        h.update(np.ascontiguousarray(r).tobytes() if isinstance(r, np.ndarray) else b"?")
    h.update(np.asarray(K_dst, np.float64).tobytes())
    h.update(repr(config).encode())
    if reference_depths is not None:
        depths = (
            [reference_depths]
            if isinstance(reference_depths, np.ndarray) and reference_depths.ndim == 2
            else reference_depths
        )
        h.update(b"depth")
        for d in depths:
            h.update(np.ascontiguousarray(d).tobytes() if isinstance(d, np.ndarray) else b"?")
    key = h.digest()
    with _ESTIMATORS_LOCK:
        est = _ESTIMATORS.get(key)
        if est is not None:
            _ESTIMATORS.move_to_end(key)
    if est is None:
        built = PoseEstimator(references, K_dst, config, reference_depths=reference_depths)
        with _ESTIMATORS_LOCK:
            est = _ESTIMATORS.setdefault(key, built)  # another thread may have built the same one meanwhile
            _ESTIMATORS.move_to_end(key)
            while len(_ESTIMATORS) > _ESTIMATORS_SIZE:
                _ESTIMATORS.popitem(last=False)
    return est.estimate(rgb, depth, K_src)


# ----------------------------------------------------------------------------------------------- the robot step


class TrackStatus(StrEnum):
    """What :meth:`PoseTracker.step` did with one observation."""

    ESTIMATED = "estimated"  # no pose yet: estimated one and accepted it
    KEPT = "kept"  # the view still agrees with the pose in use: nothing to do
    REESTIMATED = "re-estimated"  # the view stopped agreeing (the camera moved again): a new pose is in use
    LOST = "lost"  # the view stopped agreeing and no new pose could be accepted: no pose is in use
    REFUSED = "refused"  # no pose yet and the estimate was refused: still no pose


@dataclass(frozen=True)
class TrackStep:
    """One step of :class:`PoseTracker`: ``status``, the pose now in use (None: do not re-render, the policy
    should not act on this camera), the agreement of the view with that pose, the estimate made (if any)
    and a one-sentence ``message`` for the log."""

    status: TrackStatus
    T_dst_src: np.ndarray | None
    agreement: float
    estimate: PoseEstimate | None
    message: str

    @property
    def changed(self) -> bool:
        """True when the pose in use changed this step (give the pipeline the new calibration)."""
        return self.status in (TrackStatus.ESTIMATED, TrackStatus.REESTIMATED, TrackStatus.LOST)


class PoseTracker:
    """Keeps the moved camera's last good pose and re-estimates it when the view stops agreeing with it.

    Each :meth:`step` re-renders the view with the pose in use (a few ms) and measures its agreement with the
    references (:meth:`PoseEstimator.agreement`). Agreement below ``drop`` times the agreement the pose had
    when it was accepted means the camera moved again (the arm and objects move too, which is why the test is
    relative and loose): the pose is re-estimated. Use it beside :class:`r2c.runtime.RestorePipeline`::

        tracker = PoseTracker(references, K_train, K_camera, dst_size=(224, 224))
        step = tracker.step(rgb, depth)
        if step.changed and step.T_dst_src is not None:
            pipe.set_calibration(tracker.calibration())
        if step.T_dst_src is None:
            ...  # no trustworthy pose: hold the robot (or fall back), do not restore with a wrong pose

    Args:
        references, K_dst, config: as for :class:`PoseEstimator`.
        K_src: (3, 3) intrinsics of the moved camera.
        dst_size: (H, W) of the training view, for :meth:`calibration` (default: the references' size).
        drop: relative agreement under which the view no longer agrees with the pose (0-1).
        reference_depths: float (H', W') metres per reference: (re-)estimates use the geometric path too.
    """

    def __init__(
        self,
        references: Sequence[np.ndarray],
        K_dst: np.ndarray,
        K_src: np.ndarray,
        *,
        dst_size: tuple[int, int] | None = None,
        config: PoseConfig | None = None,
        drop: float = 0.85,
        reference_depths: Sequence[np.ndarray] | None = None,
    ) -> None:
        self.estimator = PoseEstimator(references, K_dst, config, reference_depths=reference_depths)
        self.K_src = _check_k(K_src, "K_src")
        self.dst_size = tuple(dst_size) if dst_size is not None else self.estimator.size
        if not 0.0 < drop < 1.0:
            raise R2CError(f"drop must be between 0 and 1, got {drop}.")
        self.drop = drop
        self.T_dst_src: np.ndarray | None = None
        self.baseline = 0.0

    def set_pose(self, T_dst_src: np.ndarray, agreement: float) -> None:
        """Use a known pose (e.g. from a ChArUco board) with the agreement it had, from the next step on."""
        self.T_dst_src = np.asarray(T_dst_src, np.float64)
        self.baseline = float(agreement)

    def _agreement(self, rgb: np.ndarray, depth: np.ndarray, T: np.ndarray) -> float:
        r = self.estimator._render(rgb, np.ascontiguousarray(depth, np.float32), self.K_src, T)
        return self.estimator.agreement(r.image, r.valid)[0]

    def step(self, rgb: np.ndarray, depth: np.ndarray) -> TrackStep:
        """Check (and if needed re-estimate) the pose for one observation: ``rgb`` uint8 (H, W, 3), ``depth``
        float (H, W) metres. Returns a :class:`TrackStep`. A frame whose depth dropped out (no finite value above
        0: a sensor hiccup) tells nothing about the pose: the pose in use is kept (status KEPT) or, with none,
        the step is REFUSED without an estimate; a live loop does not stop for one bad frame."""
        if isinstance(depth, np.ndarray) and depth.dtype.kind == "f" and not np.any(np.isfinite(depth) & (depth > 0)):
            if self.T_dst_src is not None:
                return TrackStep(TrackStatus.KEPT, self.T_dst_src, self.baseline, None,
                                 "kept the pose: this frame has no valid depth to check it against.")  # fmt: skip
            return TrackStep(TrackStatus.REFUSED, None, 0.0, None, "no pose: this frame has no valid depth.")
        if self.T_dst_src is not None:
            agree = self._agreement(rgb, depth, self.T_dst_src)
            if agree >= self.drop * self.baseline:
                return TrackStep(
                    TrackStatus.KEPT,
                    self.T_dst_src,
                    agree,
                    None,
                    f"kept the pose: agreement {agree:.2f} (accepted at {self.baseline:.2f}).",
                )
        else:
            agree = 0.0
        had_pose = self.T_dst_src is not None
        est = self.estimator.estimate(rgb, depth, self.K_src)
        if est.ok:
            self.set_pose(est.T_dst_src, est.agreement)
            status = TrackStatus.REESTIMATED if had_pose else TrackStatus.ESTIMATED
            what = f"agreement fell to {agree:.2f}; " if had_pose else ""
            return TrackStep(status, self.T_dst_src, est.agreement, est, f"{what}{status.value} the pose: {est.reason}")
        self.T_dst_src, self.baseline = None, 0.0
        status = TrackStatus.LOST if had_pose else TrackStatus.REFUSED
        what = f"the view no longer agrees with the pose ({agree:.2f}) and " if had_pose else ""
        return TrackStep(status, None, agree, est, f"{what}no new pose: {est.reason}")

    def calibration(self) -> Any:
        """The pose in use as a :class:`r2c.runtime.Calibration` (None when there is none)."""
        if self.T_dst_src is None:
            return None
        from r2c.runtime.pipeline import Calibration

        return Calibration(self.K_src, self.estimator.K_dst, self.T_dst_src, self.dst_size)
