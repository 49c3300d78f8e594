"""Training: the datamodule, R2CModule, and `r2c train` end to end on a small synthetic pair store."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from lightning.pytorch import Callback

from r2c.cli import main as r2c_main
from r2c.data.datamodule import R2CDataModule
from r2c.data.pair_store import Pair, PairStore, write_manifest, write_shard
from r2c.errors import R2CError

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "recipes" / "smoke.yaml"


def synthetic_frame(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    """A smooth colour gradient with a few flat rectangles: uint8 (H, W, 3)."""
    h, w = size
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    base = rng.uniform(0.2, 0.8, 3)
    image = np.stack([base[c] + 0.3 * np.sin(3 * xx + 2 * yy + c) for c in range(3)], axis=-1)
    for _ in range(3):
        y0, x0 = rng.integers(0, h - 4), rng.integers(0, w - 4)
        image[y0 : y0 + rng.integers(3, h // 2), x0 : x0 + rng.integers(3, w // 2)] = rng.uniform(0, 1, 3)
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


def degrade(rng: np.random.Generator, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Holes (black, masked) plus a colour cast: the two things R2C learns to undo."""
    h, w = target.shape[:2]
    mask = rng.random((h, w)) < 0.08
    y0, x0 = rng.integers(0, h // 2), rng.integers(0, w // 2)
    mask[y0 : y0 + h // 4, x0 : x0 + w // 4] = True
    cast = np.clip(target.astype(np.float32) * rng.uniform(0.85, 1.1, 3), 0, 255).astype(np.uint8)
    cast[mask] = 0
    return cast, mask


def make_pair_store(root: Path, episodes: int = 4, frames: int = 6, size: tuple[int, int] = (48, 64),
                    val_episodes: int = 1, seed: int = 0) -> Path:
    """Write a complete pair store (one shard per episode, the last ``val_episodes`` in val) and return its root."""
    rng = np.random.default_rng(seed)
    shards = []
    for ep in range(episodes):
        split = "val" if ep >= episodes - val_episodes else "train"
        pairs = []
        for f in range(frames):
            target = synthetic_frame(rng, size)
            inp, mask = degrade(rng, target)
            meta = {"split": split, "episode_index": ep, "frame_index": f, "seed": seed, "holes": float(mask.mean())}
            pairs.append(Pair(inp, target, mask, meta))
        name = f"episode_{ep:06d}"
        write_shard(root, name, pairs)
        shards.append({"name": name, "count": frames, "episode_index": ep, "split": split})
    write_manifest(root, shards, build={"seed": seed, "size": list(size)}, source={"kind": "synthetic"})
    return root


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_pair_store(tmp_path_factory.mktemp("pairs") / "store")


def test_datamodule_crops_flips_and_whole_val_frames(store: Path) -> None:
    dm = R2CDataModule(root=str(store), crop_size=32, batch_size=3, val_batch_size=2, num_workers=0)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["input"].shape == (3, 3, 32, 32) and batch["input"].dtype == torch.uint8
    assert batch["mask"].shape == (3, 1, 32, 32) and batch["mask"].dtype == torch.bool
    # Crops are aligned: the input is black exactly where the mask says pixels are missing.
    assert torch.all(batch["input"].masked_select(batch["mask"].expand(-1, 3, -1, -1)) == 0)
    val = next(iter(dm.val_dataloader()))
    assert val["input"].shape == (2, 3, 48, 64)
    assert len(dm.train_set) == 18 and len(dm.val_set) == 6
    # A crop is the same window of input, target and mask, mirrored together.
    item_store = PairStore(store, split="train")
    torch.manual_seed(3)
    ds = dm.train_set
    ds.hflip = True
    item = ds[0]
    full = item_store[0]
    target = item["target"].permute(1, 2, 0).numpy()
    found = any(
        np.array_equal(cand[top : top + 32, left : left + 32], target)
        for cand in (full["target"], full["target"][:, ::-1])
        for top in range(48 - 31) for left in range(64 - 31)
    )
    assert found


def test_datamodule_errors(tmp_path: Path, store: Path) -> None:
    with pytest.raises(R2CError, match="no pair store"):
        R2CDataModule(root=str(tmp_path / "nothing")).check()
    only_train = make_pair_store(tmp_path / "noval", episodes=2, frames=2, val_episodes=0)
    with pytest.raises(R2CError, match="no validation pairs"):
        R2CDataModule(root=str(only_train)).check()


def train(args: list[str]) -> int:
    return r2c_main(["train", str(SMOKE), "--log=csv", "--data.num_workers=0", *args])


def test_last_checkpoint_follows_the_newest_validation_not_the_best(store: Path, tmp_path: Path) -> None:
    # A learning rate of 1e-30 leaves the weights (and so val/psnr) unchanged: the score never improves after
    # the first validation, so best.ckpt stays at step 2 while last.ckpt must move on to step 6.
    run = tmp_path / "flat"
    assert train([f"--data.root={store}", "--trainer.max_steps=6", "--trainer.val_check_interval=2",
                  "--model.net=r2c-tiny", "--data.crop_size=32", "--data.batch_size=3", "--model.lr=1e-30",
                  "--model.lr_min=1e-30", f"--trainer.default_root_dir={run}"]) == 0
    assert torch.load(run / "best.ckpt", weights_only=False)["global_step"] == 2
    assert torch.load(run / "last.ckpt", weights_only=False)["global_step"] == 6
    assert not list(run.glob(".*.tmp"))


def test_smoke_run_outputs_checkpoints_resume_and_determinism(store: Path, tmp_path: Path) -> None:
    from r2c.model import NAFNet, build_nafnet
    from r2c.train import R2CModule

    common = [f"--data.root={store}", "--trainer.max_steps=6", "--trainer.val_check_interval=3",
              "--model.net=r2c-tiny", "--data.crop_size=32", "--data.batch_size=3"]
    run = tmp_path / "run"
    assert train([*common, f"--trainer.default_root_dir={run}"]) == 0
    for name in ("last.ckpt", "best.ckpt", "val_metrics.json", "val_grid.png", "config.yaml"):
        assert (run / name).is_file(), name
    assert sorted(p.name for p in (run / "grids").iterdir()) == ["val_step0000003.png", "val_step0000006.png"]
    metrics = json.loads((run / "val_metrics.json").read_text())
    assert metrics["step"] == 6 and metrics["num_val_images"] == 6 and metrics["preset"] == "r2c-tiny"
    for key in ("psnr", "ssim", "psnr_missing", "ssim_missing", "psnr_input", "ssim_input"):
        assert isinstance(metrics[key], float), key
    assert 0 < metrics["missing_fraction"] < 1
    import cv2

    grid = cv2.imread(str(run / "val_grid.png"))
    assert grid.shape == (4 * 48, 3 * 64, 3)  # 4 frames of input | output | target
    # The checkpoint alone rebuilds the network (no VGG, no extra arguments) and its config re-instantiates.
    module = R2CModule.load_from_checkpoint(run / "best.ckpt")
    assert isinstance(module.net, NAFNet) and module.preset == "r2c-tiny"
    rebuilt = build_nafnet(module.hparams["net"])
    rebuilt.load_state_dict(module.net.state_dict(), strict=True)
    assert not any(k.startswith("criterion") for k in torch.load(run / "last.ckpt", weights_only=True)["state_dict"])

    # Resume from last.ckpt and continue to step 8 (validation every 3 steps does not divide 8: the end still
    # validates and keeps the final weights as last.ckpt).
    assert train([*common, f"--trainer.default_root_dir={run}", "--ckpt_path=last", "--trainer.max_steps=8"]) == 0
    assert json.loads((run / "val_metrics.json").read_text())["step"] == 8
    assert torch.load(run / "last.ckpt", weights_only=True)["global_step"] == 8

    # Same seed, same data: the same numbers.
    again = tmp_path / "again"
    assert train([*common, f"--trainer.default_root_dir={again}"]) == 0
    assert json.loads((again / "val_metrics.json").read_text())["psnr"] == metrics["psnr"]


def test_perceptual_training_with_a_weight_file(store: Path, tmp_path: Path) -> None:
    from torchvision.models.vgg import cfgs, make_layers

    vgg = tmp_path / "vgg16.pth"
    torch.save(make_layers(cfgs["D"])[:9].state_dict(), vgg)
    run = tmp_path / "run"
    args = [f"--data.root={store}", f"--trainer.default_root_dir={run}", "--trainer.max_steps=2",
            "--model.lambda_per=0.1", f"--model.vgg_weights_path={vgg}", "--model.vgg_layers=[conv1_2, conv2_2]",
            "--model.vgg_layer_weights=[0.5, 1.0]", "--data.crop_size=32", "--trainer.log_every_n_steps=1"]
    assert train(args) == 0
    header = next((run / "csv").glob("version_*/metrics.csv")).read_text().splitlines()[0]
    assert "train/per" in header


def test_user_errors_are_one_sentence(store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "run"
    base = [f"--data.root={store}", f"--trainer.default_root_dir={run}", "--data.crop_size=32"]

    def error(args: list[str]) -> str:
        capsys.readouterr()
        assert train(args) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("r2c: error:")]
        assert len(lines) == 1
        return lines[0]

    assert "unknown recipe key model.lambda_prc" in error([*base, "--model.lambda_prc=1"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("data:\n  rooot: x\n")
    assert "unknown recipe key data.rooot" in r2c_error_of(bad, capsys)
    assert "no pair store" in error([f"--data.root={tmp_path / 'missing'}", f"--trainer.default_root_dir={run}"])
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    assert "vgg16-397923af.pth" in error([*base, "--model.lambda_per=0.1"])
    assert not (run / "last.ckpt").exists()  # stopped before the first step
    # An absurd learning rate blows the weights up at once: the run stops and names the step.
    message = error([*base, "--model.lr=1e30", "--trainer.gradient_clip_val=null", "--trainer.max_steps=20"])
    assert "training loss became" in message and "at step" in message


def r2c_error_of(recipe: Path, capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert r2c_main(["train", str(recipe)]) == 2
    return capsys.readouterr().err


def test_wandb_is_offline_unless_logged_in(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from r2c.train.cli import make_loggers

    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    loggers = make_loggers("auto", tmp_path, "run", "r2c")
    names = [type(lg).__name__ for lg in loggers]
    assert names == ["WandbLogger", "CSVLogger"]
    assert loggers[0]._offline  # not started yet: constructing it touches nothing
    monkeypatch.setenv("WANDB_API_KEY", "x" * 40)
    assert not make_loggers("wandb", tmp_path, "run", "r2c")[0]._offline
    assert [type(lg).__name__ for lg in make_loggers("csv", tmp_path, "run", "r2c")] == ["CSVLogger"]
    assert make_loggers("none", tmp_path, "run", "r2c") is False


@pytest.mark.parametrize("recipe", ["smoke.yaml", "lite.yaml", "fast.yaml", "r2c.yaml"])
def test_bundled_recipes_parse(recipe: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from r2c.train.cli import R2CLightningCLI

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    cli = R2CLightningCLI(["--config", str(REPO / "recipes" / recipe), "--log=csv",
                           f"--trainer.default_root_dir={tmp_path}"])
    assert cli.datamodule.root == "datasets/examples-pairs"
    assert cli.trainer.max_steps > 0 and cli.model.preset is not None
    if cli.model.hparams.lambda_per > 0:  # the paper's objective says where the VGG weights go
        with pytest.raises(R2CError, match=r"vgg16-397923af\.pth"):
            cli.model.check_ready()


def test_validation_metrics_by_hand() -> None:
    from r2c.train import R2CModule

    module = R2CModule(net="r2c-tiny")
    target = torch.full((2, 3, 16, 16), 0.5)
    pred = target.clone()
    mask = torch.zeros(2, 1, 16, 16)
    mask[0, :, :4] = 1  # frame 0: a quarter of its pixels missing, each off by 0.1 in the output
    pred[0, :, :4] += 0.1
    module._update_metrics(torch.zeros_like(target), pred, target, mask)
    # Pooled over all 2*3*16*16 values: MSE = 0.01 * (1/8) -> 29.03 dB; over the missing pixels only: 20 dB.
    assert float(module.val_psnr.compute()) == pytest.approx(-10 * np.log10(0.01 / 8), abs=1e-3)
    assert -10 * np.log10(float(module.val_mse_missing.compute())) == pytest.approx(20.0, abs=1e-3)
    assert float(module.val_missing_fraction.compute()) == pytest.approx(0.125)
    assert float(module.val_psnr_input.compute()) == pytest.approx(-10 * np.log10(0.25), abs=1e-3)
    # Clean frames only (no missing pixel anywhere): the missing-pixel figure is undefined, not a number.
    clean = R2CModule(net="r2c-tiny")
    clean._update_metrics(target, target, target, torch.zeros(2, 1, 16, 16))
    assert np.isnan(float(clean.val_mse_missing.compute()))


class _LrRecorder(Callback):
    """The learning rate each optimizer step uses, by global step."""

    def __init__(self) -> None:
        self.lr: dict[int, float] = {}

    def on_train_batch_start(self, trainer: Any, pl_module: Any, batch: Any, batch_idx: int) -> None:
        self.lr[trainer.global_step] = trainer.optimizers[0].param_groups[0]["lr"]


def test_resume_to_more_steps_follows_the_longer_cosine(store: Path, tmp_path: Path) -> None:
    from r2c.train.cli import run as train_run

    def cosine_lr(step: int, total: int, lr: float, lr_min: float) -> float:
        return lr_min + (lr - lr_min) * (1 + np.cos(np.pi * step / total)) / 2

    common = [str(SMOKE), "--log=none", "--data.num_workers=0", f"--data.root={store}", "--model.net=r2c-tiny",
              "--data.crop_size=32", "--data.batch_size=3", "--trainer.val_check_interval=100",
              "--trainer.limit_val_batches=1"]
    whole, first, resumed = _LrRecorder(), _LrRecorder(), _LrRecorder()
    train_run([*common, "--trainer.max_steps=8", f"--trainer.default_root_dir={tmp_path / 'whole'}"], [whole])
    run = tmp_path / "short"
    train_run([*common, "--trainer.max_steps=6", f"--trainer.default_root_dir={run}"], [first])
    train_run([*common, "--trainer.max_steps=8", f"--trainer.default_root_dir={run}", "--ckpt_path=last"], [resumed])
    assert sorted(whole.lr) == list(range(8)) and sorted(first.lr) == list(range(6))
    assert sorted(resumed.lr) == [6, 7]  # the resume continues at step 6
    for step in range(8):
        assert whole.lr[step] == pytest.approx(cosine_lr(step, 8, 1e-3, 1e-7), rel=1e-6)
    # After the resume the lr goes on down the 8-step cosine (the saved 6-step schedule would restart it).
    for step in (6, 7):
        assert resumed.lr[step] == pytest.approx(whole.lr[step], rel=1e-6)
    assert resumed.lr[6] > resumed.lr[7] > 1e-7


def test_validation_metrics_are_fp32_under_bf16_autocast() -> None:
    from r2c.train import R2CModule

    torch.manual_seed(0)
    module = R2CModule(net="r2c-tiny")
    batch = {"input": torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8),
             "target": torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8),
             "mask": torch.zeros(2, 1, 32, 32, dtype=torch.bool)}
    scores = []
    for autocast in (True, False):  # as Lightning runs validation_step under precision="bf16-mixed", then fp32
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            module.validation_step(batch, 0)
        scores.append((float(module.val_psnr.compute()), float(module.val_ssim.compute())))
        module.val_psnr.reset()
        module.val_ssim.reset()
    assert scores[0] == scores[1]


@pytest.mark.parametrize("damage", ["truncated", "pickle", "weights-only"])
def test_resume_from_a_damaged_checkpoint_is_one_sentence(damage: str, store: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    last = run / "last.ckpt"
    buffer = io.BytesIO()
    torch.save({"state_dict": {"w": torch.zeros(64)}, "global_step": 6}, buffer)
    data = buffer.getvalue()
    # "pickle": zeroed bytes inside data.pkl, where torch's error advises weights_only=False (as in issue 10).
    last.write_bytes({"truncated": data[: len(data) // 2], "pickle": data[:80] + bytes(40) + data[120:],
                      "weights-only": data}[damage])
    capsys.readouterr()
    assert train([f"--data.root={store}", f"--trainer.default_root_dir={run}", "--data.crop_size=32",
                  "--ckpt_path=last"]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("r2c: error: cannot resume from ") and str(last) in lines[0]
    assert "weights_only" not in err and "Traceback" not in err
