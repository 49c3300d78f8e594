"""The robot computer's install: `pip install .` (no extras) gives numpy, OpenCV, ONNX Runtime and r2c, no torch.

The slow tests build that install once into ``.venv-runtime/`` (git-ignored) from the same Python 3.12 as the test
run, from a copy of the package sources (so the source tree is neither imported nor written to), with the pins of
``constraints.txt``, and reuse it while ``pyproject.toml`` and ``constraints.txt`` are unchanged (changed sources
only reinstall r2c itself). This is the one test that needs the package index: without it the tests are skipped
with the reason, unless ``R2C_RUNTIME_INSTALL=require`` (CI sets it) makes that a failure. The install's time is
written to ``.venv-runtime/.install-seconds``.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = REPO / ".venv-runtime"
MODEL = REPO / "export" / "r2c-fast-libero.onnx"
SHIFTS = REPO / "datasets" / "examples" / "shifts-mini"
TOOLKIT = ("torch", "torchvision", "lightning", "lerobot", "torchmetrics", "onnx", "wandb", "tqdm", "yaml",
           "matplotlib", "av")
NETWORK_ERRORS = ("NewConnectionError", "Failed to establish a new connection", "Temporary failure in name resolution",
                  "Name or service not known", "Network is unreachable", "ConnectTimeout", "ProxyError",
                  "Max retries exceeded")

# The tests without the install: a command that needs the toolkit names the extra to install.
BLOCK_TORCH = textwrap.dedent(
    """
    import importlib.abc, sys

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "lightning", "lerobot"):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Block())
    from r2c.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


def _r2c_without_torch(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", BLOCK_TORCH, *args], capture_output=True, text=True, timeout=120,
                          cwd=REPO)


def test_a_toolkit_command_names_the_extra_when_torch_is_missing() -> None:
    proc = _r2c_without_torch("train", "recipes/smoke.yaml")
    assert proc.returncode == 2
    assert re.fullmatch(
        r"r2c: error: r2c train needs the toolkit \(no module '(torch|lightning)' here\): pip install 'r2c\[toolkit\]'",
        proc.stderr.strip(),
    ), proc.stderr
    proc = _r2c_without_torch("bench", "models")
    assert proc.returncode == 2 and "r2c bench models needs the toolkit" in proc.stderr
    for args in (["--version"], ["--help"], ["bench", "--help"]):  # the runtime alone answers these
        assert _r2c_without_torch(*args).returncode == 0, args


# ----- the runtime-only install -----
def _env() -> dict[str, str]:
    """The test's environment without what would point the child at the source tree or the dev venv."""
    drop = {"PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP"}
    return {k: v for k, v in os.environ.items() if k not in drop} | {"PIP_DISABLE_PIP_VERSION_CHECK": "1"}


def _digest(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for path in paths:
        h.update(str(path.relative_to(REPO)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def _sources() -> list[Path]:
    return sorted(p for p in (REPO / "r2c").rglob("*") if p.is_file() and "__pycache__" not in p.parts)


def _pip(python: Path, *args: str) -> None:
    """pip in the runtime venv; an unreachable index skips (or fails under R2C_RUNTIME_INSTALL=require)."""
    proc = subprocess.run([str(python), "-m", "pip", *args], capture_output=True, text=True, timeout=1800, env=_env())
    if proc.returncode == 0:
        return
    tail = (proc.stdout + proc.stderr)[-3000:]
    if any(e in tail for e in NETWORK_ERRORS) and os.environ.get("R2C_RUNTIME_INSTALL") != "require":
        pytest.skip("pip cannot reach the package index, so the runtime-only install cannot be built: " + tail[-300:])
    pytest.fail(f"pip {' '.join(args[:2])} failed in {VENV}:\n{tail}")


def _install_r2c(python: Path, *flags: str) -> None:
    """``pip install .`` from a copy of what the wheel is built from (setuptools' build/ folder stays out of
    the tree, and a stale one cannot leak deleted modules into the wheel)."""
    with tempfile.TemporaryDirectory(prefix="r2c-runtime-src-") as tmp:
        src = Path(tmp)
        for name in ("pyproject.toml", "README.md"):
            shutil.copy2(REPO / name, src / name)
        shutil.copytree(REPO / "r2c", src / "r2c", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        _pip(python, "install", "--quiet", "-c", str(REPO / "constraints.txt"), *flags, str(src))


@pytest.fixture(scope="module")
def runtime_python() -> Path:
    """The runtime venv's python, built (or refreshed) as the module docstring says."""
    python = VENV / "bin" / "python"
    deps_stamp = _digest([REPO / "pyproject.toml", REPO / "constraints.txt"])
    src_stamp = _digest(_sources())
    if not python.is_file() or (VENV / ".deps-stamp").read_text().strip() != deps_stamp:
        shutil.rmtree(VENV, ignore_errors=True)
        start = time.perf_counter()
        base = getattr(sys, "_base_executable", sys.executable)  # the python3.12 the dev venv was made from
        subprocess.run([base, "-m", "venv", str(VENV)], check=True, timeout=300, env=_env())
        _install_r2c(python)
        (VENV / ".install-seconds").write_text(f"{time.perf_counter() - start:.1f}\n")
        (VENV / ".deps-stamp").write_text(deps_stamp + "\n")
    else:
        stamp = VENV / ".src-stamp"
        if not stamp.is_file() or stamp.read_text().strip() != src_stamp:
            _install_r2c(python, "--no-deps", "--force-reinstall")
    (VENV / ".src-stamp").write_text(src_stamp + "\n")
    return python


def _run(python: Path, code: str, *args: str, cwd: Path) -> dict:
    """Run ``code`` isolated (-I: no source tree, no user site) in ``cwd``; its last stdout line is JSON."""
    proc = subprocess.run([str(python), "-I", "-c", textwrap.dedent(code), *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_runtime_install_has_no_toolkit(runtime_python: Path, tmp_path: Path) -> None:
    report = _run(
        runtime_python,
        """
        import importlib.metadata as md, importlib.util, json, sys
        import r2c
        print(json.dumps({
            "r2c": r2c.__file__,
            "found": [m for m in json.loads(sys.argv[1]) if importlib.util.find_spec(m) is not None],
            "dists": sorted(d.metadata["Name"].lower() for d in md.distributions()),
        }))
        """,
        json.dumps(TOOLKIT),
        cwd=tmp_path,
    )
    assert "site-packages" in report["r2c"]  # the installed package, not the source tree
    assert report["found"] == []  # import torch (and the rest of the toolkit) fails here
    assert {"r2c", "numpy", "opencv-python-headless", "onnxruntime"} <= set(report["dists"])
    assert not {"torch", "lerobot", "lightning", "opencv-python", "wandb"} & set(report["dists"])


@pytest.mark.slow
def test_shipped_model_robot_step_in_the_runtime_install(runtime_python: Path, tmp_path: Path) -> None:
    """The shipped model's robot step on the first shifted view of the example set, as a robot would run it."""
    code = """
        import json, sys, time
        import numpy as np
        from r2c.evaluation.shiftset import ShiftSet
        from r2c.runtime import Calibration, RestorePipeline

        views = ShiftSet(sys.argv[1], family="shift")
        item = next(views[i] for i in range(len(views)) if views[i].displacement > 0)
        cal = Calibration(item.K_src, item.K_dst, item.T_dst_src, views.size)
        pipe = RestorePipeline(sys.argv[2], cal, threads=1)
        result = pipe.step(item.shifted_rgb, item.depth)  # the first step also warms ONNX Runtime up
        latencies = [pipe.step(item.shifted_rgb, item.depth).latency_ms for _ in range(5)]
        np.save(sys.argv[3], result.image)
        print(f"{item.scene}/{item.item}: step {np.median([t['total'] for t in latencies]):.1f} ms", file=sys.stderr)
        loaded = {m.split(".")[0] for m in sys.modules} & set(json.loads(sys.argv[4]))
        print(json.dumps({"item": [item.scene, item.item], "latency_ms": latencies, "toolkit_loaded": sorted(loaded)}))
        """
    out = tmp_path / "restored.npy"
    report = _run(runtime_python, code, str(SHIFTS), str(MODEL), str(out), json.dumps(TOOLKIT), cwd=tmp_path)
    assert report["toolkit_loaded"] == []
    assert all(set(t) == {"reproject", "restore", "total"} for t in report["latency_ms"])
    image = np.load(out)
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime import Calibration, RestorePipeline

    views = ShiftSet(SHIFTS, family="shift")
    assert image.dtype == np.uint8 and image.shape == (*views.size, 3)
    # The installed runtime computes what the development tree computes.
    item = next(views[i] for i in range(len(views)) if [views[i].scene, views[i].item] == report["item"])
    here = RestorePipeline(MODEL, Calibration(item.K_src, item.K_dst, item.T_dst_src, views.size), threads=1)
    np.testing.assert_array_equal(image, here.step(item.shifted_rgb, item.depth).image)


@pytest.mark.slow
def test_cli_in_the_runtime_install(runtime_python: Path, tmp_path: Path) -> None:
    r2c = runtime_python.parent / "r2c"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(r2c), *args], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                              env=_env())

    assert run("--version").stdout.strip().startswith("r2c ")
    assert run("--help").returncode == 0
    proc = run("train", str(REPO / "recipes" / "smoke.yaml"))
    assert proc.returncode == 2 and "r2c train needs the toolkit" in proc.stderr
    assert "pip install 'r2c[toolkit]'" in proc.stderr
    proc = run("export", "onnx", "last.ckpt", "--out", "m.onnx")
    assert proc.returncode == 2 and "r2c export onnx needs the toolkit" in proc.stderr
    # Runtime-only commands run: the robot-step benchmark on an exported model.
    proc = run("bench", "pipeline", "--onnx", str(MODEL), "--size", "64", "--repeats", "2", "--threads", "1")
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.slow
def test_static_export_runs_in_the_runtime_installs_opencv_dnn(runtime_python: Path, tmp_path: Path) -> None:
    """A --static-size export (made here, with the toolkit) runs in the OpenCV DNN a robot install gets
    (opencv-python-headless; the dev venv's cv2 is opencv-python's) and agrees with ONNX Runtime."""
    import torch

    from r2c.export.onnx_export import export_network
    from r2c.model import build_nafnet

    torch.manual_seed(0)
    net = build_nafnet("r2c-fast").eval()
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.05)
    model = tmp_path / "static.onnx"
    export_network(net, model, static_size=(60, 84))
    code = """
        import json, sys
        import cv2, numpy as np, onnxruntime as ort
        x = np.random.default_rng(0).random((1, 3, 60, 84), dtype=np.float32)
        net = cv2.dnn.readNetFromONNX(sys.argv[1])
        net.setInput(x, "input")
        got = net.forward()
        (want,) = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"]).run(None, {"input": x})
        print(json.dumps({"cv2": cv2.__version__, "err": float(np.abs(got - want).max()), "shape": got.shape}))
        """
    report = _run(runtime_python, code, str(model), cwd=tmp_path)
    assert report["shape"] == [1, 3, 60, 84]
    assert report["err"] <= 1e-3, report
