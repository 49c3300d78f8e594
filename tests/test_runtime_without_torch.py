"""r2c.runtime imports and runs the whole robot step in a process where torch cannot be imported."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import torch

from r2c.export.onnx_export import export_network
from r2c.model import build_nafnet
from r2c.runtime import reproject

BLOCKED = ("torch", "torchvision", "lightning", "pytorch_lightning", "lerobot", "torchmetrics", "torchcodec")

CHILD = textwrap.dedent(
    """
    import importlib.abc, json, sys
    import numpy as np

    BLOCKED = set(json.loads(sys.argv[1]))

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked in this test")
            return None

    sys.meta_path.insert(0, Block())
    for name in list(sys.modules):
        if name.split(".")[0] in BLOCKED:
            del sys.modules[name]
    try:
        import torch  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("torch was importable")

    import r2c.runtime as rt
    from r2c.runtime import Calibration, RestorePipeline

    for name in rt.__all__:  # every public runtime name (ETCA included) loads without torch
        getattr(rt, name)

    data = np.load(sys.argv[2])
    cal = Calibration(data["K"], data["K"], data["T"], (48, 64))
    pipe = RestorePipeline(sys.argv[3], cal, threads=1)
    result = pipe.step(data["rgb"], data["depth"], return_intermediate=True)
    np.savez(sys.argv[4], image=result.image, rerender=result.rerender, valid=result.valid)
    print(json.dumps({
        "latency": result.latency_ms,
        "loaded": sorted({m.split(".")[0] for m in sys.modules}),
    }))
    """
)


def test_runtime_runs_without_torch(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = build_nafnet("r2c-tiny").eval()
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.2)
    model = tmp_path / "tiny.onnx"
    export_network(net, model)

    rng = np.random.default_rng(0)
    k = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    t = np.eye(4)
    t[:3, 3] = (0.03, -0.01, -0.05)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth = rng.uniform(0.8, 1.2, (48, 64)).astype(np.float32)
    inputs = tmp_path / "inputs.npz"
    np.savez(inputs, K=k, T=t, rgb=rgb, depth=depth)
    outputs = tmp_path / "outputs.npz"

    proc = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(BLOCKED), str(inputs), str(model), str(outputs)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not set(report["loaded"]) & set(BLOCKED)
    assert set(report["latency"]) == {"reproject", "restore", "total"}
    assert report["latency"]["total"] >= report["latency"]["reproject"]

    # The torch-free step equals reproject here (with RestorePipeline's defaults) followed by the PyTorch network.
    got = np.load(outputs)
    rendered = reproject(rgb, depth, k, k, t, (48, 64), visibility_check=True, interpolation="bilinear")
    np.testing.assert_array_equal(got["rerender"], rendered.image)
    np.testing.assert_array_equal(got["valid"], rendered.valid)
    with torch.no_grad():
        ref = net(torch.from_numpy(rendered.image).permute(2, 0, 1)[None].float() / 255.0)[0]
    expected = (ref.clamp(0, 1) * 255).permute(1, 2, 0).numpy()
    assert got["image"].dtype == np.uint8 and got["image"].shape == (48, 64, 3)
    assert np.abs(got["image"].astype(float) - expected).max() <= 0.51 + 0.26


def test_calibration_round_trip_and_errors(tmp_path: Path) -> None:
    import pytest

    from r2c.errors import R2CError
    from r2c.runtime import Calibration

    cal = Calibration(np.eye(3), np.eye(3), np.eye(4), (48, 64))
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(cal.to_dict()))
    again = Calibration.load(path)
    assert again.dst_size == (48, 64) and np.array_equal(again.T_dst_src, np.eye(4))
    with pytest.raises(R2CError, match="T_dst_src must be 4x4"):
        Calibration(np.eye(3), np.eye(3), np.eye(3), (48, 64))
    with pytest.raises(R2CError, match="missing K_dst"):
        Calibration.from_dict({"K_src": np.eye(3).tolist(), "T_dst_src": np.eye(4).tolist(), "dst_size": [4, 4]})
    with pytest.raises(R2CError, match="cannot read calibration"):
        Calibration.load(tmp_path / "none.json")
