"""Photometric and sensor differences between a moved camera and the training camera, for training pairs.

A re-render carries the moved camera's colours: another exposure, white balance and tone curve, a little
defocus or motion blur, and sensor noise. None of this exists in a pair whose valid pixels are copies of the
target, so a model trained only on such pairs leaves it in place. This module applies a severity-controlled,
recorded draw of these effects to the valid pixels of a degraded input (holes stay black).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np


@dataclass(frozen=True)
class PhotometricConfig:
    """Ranges at severity 1 (each scales linearly with the drawn severity); ``probability`` of any change.

    exposure_stops: gain 2**e with e in [-x, x]. white_balance: per-channel gain in [1 - x, 1 + x] (green fixed,
    so the brightness is the exposure's). gamma: exponent in [1 / (1 + x), 1 + x]. blur_sigma: Gaussian blur
    sigma in pixels, up to x. noise_std: additive Gaussian noise, up to x (in 0-255 grey levels), plus a
    shot-noise part that grows with brightness.
    """

    probability: float = 0.35
    exposure_stops: float = 0.35
    white_balance: float = 0.08
    gamma: float = 0.15
    blur_sigma: float = 0.8
    noise_std: float = 3.0

    def validate(self) -> None:
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError("photometric probability must lie in [0, 1]")
        if min(self.exposure_stops, self.white_balance, self.gamma, self.blur_sigma, self.noise_std) < 0:
            raise ValueError("photometric ranges must be non-negative")


def apply_photometric(
    image: np.ndarray, valid: np.ndarray, rng: np.random.Generator, config: PhotometricConfig
) -> tuple[np.ndarray, dict[str, Any]]:
    """Draw and apply a camera difference to the valid pixels of ``image``.

    image: uint8 (H, W, 3) RGB; valid: bool (H, W), True where the pixel carries a re-rendered colour.
    Returns the new uint8 image (invalid pixels unchanged, i.e. black) and the drawn parameters
    (``{"photometric": False}`` when this pair draws no change). Every draw comes from ``rng``.
    """
    if rng.random() >= config.probability:
        return image, {"photometric": False}
    s = float(rng.uniform(0.2, 1.0))
    exposure = float(rng.uniform(-1.0, 1.0)) * config.exposure_stops * s
    wb = rng.uniform(-1.0, 1.0, size=3) * config.white_balance * s
    wb[1] = 0.0
    gamma_span = 1.0 + config.gamma * s
    gamma = float(np.exp(rng.uniform(-1.0, 1.0) * np.log(gamma_span)))
    sigma = float(rng.uniform(0.0, 1.0)) * config.blur_sigma * s
    noise = float(rng.uniform(0.0, 1.0)) * config.noise_std * s
    x = image.astype(np.float32) / 255.0
    x = np.power(np.clip(x * (2.0**exposure) * (1.0 + wb.astype(np.float32)), 0.0, 1.0), gamma)
    if sigma > 0.3:
        # Blur only from valid neighbours (normalised convolution), so holes do not bleed black into the edges.
        w = valid.astype(np.float32)
        num = cv2.GaussianBlur(x * w[..., None], (0, 0), sigma)
        den = cv2.GaussianBlur(w, (0, 0), sigma)[..., None]
        x = np.where(den > 1e-3, num / np.maximum(den, 1e-3), x)
    if noise > 0:
        std = (noise / 255.0) * np.sqrt(0.5 + x)  # read noise plus a brightness-dependent (shot) part
        x = x + rng.standard_normal(x.shape).astype(np.float32) * std
    out = np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out[~valid] = image[~valid]
    params = {
        "photometric": True,
        "photo_severity": round(s, 6),
        "exposure_stops": round(exposure, 6),
        "white_balance": [round(float(v), 6) for v in wb],
        "gamma": round(gamma, 6),
        "blur_sigma": round(sigma, 6),
        "noise_std": round(noise, 6),
    }
    return out, params


def config_record(config: PhotometricConfig) -> dict[str, Any]:
    """The configuration as a JSON-serialisable dict."""
    return asdict(config)
