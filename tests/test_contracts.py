"""The public contracts of /work/shared/design/ARCHITECTURE.md ("Contracts other tools rely on"), checked cheaply.

Other tools depend on these names, flags, signatures and behaviours; a rename or a dropped flag must fail here
even when the owning module's own tests were updated along with it.
"""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from r2c.cli import main as r2c_main

REPO_ROOT = Path(__file__).resolve().parents[1]


def help_text(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """stdout of ``r2c ARGV --help`` (argparse exits 0 through SystemExit; our dispatchers return 0)."""
    try:
        code = r2c_main([*argv, "--help"])
    except SystemExit as done:
        code = done.code
    assert code in (0, None), f"r2c {' '.join(argv)} --help exited {code}"
    return capsys.readouterr().out


def params(func: object) -> list[str]:
    return list(inspect.signature(func).parameters)


# ----------------------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize(
    ("argv", "flags"),
    [
        (["build-pairs"], ["--repo-id", "--root", "--out", "--camera", "--stride", "--max-frames", "--size",
                           "--severity", "--val-fraction", "--seed", "--workers", "--on-error"]),
        (["export", "onnx"], ["checkpoint", "--out", "--opset", "--fp16"]),
        (["bench", "etca"], ["--latency-ms", "--episodes", "--json"]),
    ],
)
def test_command_help_lists_the_documented_flags(argv: list[str], flags: list[str], capsys) -> None:
    out = help_text(argv, capsys)
    for flag in flags:
        assert flag in out, f"r2c {' '.join(argv)} --help does not list {flag}"
    if argv == ["build-pairs"]:
        assert "fail,skip" in out  # --on-error fail|skip


def test_top_level_help_lists_the_commands(capsys) -> None:
    out = help_text([], capsys)
    for name in ("build-pairs", "train", "export", "eval", "libero", "bench", "demo"):
        assert f"  {name} " in out
    bench = help_text(["bench"], capsys)
    for name in ("pairs", "models", "train", "reproject", "restore", "pipeline", "etca"):
        assert f"  {name} " in bench


def test_train_recipes_and_their_keys(capsys) -> None:
    for recipe in ("smoke", "lite", "r2c"):
        assert (REPO_ROOT / "recipes" / f"{recipe}.yaml").is_file()
    out = help_text(["train", str(REPO_ROOT / "recipes" / "smoke.yaml")], capsys)
    for key in ("--trainer.default_root_dir", "--trainer.max_steps", "--data.root", "--ckpt_path"):
        assert key in out, f"r2c train RECIPE --help does not list {key}"


def test_bad_input_is_one_sentence_and_non_zero(tmp_path: Path, capsys) -> None:
    code = r2c_main(["export", "onnx", str(tmp_path / "missing.ckpt"), "--out", str(tmp_path / "m.onnx")])
    err = capsys.readouterr().err.strip()
    assert code != 0 and err.startswith("r2c: error: ") and "\n" not in err


def test_bench_etca_json_schema(tmp_path: Path, capsys) -> None:
    out = tmp_path / "etca.json"
    assert r2c_main(["bench", "etca", "--episodes", "1", "--latency-ms", "244", "--json", str(out)]) == 0
    capsys.readouterr()
    methods = json.loads(out.read_text())["methods"]
    assert {"sync", "etca"} <= set(methods)
    for name, figures in methods.items():
        for key in ("completion_s", "idle_s", "max_jump", "backtracks", "rejections"):
            assert isinstance(figures[key], (int, float)), f"{name}.{key} missing or not a number"


# -------------------------------------------------------------------------------------------------------- Python
def test_public_names_import_from_the_documented_places() -> None:
    import r2c.losses
    import r2c.runtime
    from r2c.data import PairStore
    from r2c.model import NAFNet
    from r2c.train import R2CModule

    assert inspect.isclass(NAFNet) and inspect.isclass(R2CModule) and inspect.isclass(PairStore)
    for name in ("CharbonnierLoss", "ColorStatLoss", "VGGPerceptualLoss", "R2CLoss"):
        assert issubclass(getattr(r2c.losses, name), torch.nn.Module)
    for name in ("reproject", "Reprojection", "Restorer", "ETCA", "ETCAConfig", "Alignment"):
        assert getattr(r2c.runtime, name) is not None
    assert inspect.isfunction(r2c.runtime.reproject)  # the function, not its module


def test_documented_signatures() -> None:
    from r2c.data import PairStore
    from r2c.losses import CharbonnierLoss, ColorStatLoss, VGGPerceptualLoss
    from r2c.model import NAFNet
    from r2c.runtime import ETCA, Restorer, reproject

    assert {"width", "enc_blocks", "middle_blocks", "dec_blocks"} <= set(params(NAFNet))
    assert params(CharbonnierLoss)[0] == "eps"
    assert params(ColorStatLoss)[0] == "rho"
    assert VGGPerceptualLoss.__init__ is not torch.nn.Module.__init__
    assert params(PairStore)[:2] == ["path", "split"]
    assert params(reproject)[:6] == ["rgb", "depth", "K_src", "K_dst", "T_dst_src", "dst_size"]
    assert params(Restorer)[0] == "onnx_path" and params(Restorer.restore)[1:] == ["image", "valid", "reference"]
    assert params(ETCA)[0] == "config" and params(ETCA.align)[1:] == ["executed", "chunk", "k_time"]


def test_nafnet_keeps_the_official_state_dict_names() -> None:
    from r2c.model import NAFNet

    net = NAFNet(width=8, enc_blocks=(1, 1), middle_blocks=1, dec_blocks=(1, 1))
    prefixes = {key.split(".")[0] for key in net.state_dict()}
    assert prefixes == {"intro", "encoders", "downs", "middle_blks", "ups", "decoders", "ending"}
    assert "encoders.0.0.beta" in net.state_dict() and "encoders.0.0.norm1.weight" in net.state_dict()
    x = torch.rand(1, 3, 20, 28)
    assert net(x).shape == x.shape  # any H and W (padded inside, cropped back)


@pytest.mark.parametrize("name", ["CharbonnierLoss", "ColorStatLoss", "R2CLoss"])
def test_losses_are_scalar_modules_on_nchw(name: str) -> None:
    import r2c.losses

    loss = getattr(r2c.losses, name)()
    gen = torch.Generator().manual_seed(0)
    pred, target = torch.rand(2, 3, 16, 16, generator=gen), torch.rand(2, 3, 16, 16, generator=gen)
    value = loss(pred, target)
    assert value.ndim == 0 and float(value) > 0
    assert float(loss(target, target)) < float(value)


def test_reprojection_fields_and_nearest_surface_wins() -> None:
    from r2c.runtime import Reprojection, reproject

    h, w, f = 8, 24, 100.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[...] = (0, 0, 255)  # background: blue, 2 m
    depth = np.full((h, w), 2.0, np.float32)
    rgb[:, 10:14] = (255, 0, 0)  # foreground: red, 1 m
    depth[:, 10:14] = 1.0
    T = np.eye(4)
    T[0, 3] = 4.0 / f  # shift: 4 px at 1 m, 2 px at 2 m -> red lands on [14, 18), over blue from [12, 16)
    out = reproject(rgb, depth, K, K, T, (h, w))
    assert isinstance(out, Reprojection)
    assert out.image.dtype == np.uint8 and out.image.shape == (h, w, 3)
    assert out.valid.dtype == bool and out.valid.shape == (h, w)
    assert out.depth.dtype == np.float32 and out.depth.shape == (h, w)
    assert (out.image[:, 15] == (255, 0, 0)).all() and np.allclose(out.depth[:, 15], 1.0, atol=1e-4)
    assert not out.valid[:, 0].any()  # nothing lands on the left border: a hole, black, depth 0
    assert (out.image[~out.valid] == 0).all() and (out.depth[~out.valid] == 0).all()


def test_etca_alignment_contract() -> None:
    from r2c.runtime import ETCA, Alignment, ETCAConfig

    t = np.arange(50, dtype=np.float64)[:, None]
    arm = 0.02 * t * np.linspace(0.5, 1.0, 7) + 0.05 * np.sin(t / 10.0)
    chunk = np.concatenate([arm, np.ones((50, 1))], axis=1)  # J' = 8 > J = 7 (a gripper column)
    result = ETCA(ETCAConfig()).align(arm[:11], chunk, k_time=10)
    assert isinstance(result, Alignment) and result.accepted is True and isinstance(result.reason, str)
    assert result.index == 10
    rejected = ETCA().align(arm[:11][::-1] + 1.0, chunk, k_time=10)  # unrelated motion
    assert rejected.accepted is False and rejected.index is None and rejected.reason


# ------------------------------------------------------------------------------------ data, checkpoint, runtime
@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real pair store: build-pairs on the bundled example dataset, 1 frame per episode."""
    out = tmp_path_factory.mktemp("contracts") / "store"
    assert r2c_main(["build-pairs", "--out", str(out), "--max-frames", "1", "--seed", "3"]) == 0
    return out


def test_pair_store_items(store: Path) -> None:
    from r2c.data import PairStore

    pairs = PairStore(store)
    assert len(pairs) >= 1
    item = pairs[0]
    h, w = item["target"].shape[:2]
    assert item["input"].dtype == np.uint8 and item["input"].shape == (h, w, 3)
    assert item["target"].dtype == np.uint8 and item["target"].shape == (h, w, 3)
    assert item["mask"].dtype == bool and item["mask"].shape == (h, w)
    assert (item["input"][item["mask"]] == 0).all()  # True = missing in the input
    for key in ("split", "episode_index", "frame_index", "seed", "severity", "degradation"):
        assert key in item["meta"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Lightning checkpoint of r2c-tiny after one step on a random batch."""
    from r2c.train import R2CModule

    root = tmp_path_factory.mktemp("contracts-run")
    L.seed_everything(0)
    module = R2CModule(net="r2c-tiny", lambda_per=0.0)
    gen = torch.Generator().manual_seed(0)
    batch = {
        "input": torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8, generator=gen),
        "target": torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8, generator=gen),
        "mask": torch.zeros(2, 1, 32, 32, dtype=torch.bool),
    }
    trainer = L.Trainer(max_steps=1, limit_val_batches=0, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=root,
                        accelerator="cpu", devices=1)
    trainer.fit(module, train_dataloaders=torch.utils.data.DataLoader([batch], batch_size=None))
    path = root / "last.ckpt"
    trainer.save_checkpoint(path)
    return path


def test_checkpoint_net_is_a_nafnet(checkpoint: Path) -> None:
    from r2c.model import NAFNet
    from r2c.train import R2CModule

    module = R2CModule.load_from_checkpoint(checkpoint)
    assert isinstance(module.net, NAFNet)


def test_exported_model_restores_any_size(checkpoint: Path, tmp_path: Path) -> None:
    from r2c.runtime import Restorer

    onnx_path = tmp_path / "tiny.onnx"
    assert r2c_main(["export", "onnx", str(checkpoint), "--out", str(onnx_path), "--opset", "17"]) == 0
    restorer = Restorer(onnx_path)
    image = np.random.default_rng(0).integers(0, 256, (21, 35, 3), dtype=np.uint8)
    out = restorer.restore(image)
    assert out.dtype == np.uint8 and out.shape == image.shape
