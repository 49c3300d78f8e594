"""The depth-free degradation of the paper's appendix ("Construction of R2C Training Pairs"), pure numpy + OpenCV.

For a frame G0 it makes the degraded twin that R2C learns to restore:

1. a severity-controlled projective warp done as a forward-splat round trip: every pixel of G0 goes to its
   nearest pixel in a virtual view (no interpolation, as a one-pixel point renderer does), and every covered
   virtual pixel goes back the same way. Regions the virtual view sees smaller (farther) crack, regions that
   leave its frame come back empty, and the surviving pixels keep G0's values at their own positions, so the
   input stays pixel-aligned with the target. An inverse warp (``cv2.warpPerspective``) would interpolate and
   leave no cracks; FACTS.md measured that such pairs train a model 5 dB worse on real re-renders.
2. short gaps near object contours (Canny edges of G0, drawn along the edge tangent, offset to one side, like
   the thin disocclusions a depth edge opens);
3. sparse clusters of missing pixels (speckle).

Every missing pixel is black and the mask is kept. One severity in [0, 1] per frame scales all three. A share of
pairs is left clean or lightly damaged, since models trained only on damaged pairs do not leave an unshifted
view intact (FACTS.md). Every parameter drawn is returned for the pair's metadata; the per-pixel speckle draws
are reproducible from the pair's RNG seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

import cv2
import numpy as np


@dataclass(frozen=True)
class AppendixConfig:
    """Ranges of the appendix degradation; each "max" is reached at severity 1 and scales linearly with it.

    Lengths are fractions of the image's shorter side, densities are per 1000 pixels, so the damage looks the
    same at every ``--size``.
    """

    max_zoom: float = 1.45  # forward zoom factor drawn in [max_zoom**-s, max_zoom**s]; < 1 cracks, > 1 crops
    max_rotation_deg: float = 6.0  # in-plane rotation about the image centre
    max_corner_shift: float = 0.08  # perspective: each corner moves up to this fraction of W (x) and H (y)
    gaps_per_kpx: float = 0.35  # contour gaps per 1000 pixels
    gap_length: tuple[float, float] = (0.02, 0.10)  # gap length drawn in [lo, lo + s (hi - lo)]
    gap_max_width: float = 0.012  # gap thickness up to this fraction (at least 1 pixel)
    clusters_per_kpx: float = 0.25  # speckle clusters per 1000 pixels
    cluster_max_radius: float = 0.03  # cluster radius up to this fraction (at least 1 pixel)
    cluster_density: tuple[float, float] = (0.25, 0.75)  # share of a cluster's pixels that go missing
    clean_fraction: float = 0.1  # pairs left untouched (input == target, empty mask)
    light_fraction: float = 0.1  # pairs whose severity is scaled down by ``light_scale``
    light_scale: float = 0.15
    canny_thresholds: tuple[int, int] = (50, 150)

    def validate(self) -> None:
        if not 0.0 <= self.clean_fraction + self.light_fraction <= 1.0:
            raise ValueError("clean_fraction + light_fraction must lie in [0, 1]")
        if self.max_zoom < 1.0:
            raise ValueError("max_zoom must be >= 1")


@dataclass
class Degradation:
    """A degraded frame: ``image`` uint8 (H, W, 3) black where ``mask`` (bool (H, W), True = missing) is set,
    and ``params``, the JSON-serialisable record of everything drawn for it."""

    image: np.ndarray
    mask: np.ndarray
    params: dict[str, Any] = field(default_factory=dict)


def pair_rng(seed: int, episode_index: int, frame_index: int, stream: int = 0) -> np.random.Generator:
    """The RNG of one pair: a pure function of (seed, episode, frame), so the output does not depend on which
    worker builds it or in what order. ``stream`` separates independent uses (split, degradation choice, ...)."""
    return np.random.default_rng([int(seed), int(episode_index), int(frame_index), int(stream)])


def draw_severity(rng: np.random.Generator, severity: tuple[float, float], config: AppendixConfig) -> tuple[str, float]:
    """Draw the pair's kind ("clean", "light" or "full") and its effective severity in [0, 1]."""
    lo, hi = severity
    drawn = float(rng.uniform(lo, hi)) if hi > lo else float(lo)
    u = float(rng.random())
    if u < config.clean_fraction:
        return "clean", 0.0
    if u < config.clean_fraction + config.light_fraction:
        return "light", drawn * config.light_scale
    return "full", drawn


def sample_homography(
    rng: np.random.Generator, size: tuple[int, int], severity: float, config: AppendixConfig
) -> tuple[np.ndarray, dict[str, Any]]:
    """A 3x3 homography (float64) from G0 pixel coordinates (x = column, y = row) to the virtual view.

    It is a zoom and rotation about the image centre followed by a perspective distortion that moves the four
    corners; all three grow with ``severity``. Returns the matrix and the drawn parameters.
    """
    h, w = size
    log_zoom = float(rng.uniform(-1.0, 1.0)) * severity * math.log(config.max_zoom)
    zoom = math.exp(log_zoom)
    rotation = float(rng.uniform(-1.0, 1.0)) * severity * config.max_rotation_deg
    shifts = rng.uniform(-1.0, 1.0, size=(4, 2)) * severity * config.max_corner_shift * np.array([w, h])
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    a = math.radians(rotation)
    similarity = np.array(
        [
            [zoom * math.cos(a), -zoom * math.sin(a), 0.0],
            [zoom * math.sin(a), zoom * math.cos(a), 0.0],
            [0.0, 0.0, 1.0],
        ]
    )
    to_centre = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    from_centre = np.array([[1.0, 0.0, cx], [0.0, 1.0, cy], [0.0, 0.0, 1.0]])
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float32)
    perspective = cv2.getPerspectiveTransform(corners, (corners + shifts).astype(np.float32)).astype(np.float64)
    homography = perspective @ from_centre @ similarity @ to_centre
    homography /= homography[2, 2]
    params = {
        "zoom": zoom,
        "rotation_deg": rotation,
        "corner_shifts_px": [round(float(v), 4) for v in shifts.reshape(-1)],
        "homography": [float(v) for v in homography.reshape(-1)],
    }
    return homography, params


@lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int) -> np.ndarray:
    """Pixel centres (H*W, 1, 2) float32 as (x, y), row-major; cached per size (read-only)."""
    ys, xs = np.mgrid[0:h, 0:w]
    grid = np.stack([xs.reshape(-1), ys.reshape(-1)], axis=-1).astype(np.float32).reshape(-1, 1, 2)
    grid.setflags(write=False)
    return grid


def _ahead_everywhere(homography: np.ndarray, h: int, w: int) -> bool:
    """True when the homography's w component is positive over the whole frame (it is affine in x and y, so
    checking the four corners suffices): then no pixel lands behind the virtual view."""
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], dtype=np.float64)
    return bool(np.all(corners @ homography[2] > 1e-6))


def _splat(homography: np.ndarray, h: int, w: int) -> np.ndarray:
    """For every pixel of an (h, w) frame, the flat index of the nearest pixel ``homography`` sends it to, or
    ``h * w`` (a spare slot) when it lands outside the frame. Shape (H*W,), int32."""
    mapped = cv2.perspectiveTransform(_pixel_grid(h, w), homography).reshape(-1, 2)
    u, v = mapped[:, 0], mapped[:, 1]
    inside = (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5)
    # Inside the frame every coordinate is > -0.5, so adding 0.5 and truncating rounds to the nearest pixel.
    nearest = (mapped + 0.5).astype(np.int32)
    flat = nearest[:, 1] * w + nearest[:, 0]
    flat[~inside] = h * w
    return flat


def splat_round_trip(homography: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Valid mask (bool (H, W)) of G0 pixels that survive a forward splat to the virtual view and back.

    Forward, each G0 pixel lands on its nearest virtual pixel; backward, each covered virtual pixel lands on its
    nearest G0 pixel through the inverse homography. Only coverage matters (the input keeps G0's own values at
    surviving pixels), so collisions need no z-buffer and the result does not depend on any write order.
    """
    h, w = size
    inverse = np.linalg.inv(homography)
    if not (_ahead_everywhere(homography, h, w) and _ahead_everywhere(inverse, h, w)):
        raise ValueError("the homography sends part of the frame behind the virtual view; lower the distortion")
    covered = np.zeros(h * w + 1, dtype=bool)
    covered[_splat(homography, h, w)] = True
    back = _splat(inverse, h, w)
    back[~covered[:-1]] = h * w  # only covered virtual pixels carry content back
    valid = np.zeros(h * w + 1, dtype=bool)
    valid[back] = True
    return valid[:-1].reshape(h, w)


def contour_gaps(
    image: np.ndarray, valid: np.ndarray, rng: np.random.Generator, severity: float, config: AppendixConfig
) -> tuple[np.ndarray, list[list[float]]]:
    """Short gaps next to object contours: bool (H, W) mask and the drawn gaps [row, col, angle_deg, length, width].

    Gap centres are Canny edge pixels of ``image`` inside ``valid``; each gap runs along the edge tangent and is
    offset by about its width to one side of the edge, where a disocclusion would open.
    """
    h, w = valid.shape
    mask = np.zeros((h, w), dtype=np.uint8)
    n = int(rng.poisson(severity * config.gaps_per_kpx * h * w / 1000.0))
    if n == 0:
        return mask.astype(bool), []
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    edges = cv2.Canny(gray, *config.canny_thresholds) > 0
    candidates = np.flatnonzero(edges & valid)
    if candidates.size == 0:
        return mask.astype(bool), []
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3).reshape(-1)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3).reshape(-1)
    short = min(h, w)
    lo, hi = config.gap_length
    gaps: list[list[float]] = []
    for index in rng.choice(candidates, size=n, replace=True):
        row, col = divmod(int(index), w)
        normal = math.atan2(float(gy[index]), float(gx[index]))
        tangent = normal + math.pi / 2
        length = max(2.0, float(rng.uniform(lo, lo + severity * (hi - lo))) * short)
        width = int(rng.integers(1, max(1, round(severity * config.gap_max_width * short)) + 1))
        side = 1.0 if rng.random() < 0.5 else -1.0
        off_r = side * width * math.sin(normal)
        off_c = side * width * math.cos(normal)
        dr, dc = 0.5 * length * math.sin(tangent), 0.5 * length * math.cos(tangent)
        p0 = (round(col + off_c - dc), round(row + off_r - dr))
        p1 = (round(col + off_c + dc), round(row + off_r + dr))
        cv2.line(mask, p0, p1, 1, thickness=width, lineType=cv2.LINE_8)
        gaps.append([row, col, round(math.degrees(tangent), 3), round(length, 3), width])
    return mask.astype(bool), gaps


def pixel_clusters(
    valid: np.ndarray, rng: np.random.Generator, severity: float, config: AppendixConfig
) -> tuple[np.ndarray, list[list[float]]]:
    """Sparse clusters of missing pixels: bool (H, W) mask and the drawn clusters [row, col, radius, density].

    Centres are drawn among ``valid`` pixels; inside each disc a pixel goes missing with the cluster's density.
    """
    h, w = valid.shape
    mask = np.zeros((h, w), dtype=bool)
    n = int(rng.poisson(severity * config.clusters_per_kpx * h * w / 1000.0))
    candidates = np.flatnonzero(valid)
    if n == 0 or candidates.size == 0:
        return mask, []
    max_radius = max(1.0, severity * config.cluster_max_radius * min(h, w))
    clusters: list[list[float]] = []
    for index in rng.choice(candidates, size=n, replace=True):
        row, col = divmod(int(index), w)
        radius = float(rng.uniform(1.0, max_radius)) if max_radius > 1.0 else 1.0
        density = float(rng.uniform(*config.cluster_density))
        r = math.ceil(radius)
        r0, r1, c0, c1 = max(0, row - r), min(h, row + r + 1), max(0, col - r), min(w, col + r + 1)
        yy, xx = np.mgrid[r0:r1, c0:c1]
        disc = (yy - row) ** 2 + (xx - col) ** 2 <= radius * radius
        mask[r0:r1, c0:c1] |= disc & (rng.random(disc.shape) < density)
        clusters.append([row, col, round(radius, 3), round(density, 4)])
    return mask, clusters


def degrade_appendix(
    image: np.ndarray,
    rng: np.random.Generator,
    severity: tuple[float, float],
    config: AppendixConfig = AppendixConfig(),
) -> Degradation:
    """The appendix degradation of one frame.

    image: uint8 (H, W, 3) RGB G0. severity: (lo, hi) in [0, 1]; the frame's severity is drawn uniformly from it
    (then a share of frames is made clean or light, see :class:`AppendixConfig`). Returns the degraded image
    (G0 where the mask is False, black where it is True), the mask and every drawn parameter.
    """
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected a uint8 (H, W, 3) image, got {image.dtype} {image.shape}")
    h, w = image.shape[:2]
    kind, s = draw_severity(rng, severity, config)
    params: dict[str, Any] = {"degradation": "appendix", "kind": kind, "severity": s}
    if kind == "clean":
        mask = np.zeros((h, w), dtype=bool)
        params.update(missing_fraction=0.0, warp_missing_fraction=0.0, gaps=[], clusters=[])
        return Degradation(image.copy(), mask, params)
    homography, warp = sample_homography(rng, (h, w), s, config)
    valid = splat_round_trip(homography, (h, w))
    gaps_mask, gaps = contour_gaps(image, valid, rng, s, config)
    cluster_mask, clusters = pixel_clusters(valid & ~gaps_mask, rng, s, config)
    mask = ~valid | gaps_mask | cluster_mask
    degraded = image.copy()
    degraded[mask] = 0
    params.update(
        warp,
        gaps=gaps,
        clusters=clusters,
        warp_missing_fraction=round(float((~valid).mean()), 6),
        missing_fraction=round(float(mask.mean()), 6),
    )
    return Degradation(degraded, mask, params)


def config_record(config: AppendixConfig) -> dict[str, Any]:
    """The configuration as a JSON-serialisable dict (recorded in the store's manifest)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
