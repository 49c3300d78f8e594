"""Structural dissimilarity 1 - SSIM as a training loss (torchmetrics' differentiable SSIM)."""

from __future__ import annotations

import torch
from torch import nn
from torchmetrics.functional.image import structural_similarity_index_measure


class SSIMLoss(nn.Module):
    """``1 - SSIM(pred, target)`` over float (B, C, H, W) images in [0, 1]; 0-d float32.

    Charbonnier and colour statistics reward the mean colour, so a model trained on them alone blurs where it
    is unsure (measured on the reference-guided prototype: SSIM below a plain copy of the reference). SSIM
    rewards local structure and contrast. ``pred`` is clamped to [0, 1] first (its data range); the clamp
    passes gradients inside the range.
    """

    def __init__(self, kernel_size: int = 11, sigma: float = 1.5) -> None:
        super().__init__()
        self.kernel_size = int(kernel_size)
        self.sigma = float(sigma)

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        ssim = structural_similarity_index_measure(
            pred.float().clamp(0.0, 1.0), target.float(), data_range=1.0,
            kernel_size=self.kernel_size, sigma=self.sigma,
        )  # fmt: skip
        return 1.0 - ssim
