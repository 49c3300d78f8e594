"""`r2c train RECIPE.yaml [overrides]`: LightningCLI over R2CModule and R2CDataModule.

Overrides use LightningCLI's syntax (``--trainer.max_steps=20 --data.root=DIR --model.net=r2c-tiny``). Besides the
``trainer``, ``model`` and ``data`` sections a recipe has ``name`` (run name), ``log`` (auto | wandb | csv |
tensorboard | none), ``wandb_project``, ``threads`` (torch CPU threads), ``seed_everything`` and ``ckpt_path``
(resume), and optionally ``base`` (a recipe this one continues: only the keys that differ, see
:mod:`r2c.train.recipe`). Every output of a run goes under ``trainer.default_root_dir`` (default
``checkpoints/<name>/``):

    DIR/last.ckpt, DIR/best.ckpt     Lightning checkpoints (best by val/psnr)
    DIR/val_metrics.json             figures of the latest validation (the final one once the run ends)
    DIR/val_grid.png, DIR/grids/     input | output | target grids of validation frames
    DIR/config.yaml                  the fully resolved recipe
    DIR/csv/, DIR/wandb/             logs
"""

from __future__ import annotations

import math
import netrc
import os
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import torch
from jsonargparse import ArgumentError
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch import Callback, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, SaveConfigCallback
from lightning.pytorch.plugins.io import CheckpointIO
from lightning.pytorch.utilities import rank_zero_info

from r2c.atomic import WRITE_ERRNOS, atomic_write_text, write_error
from r2c.data.datamodule import R2CDataModule
from r2c.errors import R2CError
from r2c.train.last_checkpoint import AtomicCheckpointIO, SaveLastCheckpoint, check_resumable, save_checkpoint
from r2c.train.module import VAL_GRID_FILE, VAL_METRICS_FILE, R2CModule
from r2c.train.recipe import config_args

USAGE = (
    "usage: r2c train RECIPE.yaml [--trainer.KEY=VALUE] [--model.KEY=VALUE] [--data.KEY=VALUE] [--name=NAME]\n"
    "                 [--log=auto|wandb|csv|tensorboard|none] [--ckpt_path=PATH|last]\n"
    "Run 'r2c train RECIPE.yaml --help' for every key and its default."
)
MONITOR = "val/psnr"


class _SaveConfig(SaveConfigCallback):
    """Write the resolved recipe to DIR/config.yaml (overwriting on resume) instead of the logger's folder."""

    def save_config(self, trainer: Trainer, pl_module: Any, stage: str) -> None:
        # Atomically: a resume on a full disk must not truncate the recipe of the run it resumes.
        text = self.parser.dump(self.config, skip_none=False)
        atomic_write_text(Path(trainer.default_root_dir) / "config.yaml", text)


class R2CLightningCLI(LightningCLI):
    """LightningCLI with r2c's run folder, loggers, checkpoints and precision defaults."""

    def __init__(self, args: list[str], extra_callbacks: Sequence[Callback] = ()) -> None:
        self._extra_callbacks = list(extra_callbacks)
        super().__init__(
            R2CModule,
            R2CDataModule,
            save_config_callback=_SaveConfig,
            save_config_kwargs={"save_to_log_dir": False},
            parser_kwargs={"exit_on_error": False, "prog": "r2c train"},
            seed_everything_default=0,
            args=args,
            run=False,
            auto_configure_optimizers=False,
            load_from_checkpoint_support=False,
        )

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_argument("--name", type=str, default="r2c", help="run name; outputs go to checkpoints/<name>/")
        parser.add_argument(
            "--log", type=Literal["auto", "wandb", "csv", "tensorboard", "none"], default="auto",
            help="logger: auto = wandb (offline unless logged in or WANDB_MODE says otherwise) plus CSV; "
                 "CSV alone when wandb is not installed",
        )
        parser.add_argument("--wandb_project", type=str, default="r2c", help="wandb project name")
        parser.add_argument("--threads", type=int | None, default=None,
                            help="torch CPU threads (default: torch's choice); 1 is faster on a CPU shared with "
                                 "other jobs, where threads waiting on each other stall")
        parser.add_argument("--ckpt_path", type=str | None, default=None,
                            help="checkpoint to resume from ('last' = DIR/last.ckpt)")

    def before_instantiate_classes(self) -> None:
        cfg = self.config
        if not re.fullmatch(r"[A-Za-z0-9._-]+", cfg.name):
            raise R2CError(f"run name '{cfg.name}' may only use letters, digits, '.', '_' and '-'.")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        if cfg.trainer.default_root_dir is None:
            cfg.trainer.default_root_dir = os.path.join("checkpoints", cfg.name)
        max_steps = cfg.trainer.max_steps
        interval = cfg.trainer.val_check_interval
        # A short override run (--trainer.max_steps=20) must still validate and keep a best checkpoint.
        if isinstance(interval, int) and max_steps and 0 < max_steps < interval:
            cfg.trainer.val_check_interval = max_steps
        if cfg.trainer.precision is None and torch.cuda.is_available() and cfg.trainer.accelerator != "cpu":
            # NAFNet's LayerNorm runs in fp32 under autocast; bf16 needs no loss scaling where supported.
            cfg.trainer.precision = "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        cfg = self.config
        root = Path(cfg.trainer.default_root_dir)
        if cfg.trainer.logger is None:
            kwargs["logger"] = make_loggers(cfg.log, root, cfg.name, cfg.wandb_project)
        self.checkpoint = ModelCheckpoint(
            dirpath=root, filename="best", monitor=MONITOR, mode="max", save_top_k=1, save_last=False,
            auto_insert_metric_name=False,
        )
        # As LightningCLI.instantiate_trainer, plus our callbacks at construction time (so Lightning adds no
        # default ModelCheckpoint of its own).
        callbacks = [self._get(self.config_init, c) for c in self._parser(self.subcommand).callback_keys]
        config = {**self._get(self.config_init, "trainer", default={}), **kwargs}
        plugins = config.get("plugins")
        plugins = [] if plugins is None else list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
        if not any(isinstance(p, CheckpointIO) for p in plugins):  # a recipe's own CheckpointIO wins
            config["plugins"] = [*plugins, AtomicCheckpointIO()]
        ours = [self.checkpoint, SaveLastCheckpoint(root)]
        return self._instantiate_trainer(config, [*callbacks, *ours, *self._extra_callbacks])


def wandb_logged_in() -> bool:
    """True when wandb has an API key (environment or ~/.netrc); never contacts the network."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    try:
        return netrc.netrc().authenticators("api.wandb.ai") is not None
    except (OSError, netrc.NetrcParseError):
        return False


def make_loggers(kind: str, root: Path, name: str, project: str) -> list[Any] | bool:
    """Loggers for ``--log``: wandb (offline unless logged in or WANDB_MODE is set) + CSV, CSV, TensorBoard, none."""
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    if kind == "none":
        return False
    csv = CSVLogger(str(root), name="csv")
    if kind == "csv":
        return [csv]
    if kind == "tensorboard":
        return [TensorBoardLogger(str(root), name="tensorboard"), csv]
    try:
        import wandb  # noqa: F401
    except ImportError:
        if kind == "wandb":
            raise R2CError("--log=wandb needs the wandb package: pip install wandb (or use --log=csv).") from None
        return [csv]
    from lightning.pytorch.loggers import WandbLogger

    mode = os.environ.get("WANDB_MODE")
    offline = mode in ("offline", "dryrun") if mode else not wandb_logged_in()
    (root / "wandb").mkdir(parents=True, exist_ok=True)
    return [WandbLogger(project=project, name=name, save_dir=str(root), offline=offline), csv]


def _argument_error_sentence(err: BaseException) -> str:
    """jsonargparse's (possibly multi-line) message as one sentence naming the offending key."""
    text = " ".join(str(err).split())
    hint = "see 'r2c train RECIPE.yaml --help' for the valid keys"
    if m := re.search(r"unrecognized arguments: (.+)", text, re.IGNORECASE):
        option = m.group(1).split()[0].split("=")[0]
        return f"unknown recipe key {option.lstrip('-')}; {hint}."
    if m := re.search(r"Group '([^']+)' does not accept option '([^']+)'", text):
        return f"unknown recipe key {m.group(1)}.{m.group(2)}; {hint}."
    if m := re.search(r"Option '([^']+)' is not accepted", text):
        return f"unknown recipe key {m.group(1)}; {hint}."
    if m := re.search(r'Parser key "([^"]+)": (.*)', text):
        return f"bad value for recipe key {m.group(1)}: {m.group(2).rstrip('.')[:200]}."
    return f"invalid recipe: {text.rstrip('.')[:300]}."


def run(argv: Sequence[str], extra_callbacks: Sequence[Callback] = ()) -> dict[str, Any]:
    """Train from ``argv`` = [RECIPE.yaml, overrides...]; returns ``{"root", "metrics", "best", "last"}``."""
    argv = list(argv)
    recipe = Path(argv[0])  # config_args says so in one sentence when it is missing
    try:
        with warnings.catch_warnings():
            # We pass argv explicitly on purpose; Lightning warns whenever sys.argv also has arguments.
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
            cli = R2CLightningCLI([*config_args(recipe), *argv[1:]], extra_callbacks)
    except ArgumentError as err:
        raise R2CError(_argument_error_sentence(err)) from None
    except MisconfigurationException as err:  # e.g. --trainer.accelerator=gpu on a machine without one
        raise R2CError(f"invalid trainer settings: {' '.join(str(err).split())[:300]}") from None
    model, data, trainer = cli.model, cli.datamodule, cli.trainer
    root = Path(trainer.default_root_dir)
    ckpt_path = cli.config.ckpt_path
    if ckpt_path == "last":
        ckpt_path = str(root / "last.ckpt")
    if ckpt_path and not Path(ckpt_path).is_file():
        raise R2CError(f"checkpoint to resume from {ckpt_path} does not exist.")
    if ckpt_path:
        check_resumable(Path(ckpt_path))
    # Fail before any step (and before DDP starts more processes) on a bad store or missing VGG weights.
    data.check()
    model.check_ready()
    try:
        trainer.fit(model, datamodule=data, ckpt_path=ckpt_path)
        if trainer.interrupted:
            raise R2CError("training was interrupted; resume with --ckpt_path=last.")
        # Decided from the module's own state, identical on every DDP process (a file written by rank 0 is not).
        if model.last_val_step != trainer.global_step:
            # The run did not end on a validation step: validate the final weights and keep them as last.ckpt.
            trainer.validate(model, datamodule=data, verbose=False)
            save_checkpoint(trainer, root / "last.ckpt")
            _maybe_update_best(cli.checkpoint, trainer, model, root)
    except OSError as err:
        # A full or read-only disk: one sentence naming the file, else the run folder (a logger's failed write
        # names no file).
        if err.errno not in WRITE_ERRNOS:
            raise
        raise write_error(err.filename or root, err) from err
    metrics = {"step": model.last_val_step, **(model.last_val_metrics or {})}
    if trainer.is_global_zero:
        _print_summary(root, metrics)
    return {"root": root, "metrics": metrics, "best": root / "best.ckpt", "last": root / "last.ckpt"}


def _maybe_update_best(ckpt: ModelCheckpoint, trainer: Trainer, model: R2CModule, root: Path) -> None:
    psnr = (model.last_val_metrics or {}).get("psnr")
    best = ckpt.best_model_score
    if psnr is not None and (best is None or psnr > float(best) or not (root / "best.ckpt").is_file()):
        save_checkpoint(trainer, root / "best.ckpt")


def _fmt(value: float | None, unit: str = "") -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.4g}{unit}"


def _print_summary(root: Path, m: dict[str, Any]) -> None:
    rank_zero_info(
        f"r2c train: step {m.get('step')}: val PSNR {_fmt(m.get('psnr'), ' dB')} (input {_fmt(m.get('psnr_input'))}),"
        f" SSIM {_fmt(m.get('ssim'))} (input {_fmt(m.get('ssim_input'))}), missing pixels PSNR "
        f"{_fmt(m.get('psnr_missing'), ' dB')} SSIM {_fmt(m.get('ssim_missing'))}; "
        f"{root / VAL_METRICS_FILE}, {root / VAL_GRID_FILE}, {root / 'best.ckpt'}"
    )


def main(argv: Sequence[str]) -> int:
    """Entry point of ``r2c train``; returns the exit status."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    if any(a in ("-h", "--help") for a in argv[1:]):
        try:
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
            R2CLightningCLI([*config_args(Path(argv[0])), "--help"])
        except SystemExit as done:
            return int(done.code or 0)
    run(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
