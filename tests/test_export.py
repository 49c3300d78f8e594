"""`r2c export onnx`: a real Lightning checkpoint in, a verified ONNX model out, which the Restorer runs."""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from r2c.cli import main as r2c_main
from r2c.export.onnx_export import export_onnx
from r2c.runtime import Restorer
from r2c.train.module import R2CModule


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Lightning checkpoint of r2c-tiny after one training step, with non-trivial weights.

    A fresh NAFNet is the identity (beta = gamma = 0), which would make any export look right, so every
    parameter is drawn at random first.
    """
    root = tmp_path_factory.mktemp("run")
    L.seed_everything(0)
    module = R2CModule(net="r2c-tiny", lambda_per=0.0)
    with torch.no_grad():
        for p in module.net.parameters():
            p.normal_(0.0, 0.2)
    gen = torch.Generator().manual_seed(0)
    batch = {
        "input": torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8, generator=gen),
        "target": torch.randint(0, 256, (2, 3, 32, 32), dtype=torch.uint8, generator=gen),
        "mask": torch.zeros(2, 1, 32, 32, dtype=torch.bool),
    }
    trainer = L.Trainer(
        max_steps=1,
        limit_val_batches=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=root,
        accelerator="cpu",
        devices=1,
    )
    trainer.fit(module, train_dataloaders=torch.utils.data.DataLoader([batch], batch_size=None))
    path = root / "last.ckpt"
    trainer.save_checkpoint(path)
    (root / "config.yaml").write_text("name: export-test\nmodel:\n  net: r2c-tiny\n")
    (root / "val_metrics.json").write_text(json.dumps({"step": 7, "psnr": 30.0}))
    return path


@pytest.fixture(scope="module")
def exported(checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "tiny.onnx"
    assert r2c_main(["export", "onnx", str(checkpoint), "--out", str(out)]) == 0
    return out


def test_export_writes_a_checked_model_with_metadata(exported: Path) -> None:
    import onnx

    model = onnx.load(str(exported))
    onnx.checker.check_model(model)
    props = {p.key: p.value for p in model.metadata_props}
    meta = json.loads(props["r2c"])
    assert meta["preset"] == "r2c-tiny" and meta["config"]["width"] == 8
    assert meta["input_range"] == [0.0, 1.0] and meta["layout"] == "NCHW" and meta["channels"] == "RGB"
    assert meta["padding_multiple"] == 4 and meta["pads_internally"] is True
    assert meta["recipe"]["name"] == "export-test"
    assert meta["training"]["global_step"] == 1
    # The run's latest validation was another step than these weights: it is not reported as theirs.
    assert meta["training"]["val_metrics"] is None
    assert meta["training"]["run_last_val_metrics"] == {"step": 7, "psnr": 30.0}
    assert meta["training"]["hparams"]["net"]["preset"] == "r2c-tiny"
    assert all(err <= 1e-3 for err in meta["checks"]["fp32_max_abs_error"].values())
    assert set(meta["checks"]["fp32_max_abs_error"]) == {"1x3x250x318", "2x3x224x224"}
    # Batch, height and width are dynamic in the graph.
    dims = [d.dim_param or d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
    assert dims == ["batch", 3, "height", "width"]
    assert not list(exported.parent.glob(".*.tmp"))  # the atomic write left nothing behind


def test_restorer_matches_pytorch(exported: Path, checkpoint: Path) -> None:
    net = R2CModule.load_from_checkpoint(checkpoint, map_location="cpu").net.eval()
    restorer = Restorer(exported, threads=1)
    assert restorer.info.preset == "r2c-tiny" and restorer.info.padding_multiple == 4
    rng = np.random.default_rng(0)
    for h, w in ((37, 51), (64, 64), (1, 1)):
        image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        with torch.no_grad():
            ref = net(torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0)[0]
        expected = (ref.clamp(0, 1) * 255).permute(1, 2, 0).numpy()
        got = restorer.restore(image)
        assert got.dtype == np.uint8 and got.shape == (h, w, 3)
        # Rounding to uint8 can differ by one grey level where the float output sits on a .5 boundary.
        assert np.abs(got.astype(float) - expected).max() <= 0.51 + 1e-3 * 255
    batch = rng.integers(0, 256, (3, 20, 28, 3), dtype=np.uint8)
    out = restorer.restore_batch(batch)
    assert out.shape == batch.shape
    for i in range(3):
        np.testing.assert_array_equal(out[i], restorer.restore(batch[i]))
    mixed = restorer.restore_batch([batch[0], batch[1, :10], batch[2]])
    assert [m.shape for m in mixed] == [(20, 28, 3), (10, 28, 3), (20, 28, 3)]
    np.testing.assert_array_equal(mixed[1], restorer.restore(batch[1, :10]))


@pytest.mark.slow
def test_fp16_export_is_validated(checkpoint: Path, tmp_path: Path) -> None:
    report = export_onnx(checkpoint, tmp_path / "half.onnx", fp16=True)
    assert report.precision == "fp16"
    assert 0 < max(report.fp16_errors.values()) <= 5e-2
    restorer = Restorer(tmp_path / "half.onnx", threads=1)
    assert restorer.info.precision == "fp16"
    assert restorer.restore(np.full((12, 16, 3), 128, np.uint8)).shape == (12, 16, 3)


def test_bad_arguments_exit_2(checkpoint: Path, tmp_path: Path, capsys) -> None:
    assert r2c_main(["export", "onnx", str(tmp_path / "missing.ckpt"), "--out", str(tmp_path / "a.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert r2c_main(["export", "onnx", str(checkpoint), "--out", str(tmp_path / "a.onnx"), "--opset", "13"]) == 2
    assert "opset" in capsys.readouterr().err
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    assert r2c_main(["export", "onnx", str(tmp_path / "junk.ckpt"), "--out", str(tmp_path / "a.onnx")]) == 2
    assert "cannot read checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "a.onnx").exists()


def test_restorer_rejects_bad_input(exported: Path, tmp_path: Path) -> None:
    from r2c.errors import R2CError

    restorer = Restorer(exported, threads=1)
    with pytest.raises(R2CError, match="uint8 RGB"):
        restorer.restore(np.zeros((8, 8, 3), np.float32))
    with pytest.raises(R2CError, match="uint8 RGB"):
        restorer.restore(np.zeros((8, 8), np.uint8))
    with pytest.raises(R2CError, match="does not exist"):
        Restorer(tmp_path / "none.onnx")
    (tmp_path / "bad.onnx").write_bytes(b"garbage")
    with pytest.raises(R2CError, match="cannot load"):
        Restorer(tmp_path / "bad.onnx")


# ----- --static-size: a fixed-size graph for runtimes that refuse dynamic shapes (OpenCV DNN) -----
def _opencv_and_ort(path: Path, feeds: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(OpenCV DNN output, ONNX Runtime output) of one static model on the same inputs."""
    import cv2
    import onnxruntime as ort

    net = cv2.dnn.readNetFromONNX(str(path))  # refuses a dynamic export ("dynamic 'zero' shapes")
    for name, value in feeds.items():
        net.setInput(value, name)
    got = net.forward()
    (want,) = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feeds)
    return got, want


def _assert_static_graph(path: Path, shapes: dict[str, list[int]]) -> dict:
    import onnx

    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    assert not {n.op_type for n in model.graph.node} & {"Shape", "Size"}  # no shape computed at run time
    dims = {i.name: [d.dim_value if d.HasField("dim_value") else d.dim_param for d in i.type.tensor_type.shape.dim]
            for i in model.graph.input}
    assert dims == shapes
    return json.loads({p.key: p.value for p in model.metadata_props}["r2c"])


def test_static_size_export_runs_in_opencv_dnn(checkpoint: Path, exported: Path, tmp_path: Path, capsys) -> None:
    from r2c.errors import R2CError

    out = tmp_path / "static.onnx"
    # 42x58 is not a multiple of the padding multiple (4): the pad and the crop are resolved at export time.
    assert r2c_main(["export", "onnx", str(checkpoint), "--out", str(out), "--static-size", "42", "58"]) == 0
    assert "static size 42x58" in capsys.readouterr().out
    meta = _assert_static_graph(out, {"input": [1, 3, 42, 58]})
    assert meta["static_size"] == [42, 58] and meta["dynamic_axes"] == []
    assert set(meta["checks"]["fp32_max_abs_error"]) == {"1x3x42x58"}
    assert meta["checks"]["fp32_max_abs_error"]["1x3x42x58"] <= 1e-3

    x = np.random.default_rng(0).random((1, 3, 42, 58), dtype=np.float32)
    got, want = _opencv_and_ort(out, {"input": x})
    assert got.shape == want.shape == (1, 3, 42, 58)
    assert np.abs(got - want).max() <= 1e-3

    # The Restorer runs it at its size only (batches split into single runs) and agrees with the dynamic export.
    static, dynamic = Restorer(out, threads=1), Restorer(exported, threads=1)
    assert static.info.static_size == (42, 58) and dynamic.info.static_size is None
    images = np.random.default_rng(1).integers(0, 256, (2, 42, 58, 3), dtype=np.uint8)
    np.testing.assert_allclose(static.restore_batch(images), dynamic.restore_batch(images), atol=1)
    with pytest.raises(R2CError, match=r"exported for 42x58 images only \(--static-size\), got 42x57"):
        static.restore(images[0, :, :57])

    assert r2c_main(["export", "onnx", str(checkpoint), "--out", str(out), "--static-size", "0", "58"]) == 2
    assert "--static-size takes a positive height and width" in capsys.readouterr().err


@pytest.mark.slow
def test_static_size_reference_model_runs_in_opencv_dnn(tmp_path: Path) -> None:
    """A reference-guided model (three graph inputs, in-graph push-pull fill) exports static and runs in OpenCV."""
    from r2c.export.onnx_export import export_network
    from r2c.model import build_nafnet

    torch.manual_seed(0)
    net = build_nafnet("r2c-fast-ref").eval()
    with torch.no_grad():  # non-trivial weights, small enough that the output stays near the image range
        for p in net.parameters():
            p.normal_(0.0, 0.05)
    out = tmp_path / "ref-static.onnx"
    report = export_network(net, out, static_size=(50, 70))
    assert set(report.errors) == {"1x3x50x70", "1x3x50x70-no-reference"}
    meta = _assert_static_graph(out, {"input": [1, 3, 50, 70], "valid": [1, 1, 50, 70], "reference": [1, 3, 50, 70]})
    assert meta["inputs"] == ["image", "valid", "reference"] and meta["static_size"] == [50, 70]
    rng = np.random.default_rng(0)
    feeds = {
        "input": rng.random((1, 3, 50, 70), dtype=np.float32),
        "valid": (rng.random((1, 1, 50, 70)) > 0.3).astype(np.float32),
        "reference": rng.random((1, 3, 50, 70), dtype=np.float32),
    }
    got, want = _opencv_and_ort(out, feeds)
    assert np.abs(want - feeds["input"]).mean() > 0.05 and np.abs(want).max() < 10  # a real, image-scale output
    assert np.abs(got - want).max() <= 1e-3
