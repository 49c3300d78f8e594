"""Reading RGB and depth frames from files: what ``r2c pose estimate`` and the ``r2c_restore`` step take.

Formats: RGB as any image OpenCV reads (PNG, JPEG); depth as a single-channel 16-bit PNG in millimetres (0 = no
depth; what RGB-D cameras and the toolkit's shift sets write) or a 2-D float ``.npy`` in metres. Each refusal is
one sentence naming the file. numpy and OpenCV only (part of the torch-free runtime).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from r2c.errors import R2CError


def read_rgb(path: str | os.PathLike[str], what: str = "image") -> np.ndarray:
    """uint8 (H, W, 3) RGB of the image at ``path``; ``what`` names it in the error sentence."""
    path = Path(path)
    if not path.is_file():
        raise R2CError(f"{what} {path} does not exist.")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise R2CError(f"cannot read {what} {path} as an image.")
    return np.ascontiguousarray(image[:, :, ::-1])


def read_depth(path: str | os.PathLike[str], what: str = "depth") -> np.ndarray:
    """float32 (H, W) metres from a uint16 millimetre PNG (0 stays 0: no depth) or a float ``.npy`` in metres."""
    path = Path(path)
    if not path.is_file():
        raise R2CError(f"{what} {path} does not exist.")
    if path.suffix.lower() == ".npy":
        try:
            depth = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise R2CError(f"cannot read {what} {path}: {err}.") from err
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
            raise R2CError(f"{what} {path} must hold a 2-D float array in metres, got {depth.dtype} {depth.shape}.")
        return depth.astype(np.float32)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16 or image.ndim != 2:
        raise R2CError(f"{what} {path} must be a single-channel 16-bit PNG in millimetres or a float .npy in metres.")
    return image.astype(np.float32) / 1000.0
