"""R2CModule: the LightningModule that trains a NAFNet with the R2C objective.

``R2CModule.load_from_checkpoint(path).net`` is the trained NAFNet; loading needs no VGG weights and no extra
arguments (the perceptual loss is built only when training starts, and its VGG is never saved).
``module.hparams["net"]`` is the full architecture (``{"preset": name or None, "width": ..., ...}``), which
``r2c.model.build_nafnet`` turns back into the same network.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_only
from torchmetrics import MeanMetric
from torchmetrics.functional.image import structural_similarity_index_measure
from torchmetrics.image import PeakSignalNoiseRatio

from r2c.atomic import atomic_write_bytes, atomic_write_json
from r2c.data.pair_store import encode_png
from r2c.errors import R2CError
from r2c.losses import R2CLoss, resolve_vgg16_weights
from r2c.model import (
    DEFAULT_PRESET,
    NAFNet,
    NAFNetConfig,
    build_nafnet,
    deepen_state,
    load_image_weights,
    preset_name,
    resolve_config,
    slim_state,
)
from r2c.train.init_weights import read_weights

VAL_METRICS_FILE = "val_metrics.json"
VAL_GRID_FILE = "val_grid.png"


def _load_warm_start(net: NAFNet, state: dict[str, torch.Tensor]) -> None:
    """Load ``state`` into ``net``, deepened or slimmed to its layout first (R2CError when it cannot fit)."""
    load_image_weights(net, slim_state(net, deepen_state(net, state)))


class R2CModule(L.LightningModule):
    """Train R2C: NAFNet ``net`` + ``R2CLoss``, AdamW with a per-step cosine schedule.

    Args:
        net: a preset name (``r2c.model.PRESETS``) or ``{"preset": name, <NAFNetConfig field>: value, ...}``.
        lambda_pix, lambda_col, lambda_per: weights of the Charbonnier, colour-statistics and VGG perceptual terms.
        rho: weight of the mean-absolute-error part of the colour loss. charbonnier_eps: the Charbonnier epsilon.
        vgg_layers, vgg_layer_weights: VGG16 layers (``conv3_3`` = before its ReLU) and their weights a_l.
        vgg_weights_path: VGG16 ImageNet weights file; None = torchvision's cache (never downloaded).
        lr, betas, weight_decay: AdamW; lr_min: where the per-step cosine schedule ends (at the run's last step).
        channels_last: use the channels_last memory format; None = on CUDA only (where it is faster).
        grid_images: validation frames shown in the input | output | target grid.
        lambda_ssim: weight of a 1 - SSIM structure term (0 = the paper's objective).
        init_weights: start from these weights (an r2c checkpoint, an official NAFNet ``.pth``, a
            ``.safetensors`` file or an exported r2c ``.onnx``; see :func:`r2c.train.init_weights.read_weights`);
            an image-only file initialises a conditioned network's image path, and one of a network one level
            shallower is deepened to this one (:func:`r2c.model.nafnet.deepen_state`), one with more blocks per
            level or a larger ``intro`` kernel slimmed to it (:func:`r2c.model.nafnet.slim_state`). Optimiser
            and schedule start fresh; to continue a run with its optimiser, resume it with ``--ckpt_path``
            instead. Read when training starts (a resume's checkpoint then overrides them), so loading a
            checkpoint never needs it.
    """

    def __init__(
        self,
        net: str | dict[str, Any] = DEFAULT_PRESET,
        lambda_pix: float = 1.0,
        lambda_col: float = 0.5,
        lambda_per: float = 0.0,
        rho: float = 0.5,
        charbonnier_eps: float = 1e-3,
        vgg_layers: tuple[str, ...] = ("conv1_2", "conv2_2", "conv3_3", "conv4_3"),
        vgg_layer_weights: tuple[float, ...] = (0.1, 0.1, 1.0, 1.0),
        vgg_weights_path: str | None = None,
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.9),
        weight_decay: float = 0.0,
        lr_min: float = 1e-7,
        channels_last: bool | None = None,
        grid_images: int = 4,
        lambda_ssim: float = 0.0,
        init_weights: str | None = None,
    ) -> None:
        super().__init__()
        if min(lambda_pix, lambda_col, lambda_per, lambda_ssim, rho) < 0 or lr <= 0 or grid_images < 0:
            raise R2CError("model loss weights (lambda_*, rho) must be >= 0 and model.lr > 0.")
        config = resolve_config(net)
        self.save_hyperparameters()
        # Store the resolved architecture (plain lists and ints) so a checkpoint rebuilds exactly this network.
        self.hparams["net"] = {"preset": preset_name(config), **config.to_dict()}
        self.hparams["vgg_layers"] = list(vgg_layers)
        self.hparams["vgg_layer_weights"] = [float(w) for w in vgg_layer_weights]
        self.hparams["betas"] = [float(b) for b in betas]
        self.net = build_nafnet(config)
        self.criterion: R2CLoss | None = None  # built in setup("fit"): it may need VGG weights
        # PSNR pools the squared error over every validation pixel (torchmetrics' default reduction), so a frame
        # that the input already matches exactly (clean pairs) cannot make the figure infinite; SSIM is the mean
        # over frames. "missing" = pixels the mask marks as missing in the input; "input" = the input itself
        # scored as a restoration (the baseline to beat).
        self.val_psnr, self.val_ssim = PeakSignalNoiseRatio(data_range=1.0), MeanMetric()
        self.val_mse_missing, self.val_ssim_missing = MeanMetric(), MeanMetric()
        self.val_psnr_input, self.val_ssim_input = PeakSignalNoiseRatio(data_range=1.0), MeanMetric()
        self.val_missing_fraction = MeanMetric()
        self._grid_rows: list[np.ndarray] = []
        self.last_val_metrics: dict[str, Any] | None = None
        self.last_val_step: int | None = None
        self._channels_last = False  # decided in setup(), once the device is known
        self._val_images = 0
        self._init_state: dict[str, torch.Tensor] | None = None  # init_weights read by check_ready()

    # ----- configuration -----
    @property
    def net_config(self) -> NAFNetConfig:
        return self.net.config

    @property
    def preset(self) -> str | None:
        """The preset name of the network, or None for a custom architecture."""
        return preset_name(self.net.config)

    def check_ready(self) -> None:
        """Raise R2CError now if training would fail at setup (missing VGG weights)."""
        if self.hparams.lambda_per > 0:
            resolve_vgg16_weights(self.hparams.vgg_weights_path)
        if self.hparams.get("init_weights"):
            self._init_state = read_weights(self.hparams.init_weights)  # kept for setup(): read the file once
            probe = build_nafnet(self.net.config)
            _load_warm_start(probe, self._init_state)

    def build_criterion(self) -> R2CLoss:
        hp = self.hparams
        return R2CLoss(
            lambda_per=hp.lambda_per, lambda_col=hp.lambda_col, lambda_pix=hp.lambda_pix, rho=hp.rho,
            eps=hp.charbonnier_eps, vgg_layers=hp.vgg_layers, vgg_layer_weights=hp.vgg_layer_weights,
            vgg_weights_path=hp.vgg_weights_path, lambda_ssim=hp.get("lambda_ssim", 0.0),
        )

    def setup(self, stage: str) -> None:
        if stage == "fit" and self.hparams.get("init_weights"):
            state = self._init_state if self._init_state is not None else read_weights(self.hparams.init_weights)
            _load_warm_start(self.net, state)
            self._init_state = None
        if stage == "fit" and self.criterion is None:
            self.criterion = self.build_criterion()
        flag = self.hparams.channels_last
        device = self.trainer.strategy.root_device if self._trainer is not None else self.device
        self._channels_last = bool(flag) if flag is not None else device.type == "cuda"
        if self._channels_last:
            self.net.to(memory_format=torch.channels_last)

    def configure_optimizers(self) -> dict[str, Any]:
        hp = self.hparams
        optimizer = torch.optim.AdamW(self.net.parameters(), lr=hp.lr, betas=tuple(hp.betas),
                                      weight_decay=hp.weight_decay)
        total = int(self.trainer.estimated_stepping_batches)
        if total <= 0 or total == math.inf:
            raise R2CError("set trainer.max_steps (or trainer.max_epochs) so the cosine schedule knows its length.")
        # Per-step cosine from lr to lr_min over the whole run, as the NAFNet recipe does.
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=total, eta_min=hp.lr_min)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    def on_train_start(self) -> None:
        self.fit_schedule_to_run()

    def fit_schedule_to_run(self) -> None:
        """Put the restored cosine schedule on this run's length, ``model.lr`` and ``model.lr_min``.

        A resume restores the scheduler's saved state, which holds the old run's length: a 6-step run resumed to 8
        steps would restart the cosine (lr back up from lr_min). This sets the schedule to the one
        ``configure_optimizers`` builds for this run and each group's lr to its closed-form value at the restored
        step, from which CosineAnnealingLR's recursion continues; on a fresh run it changes nothing.
        """
        hp = self.hparams
        total = int(self.trainer.estimated_stepping_batches)
        for config in self.trainer.lr_scheduler_configs:
            scheduler = config.scheduler
            if not isinstance(scheduler, torch.optim.lr_scheduler.CosineAnnealingLR):
                continue
            groups = scheduler.optimizer.param_groups
            wanted = (total, float(hp.lr_min), [float(hp.lr)] * len(groups))
            if (scheduler.T_max, scheduler.eta_min, scheduler.base_lrs) == wanted:
                continue
            scheduler.T_max, scheduler.eta_min, scheduler.base_lrs = wanted
            lr = cosine_lr(scheduler.last_epoch, total, float(hp.lr), float(hp.lr_min))
            for group in groups:
                group["initial_lr"], group["lr"] = float(hp.lr), lr
            scheduler._last_lr = [lr] * len(groups)  # what get_last_lr() (and LearningRateMonitor) report

    # ----- steps -----
    def _to_float(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        fmt = torch.channels_last if self._channels_last else torch.contiguous_format
        x = (batch["input"].float() / 255.0).contiguous(memory_format=fmt)
        y = (batch["target"].float() / 255.0).contiguous(memory_format=fmt)
        return x, y

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """float (N, 3, H, W) in [0, 1] -> restored float (N, 3, H, W), not clamped (image-only networks)."""
        return self.net(x)

    def restore(self, x: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The network on ``x`` (float (N, 3, H, W)) with the batch's conditioning its inputs ask for: the valid
        mask (1 - ``mask``) and the reference frame (float in [0, 1], zeros = none)."""
        inputs = self.net.config.inputs
        if "valid" not in inputs:
            return self.net(x)
        valid = (~batch["mask"]).to(x.dtype)
        if "reference" not in inputs:
            return self.net(x, valid)
        fmt = torch.channels_last if self._channels_last else torch.contiguous_format
        reference = (batch["reference"].to(x.dtype) / 255.0).contiguous(memory_format=fmt)
        return self.net(x, valid, reference)

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        if self.criterion is None:
            self.criterion = self.build_criterion()
        x, y = self._to_float(batch)
        parts = self.criterion.parts(self.restore(x, batch), y)
        loss = parts["loss"]
        bad = not bool(torch.isfinite(loss))
        if self.trainer.world_size > 1:  # every rank must stop together, or the others hang in all-reduce
            bad = self.trainer.strategy.reduce_boolean_decision(bad, all=False)
        if bad:
            raise R2CError(
                f"the training loss became {loss.item()} at step {self.global_step}; lower model.lr or check the "
                "pair store (the last good weights are in last.ckpt if one was saved)."
            )
        self.log("train/loss", loss, prog_bar=True)
        for name, value in parts.items():
            if name != "loss":
                self.log(f"train/{name}", value)
        self.log("train/lr", self.trainer.optimizers[0].param_groups[0]["lr"])
        return loss

    def on_validation_epoch_start(self) -> None:
        self._grid_rows = []
        self._val_images = 0

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        x, y = self._to_float(batch)
        self._val_images += len(x)  # on this process; summed over processes at the epoch end
        # The forward pass and the metrics in fp32 even under mixed precision: val/psnr picks best.ckpt, so it must
        # score the weights, not bf16 rounding of the output (and SSIM's Gaussian filter is a convolution autocast
        # would cast too).
        with torch.autocast(device_type=self.device.type, enabled=False):
            pred = self.restore(x.float(), batch).float().clamp(0.0, 1.0)
            self._update_metrics(x.float(), pred, y.float(), batch["mask"].float())

    def _update_metrics(self, x: torch.Tensor, pred: torch.Tensor, y: torch.Tensor, mask: torch.Tensor) -> None:
        """x, pred, y: float (B, 3, H, W) in [0, 1]; mask: float (B, 1, H, W), 1 where the input pixel is missing."""
        ssim, ssim_map = structural_similarity_index_measure(
            pred, y, data_range=1.0, reduction="none", return_full_image=True
        )
        self.val_psnr.update(pred, y)
        self.val_ssim.update(ssim)
        # The input itself as a restoration: the baseline the network must beat.
        self.val_psnr_input.update(x, y)
        self.val_ssim_input.update(structural_similarity_index_measure(x, y, data_range=1.0, reduction="none"))
        self.val_missing_fraction.update(mask.flatten(1).mean(1))
        # Missing pixels only: their pooled squared error, and the local SSIM map averaged over them. Frames without
        # missing pixels enter with weight 0, so every DDP process updates (and later syncs) the same metrics; no
        # missing pixel anywhere gives 0/0 = NaN, reported as null.
        count = mask.flatten(1).sum(1) * pred.shape[1]
        self.val_mse_missing.update(masked_mean((pred - y).square(), mask), weight=count)
        self.val_ssim_missing.update(masked_mean(ssim_map, mask), weight=count)
        if len(self._grid_rows) < self.hparams.grid_images:
            for i in range(min(len(x), self.hparams.grid_images - len(self._grid_rows))):
                self._grid_rows.append(grid_row(x[i], pred[i], y[i]))

    def on_validation_epoch_end(self) -> None:
        metrics = {
            "psnr": self.val_psnr, "ssim": self.val_ssim, "psnr_missing": self.val_mse_missing,
            "ssim_missing": self.val_ssim_missing, "psnr_input": self.val_psnr_input,
            "ssim_input": self.val_ssim_input, "missing_fraction": self.val_missing_fraction,
        }
        values = {}
        for name, metric in metrics.items():
            value = float(metric.compute()) if metric.update_called else float("nan")
            metric.reset()
            if name == "psnr_missing" and not math.isnan(value):
                value = -10.0 * math.log10(max(value, 1e-10))  # pooled MSE -> PSNR (data range 1)
            values[name] = value
            if not math.isnan(value):
                self.log(f"val/{name}", value, sync_dist=False)
        if self.trainer.sanity_checking:
            return
        count = torch.tensor(float(self._val_images), device=self.device)
        self._val_images = int(self.trainer.strategy.reduce(count, reduce_op="sum").item())  # over all processes
        self.last_val_metrics = {k: (None if math.isnan(v) else round(v, 4)) for k, v in values.items()}
        self.last_val_step = int(self.global_step)  # the same on every process (DDP decisions rely on it)
        self._write_outputs()

    @rank_zero_only
    def _write_outputs(self) -> None:
        root = Path(self.trainer.default_root_dir)
        record = {
            "step": int(self.global_step),
            "epoch": int(self.current_epoch),
            "preset": self.preset,
            "net": dict(self.hparams["net"]),
            "num_val_images": self._val_images,
            **(self.last_val_metrics or {}),
        }
        atomic_write_json(root / VAL_METRICS_FILE, record)
        if self._grid_rows:
            grid = np.concatenate(self._grid_rows, axis=0)
            png = encode_png(grid)
            atomic_write_bytes(root / VAL_GRID_FILE, png)
            atomic_write_bytes(root / "grids" / f"val_step{self.global_step:07d}.png", png)
            self._log_grid(grid)

    def _log_grid(self, grid: np.ndarray) -> None:
        for logger in self.loggers:
            name = type(logger).__name__
            try:
                if name == "WandbLogger":
                    logger.log_image(key="val/grid", images=[grid], step=self.global_step,
                                     caption=["input | output | target"])
                elif name == "TensorBoardLogger":
                    logger.experiment.add_image("val/grid", grid, self.global_step, dataformats="HWC")
            except Exception as err:  # a logger failing to show a picture must not stop training
                self.print(f"could not log the validation grid to {name}: {err}")


def cosine_lr(step: int, total: int, lr: float, lr_min: float) -> float:
    """The learning rate at optimizer step ``step`` of a ``total``-step cosine from ``lr`` to ``lr_min``."""
    step = min(max(step, 0), total)
    return lr_min + (lr - lr_min) * (1.0 + math.cos(math.pi * step / total)) / 2.0


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` (B, C, H, W) over the pixels where ``mask`` (B, 1, H, W) is 1; (B,), 0 where none."""
    weight = mask.expand_as(values)
    return (values * weight).flatten(1).sum(1) / weight.flatten(1).sum(1).clamp_min(1.0)


def grid_row(inp: torch.Tensor, out: torch.Tensor, target: torch.Tensor) -> np.ndarray:
    """One uint8 (H, 3W, 3) row: input | output | target, from float (3, H, W) tensors in [0, 1]."""
    row = torch.cat([inp.float(), out.float(), target.float()], dim=2).clamp(0, 1)
    return (row.permute(1, 2, 0) * 255.0 + 0.5).to(torch.uint8).cpu().numpy()
