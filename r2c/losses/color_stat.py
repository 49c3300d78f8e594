"""Colour-statistics loss, the paper's L_col."""

from __future__ import annotations

import torch
from torch import nn


class ColorStatLoss(nn.Module):
    """(1/C) (||mu(pred) - mu(target)||_1 + ||sigma(pred) - sigma(target)||_1) + (rho/N) ||pred - target||_1.

    mu and sigma are per-image, per-channel spatial means and (population) standard deviations, so the first term
    penalises global colour casts and contrast changes that a per-pixel loss averages away. The statistics term is
    averaged over the batch; N = C*H*W per image, so the last term is rho times the mean absolute error.

    pred, target: float (B, C, H, W) in [0, 1]. Returns a 0-d tensor.
    std_eps: added to the variance before the square root; it keeps the gradient finite on flat crops
    (d sqrt(v)/dv is infinite at v = 0), and at 1e-8 it moves sigma by at most 1e-4.
    """

    def __init__(self, rho: float = 1.0, std_eps: float = 1e-8) -> None:
        super().__init__()
        self.rho = float(rho)
        self.std_eps = float(std_eps)

    def _stats(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean = x.mean(dim=(2, 3))
        var = (x - mean[:, :, None, None]).square().mean(dim=(2, 3))
        return mean, torch.sqrt(var + self.std_eps)

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        pred, target = pred.float(), target.float()
        mu_p, sd_p = self._stats(pred)
        mu_t, sd_t = self._stats(target)
        channels = pred.shape[1]
        # sum over channels / C, then the batch mean: one image's formula, averaged over the batch.
        stat = ((mu_p - mu_t).abs().sum(dim=1) + (sd_p - sd_t).abs().sum(dim=1)) / channels
        return stat.mean() + self.rho * (pred - target).abs().mean()
