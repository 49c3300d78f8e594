"""The classical fill of a re-render's holes: OpenCV's Telea inpainting, the baseline every table compares with.

It lives in the runtime because the robot step may use it too (a view without a usable model), and the
evaluation and the simulator's views must fill holes exactly as the runtime does.
"""

from __future__ import annotations

import cv2
import numpy as np

TELEA_RADIUS = 3  # pixels around a hole that Telea reads; larger smears more on 128-224 px views


def telea(image: np.ndarray, missing: np.ndarray, radius: int = TELEA_RADIUS) -> np.ndarray:
    """OpenCV Telea inpainting of the ``missing`` (bool HxW) pixels of a uint8 (H, W, 3) RGB image.

    Returns a new uint8 (H, W, 3) image; pixels outside ``missing`` are unchanged.
    """
    return cv2.inpaint(image, missing.astype(np.uint8), radius, cv2.INPAINT_TELEA)
