"""Charbonnier pixel loss, the paper's L_pix."""

from __future__ import annotations

import torch
from torch import nn


class CharbonnierLoss(nn.Module):
    """mean_j sqrt((pred_j - target_j)^2 + eps^2) over all N = B*C*H*W elements; a smooth L1.

    pred, target: float (B, C, H, W) in [0, 1]. Returns a 0-d tensor. eps = 1e-3 as in the paper (eps is squared,
    unlike BasicSR's eps=1e-12 unsquared variant, so the smoothing width really is 1e-3).
    """

    def __init__(self, eps: float = 1e-3) -> None:
        super().__init__()
        self.eps = float(eps)

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        diff = pred.float() - target.float()
        return torch.sqrt(diff * diff + self.eps * self.eps).mean()
