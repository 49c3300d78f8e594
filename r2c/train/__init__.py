"""r2c.train: the LightningModule (R2CModule) and the `r2c train` command (LightningCLI)."""

from r2c.train.module import R2CModule

__all__ = ["R2CModule"]
