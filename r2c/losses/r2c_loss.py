"""The R2C objective: lambda_per * L_per + lambda_col * L_col + lambda_pix * L_pix (paper, section R2C), plus an
optional lambda_ssim * (1 - SSIM) structure term (off by default; the paper has none)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch
from torch import nn

from r2c.losses.charbonnier import CharbonnierLoss
from r2c.losses.color_stat import ColorStatLoss
from r2c.losses.perceptual import VGGPerceptualLoss
from r2c.losses.ssim import SSIMLoss


class R2CLoss(nn.Module):
    """Weighted sum of the perceptual (VGG16), colour-statistics and Charbonnier losses.

    pred, target: float (B, 3, H, W) in [0, 1]; ``forward`` returns the 0-d total, ``parts`` the total and each
    unweighted term (for logging). With ``lambda_per == 0`` no VGG is built, so no VGG weights are needed.
    """

    def __init__(
        self,
        lambda_per: float = 0.0,
        lambda_col: float = 0.5,
        lambda_pix: float = 1.0,
        rho: float = 0.5,
        eps: float = 1e-3,
        vgg_layers: Sequence[str] = ("conv1_2", "conv2_2", "conv3_3", "conv4_3"),
        vgg_layer_weights: Sequence[float] | None = (0.1, 0.1, 1.0, 1.0),
        vgg_weights_path: str | os.PathLike[str] | None = None,
        lambda_ssim: float = 0.0,
    ) -> None:
        super().__init__()
        self.lambda_per, self.lambda_col, self.lambda_pix = float(lambda_per), float(lambda_col), float(lambda_pix)
        self.pix = CharbonnierLoss(eps)
        self.col = ColorStatLoss(rho)
        self.per = VGGPerceptualLoss(vgg_layers, vgg_layer_weights, vgg_weights_path) if self.lambda_per > 0 else None
        self.lambda_ssim = float(lambda_ssim)
        self.ssim = SSIMLoss() if self.lambda_ssim > 0 else None

    def parts(self, pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
        """``{"loss": total, "pix": L_pix, "col": L_col[, "per": L_per][, "ssim": 1 - SSIM]}``, 0-d float32 each."""
        out = {"pix": self.pix(pred, target), "col": self.col(pred, target)}
        total = self.lambda_pix * out["pix"] + self.lambda_col * out["col"]
        if self.per is not None:
            out["per"] = self.per(pred, target)
            total = total + self.lambda_per * out["per"]
        if self.ssim is not None:
            out["ssim"] = self.ssim(pred, target)
            total = total + self.lambda_ssim * out["ssim"]
        return {"loss": total, **out}

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return self.parts(pred, target)["loss"]
