"""r2c.losses: the R2C training objective and its terms (modules called as loss(pred, target) -> scalar)."""

from r2c.losses.charbonnier import CharbonnierLoss
from r2c.losses.color_stat import ColorStatLoss
from r2c.losses.perceptual import VGGPerceptualLoss, default_vgg16_path, resolve_vgg16_weights, vgg16_layer_names
from r2c.losses.r2c_loss import R2CLoss
from r2c.losses.ssim import SSIMLoss

__all__ = [
    "CharbonnierLoss",
    "ColorStatLoss",
    "R2CLoss",
    "SSIMLoss",
    "VGGPerceptualLoss",
    "default_vgg16_path",
    "resolve_vgg16_weights",
    "vgg16_layer_names",
]
