"""Between LeRobot's tensors and the runtime's arrays.

LeRobot carries a camera image as a float tensor in [0, 1], channel-first: (B, C, H, W) after its batch step,
(C, H, W) before it (uint8 is accepted too, as some datasets return it). Depth comes as (B, 1, H, W) or
(B, H, W) batched, (1, H, W) or (H, W) unbatched (a tensor or a numpy array). :mod:`r2c.runtime` wants uint8
(H, W, 3) RGB and float32 (H, W) metres per frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from r2c.errors import R2CError


def _desc(value: Any) -> str:
    if isinstance(value, torch.Tensor | np.ndarray):
        return f"{value.dtype} of shape {tuple(value.shape)}"
    return type(value).__name__


def images_to_uint8(image: Any, key: str) -> tuple[np.ndarray, bool]:
    """LeRobot image tensor -> (uint8 (B, H, W, 3) RGB on the CPU, whether it was batched).

    ``image``: float (B, 3, H, W) / (3, H, W) in [0, 1] (values outside are clipped), or uint8 in the same layout.
    """
    if not isinstance(image, torch.Tensor) or image.ndim not in (3, 4) or image.shape[-3] != 3:
        raise R2CError(
            f"{key} must be a LeRobot image tensor (B, 3, H, W) or (3, H, W), got {_desc(image)}."
        )
    batched = image.ndim == 4
    frames = image if batched else image.unsqueeze(0)
    frames = frames.detach().to("cpu")
    if frames.dtype != torch.uint8:
        # Round, not truncate: a uint8 frame that LeRobot divided by 255 comes back as the same bytes.
        frames = frames.to(torch.float32).clamp(0.0, 1.0).mul(255.0).round().to(torch.uint8)
    return frames.permute(0, 2, 3, 1).contiguous().numpy(), batched


def uint8_to_images(rgb: np.ndarray, like: torch.Tensor, batched: bool) -> torch.Tensor:
    """uint8 (B, H, W, 3) RGB -> a tensor in ``like``'s layout, dtype and device ((B, 3, H, W) or (3, H, W);
    float in [0, 1], or uint8 if ``like`` was uint8)."""
    frames = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2)
    if like.dtype != torch.uint8:
        frames = frames.to(torch.float32).div_(255.0)
    frames = frames.to(device=like.device, dtype=like.dtype)
    return frames if batched else frames[0]


def depth_to_metres(depth: Any, key: str, batched: bool, batch: int, scale: float) -> np.ndarray:
    """LeRobot depth (tensor or array) -> float32 (B, H, W) metres on the CPU (``scale`` = metres per unit).

    Batched: (B, 1, H, W) or (B, H, W); unbatched: (1, H, W) or (H, W). The batch size must match the image's.
    """
    if isinstance(depth, torch.Tensor):
        array = depth.detach().to("cpu", torch.float32).numpy()
    elif isinstance(depth, np.ndarray):
        array = depth.astype(np.float32, copy=False)
    else:
        raise R2CError(f"{key} must be a depth tensor or array, got {_desc(depth)}.")
    if batched:
        if array.ndim == 4 and array.shape[1] == 1:
            array = array[:, 0]
        ok = array.ndim == 3 and array.shape[0] == batch
        expected = f"(B, 1, H, W) or (B, H, W) with B = {batch} like the image"
    else:
        if array.ndim == 3 and array.shape[0] == 1:
            array = array[0]
        ok = array.ndim == 2
        array = array[None] if ok else array
        expected = "(1, H, W) or (H, W) like the unbatched image"
    if not ok:
        raise R2CError(f"{key} must be depth of shape {expected}, got {_desc(depth)}.")
    return array * np.float32(scale) if scale != 1.0 else array
