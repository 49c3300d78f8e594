"""Keep the re-render's own valid pixels when an image-only model restores a lightly damaged view.

An image-only R2C is trained on pairs whose valid pixels carry the resampling, misalignment and shading errors of
moves up to ~1 m, so it corrects valid pixels the way a large move needs. After a small move (few holes) those
pixels are mostly right already and its corrections cost more than they bring: on the development views at 0.1 m
(~9 % of pixels missing) keeping them and taking only the holes from the model gains +0.30 dB, while beyond
0.2 m (20-45 % missing) the model's valid pixels are as good or better. A reference-guided model does improve
valid pixels at every move (the reference shows them), so this applies to image-only restorations only.
"""

from __future__ import annotations

import numpy as np

# Share of missing pixels below which an image-only restoration keeps the re-render's valid pixels; chosen on the
# development set (0.05: +0.14 dB at 0.1 m; 0.10: +0.30; 0.15 and more: -0.02..-0.04 dB at 0.7-0.9 m).
KEEP_VALID_BELOW = 0.10


def keep_valid_pixels(
    rerender: np.ndarray, valid: np.ndarray, restored: np.ndarray, below: float = KEEP_VALID_BELOW
) -> np.ndarray:
    """``restored`` (uint8 HxWx3) with the re-render's (uint8 HxWx3) ``valid`` (bool HxW) pixels put back when
    fewer than ``below`` of all pixels are missing; otherwise ``restored`` itself. ``below`` 0 never keeps them."""
    if rerender.shape != restored.shape or valid.shape != restored.shape[:2]:
        raise ValueError(
            f"re-render {rerender.shape}, valid {valid.shape} and restored {restored.shape} must share the image size"
        )
    if 1.0 - float(np.count_nonzero(valid)) / valid.size >= below:
        return restored
    return np.where(valid[..., None], rerender, restored)
