"""Image-quality metrics for restoration: PSNR and SSIM on whole frames and on a pixel subset.

Images are uint8 RGB (H, W, 3); the metrics are computed on [0, 1] floats with torchmetrics' SSIM
(Gaussian window 11, sigma 1.5), so evaluation and training validation agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torchmetrics.functional.image import structural_similarity_index_measure

# Identical images have infinite PSNR; per-image values are capped so that means stay finite.
PSNR_CAP_DB = 100.0


@dataclass(frozen=True)
class Scores:
    """PSNR (dB) and SSIM on the whole frame and on the region of interest (NaN when it is empty)."""

    psnr: float
    ssim: float
    psnr_region: float
    ssim_region: float


def _psnr_from_mse(mse: float) -> float:
    return PSNR_CAP_DB if mse <= 10 ** (-PSNR_CAP_DB / 10) else float(-10.0 * np.log10(mse))


def score(pred: np.ndarray, target: np.ndarray, region: np.ndarray | None = None) -> Scores:
    """Scores of ``pred`` against ``target``.

    pred, target: uint8 (H, W, 3) RGB of the same shape.
    region: bool (H, W) or None; the region metrics average the squared error and the SSIM map over it.
    """
    if pred.shape != target.shape or pred.ndim != 3 or pred.shape[2] != 3:
        raise ValueError(f"pred {pred.shape} and target {target.shape} must both be (H, W, 3)")
    p = pred.astype(np.float64) / 255.0
    t = target.astype(np.float64) / 255.0
    sq = ((p - t) ** 2).mean(axis=2)
    pt = torch.from_numpy(p).permute(2, 0, 1)[None].float()
    tt = torch.from_numpy(t).permute(2, 0, 1)[None].float()
    ssim, ssim_map = structural_similarity_index_measure(pt, tt, data_range=1.0, return_full_image=True)
    ssim_px = ssim_map[0].mean(0).numpy()
    if region is None or not region.any():
        psnr_r = ssim_r = float("nan")
    else:
        psnr_r = _psnr_from_mse(float(sq[region].mean()))
        ssim_r = float(ssim_px[region].mean())
    return Scores(_psnr_from_mse(float(sq.mean())), float(ssim), psnr_r, ssim_r)
