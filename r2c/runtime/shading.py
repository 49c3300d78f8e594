"""Reference-based shading correction of a re-render's valid pixels (numpy and OpenCV only).

A moved camera sees each surface under another light: LIBERO's scenes, and a robot lit by a lamp near its camera,
light largely from the viewer, so surfaces turned towards the new camera come out brighter and those turned away
darker. The re-render keeps those brightnesses. A training-camera reference frame of the same workspace shows the
static surfaces (table, walls, fixed furniture) with the training view's shading, so the low-pass ratio of the
reference's luminance to the re-render's, measured where the two agree, estimates the brightness change. Cells
are summarised by their median, so objects that moved between the reference and now, and their shadows, do not
drag the estimate, and a dead band leaves the tiny ratios of an unmoved camera alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ShadingConfig:
    """grid: cells along the image's shorter side; each square cell's median log ratio is one sample of the
    gain field (8 at 224x224: 28-pixel cells, large enough that moved objects rarely fill one).
    tolerance: pixels whose luminance differs from the reference's by this many grey levels or more are treated
    as changed content (moved objects, the arm) and left out. min_share: share of a cell's pixels that must be
    valid and agree for the cell to count. dead_band: |log gain| below this is set to 0 (an unmoved camera's
    noise); max_log_gain: the field is clipped to +-this (natural log)."""

    grid: int = 8
    tolerance: float = 40.0
    min_share: float = 0.25
    dead_band: float = 0.03
    max_log_gain: float = 0.4


DEFAULT_SHADING = ShadingConfig()  # frozen, so one shared instance serves as every default


def _luminance(image: np.ndarray) -> np.ndarray:
    # The channel mean, +1 so the log stays finite on black pixels (summing planes: 10x faster than mean(axis=2)).
    planes = image.astype(np.float32)
    return (planes[..., 0] + planes[..., 1] + planes[..., 2]) / 3.0 + 1.0


def shading_gain(
    image: np.ndarray, valid: np.ndarray, reference: np.ndarray, config: ShadingConfig = DEFAULT_SHADING
) -> np.ndarray:
    """Gain field (float32 (H, W), > 0) that brings ``image``'s valid pixels to ``reference``'s shading.

    image: uint8 (H, W, 3) re-render; valid: bool (H, W), True where it has a pixel; reference: uint8 (H, W, 3)
    training-camera frame of the same workspace. Cells without enough agreeing pixels borrow from their
    neighbours (normalised blur); with none anywhere the gain is 1."""
    if image.shape != reference.shape or image.shape[:2] != valid.shape:
        raise ValueError(f"image {image.shape}, valid {valid.shape} and reference {reference.shape} must agree")
    h, w = valid.shape
    c = max(min(h, w) // max(int(config.grid), 1), 1)
    gh, gw = max(h // c, 1), max(w // c, 1)
    lum, lum_ref = _luminance(image), _luminance(reference)
    agree = valid & (np.abs(lum - lum_ref) < config.tolerance)
    log_ratio = np.where(agree, np.log(lum_ref) - np.log(lum), np.nan)

    # Whole cells only: a remainder strip at the right or bottom takes its gain from the field's upsampling.
    samples = log_ratio[: gh * c, : gw * c].astype(np.float32)
    samples = samples.reshape(gh, c, gw, c).transpose(0, 2, 1, 3).reshape(gh, gw, c * c)
    counted = np.isfinite(samples).mean(axis=2) >= config.min_share
    if not counted.any():
        return np.ones((h, w), np.float32)
    # The median of each cell's finite samples: sorting puts NaN last (16x faster than np.nanmedian here).
    ordered = np.sort(samples[counted], axis=1)
    n = np.isfinite(ordered).sum(axis=1)
    rows = np.arange(len(ordered))
    median = np.zeros((gh, gw), np.float32)
    median[counted] = 0.5 * (ordered[rows, (n - 1) // 2] + ordered[rows, n // 2])
    weight = counted.astype(np.float32)
    num = cv2.GaussianBlur(median * weight, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(weight, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)
    field = np.where(den > 1e-3, num / np.maximum(den, 1e-3), 0.0).astype(np.float32)
    field = np.sign(field) * np.maximum(np.abs(field) - config.dead_band, 0.0)
    field = cv2.resize(field, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.exp(np.clip(field, -config.max_log_gain, config.max_log_gain)).astype(np.float32)


def correct_shading(
    image: np.ndarray, valid: np.ndarray, reference: np.ndarray, config: ShadingConfig = DEFAULT_SHADING
) -> np.ndarray:
    """``image`` (uint8 (H, W, 3)) with its ``valid`` pixels multiplied by :func:`shading_gain`; holes unchanged."""
    gain = shading_gain(image, valid, reference, config)
    # OpenCV for the per-pixel work (7x faster than the numpy chain at 224x224, same bytes): the product in
    # float32, rounded to nearest (ties to even, as numpy's round) and saturated to [0, 255], copied where valid.
    corrected = cv2.convertScaleAbs(cv2.multiply(image, cv2.merge([gain, gain, gain]), dtype=cv2.CV_32F))
    out = image.copy()
    cv2.copyTo(corrected, np.asarray(valid, bool).astype(np.uint8), out)
    return out
