"""`r2c export optimize` and the fast inference graph: same function as the source model, metadata carried over,
an int8 graph calibrated on shift-set views, bad input refused in one sentence; the Restorer's execution
provider (CUDA where ONNX Runtime has it, checked against the CPU where a GPU is present)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from test_export import checkpoint  # noqa: F401  (the module-scoped Lightning checkpoint fixture)

from r2c.cli import main
from r2c.export.fast_graph import fast_inference_net
from r2c.export.onnx_export import export_network
from r2c.model import NAFNet
from r2c.runtime import Restorer
from r2c.runtime.restorer import CPU_PROVIDER, CUDA_PROVIDER, default_providers

ROOT = Path(__file__).resolve().parents[1]
SHIFTS = ROOT / "datasets" / "examples" / "shifts-mini"
REF_CONFIG = {"width": 8, "enc_blocks": (1, 1), "middle_blocks": 1, "dec_blocks": (1, 1), "pixel_unshuffle": 2,
              "inputs": ("image", "valid", "reference")}  # fmt: skip


def _random_net(**config: object) -> NAFNet:
    """A small NAFNet with every parameter drawn at random (a fresh one is the identity and hides mistakes)."""
    torch.manual_seed(0)
    net = NAFNet(**config).eval()  # type: ignore[arg-type]
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.2)
    return net


@pytest.fixture(scope="module")
def ref_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small reference-guided model (r2c-fast-ref's layout, width 8, two levels) exported as r2c does."""
    out = tmp_path_factory.mktemp("opt") / "ref.onnx"
    export_network(_random_net(**REF_CONFIG), out)
    return out


@pytest.fixture(scope="module")
def optimized(ref_model: Path) -> Path:
    out = ref_model.with_name("ref.opt.onnx")
    assert main(["export", "optimize", str(ref_model), "--out", str(out)]) == 0
    return out


def _views(h: int = 40, w: int = 52, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    valid = rng.random((h, w)) > 0.3
    reference = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return image, valid, reference


@pytest.mark.parametrize(
    "config",
    [
        {"width": 8, "enc_blocks": (1, 1), "middle_blocks": 1, "dec_blocks": (1, 1)},  # no pixel-unshuffle
        {
            "width": 8,
            "enc_blocks": (1,),
            "middle_blocks": 1,
            "dec_blocks": (1,),
            "pixel_unshuffle": 2,
            "inputs": ("image", "valid"),
        },
        REF_CONFIG,
        {**REF_CONFIG, "pixel_unshuffle": 3},
        {**REF_CONFIG, "pixel_unshuffle": 4, "width": 12},  # r2c-fast4-ref's factor
        {**REF_CONFIG, "pixel_unshuffle": 4, "width": 12, "intro_kernel": 1},  # r2c-fast4s-ref's 1x1 intro
        {**REF_CONFIG, "intro_kernel": 5},
    ],
)
def test_fast_graph_computes_the_same_function(config: dict) -> None:
    net = _random_net(**config)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    fast = fast_inference_net(net)
    gen = torch.Generator().manual_seed(0)
    xs = [torch.rand(2, 3, 37, 45, generator=gen), (torch.rand(2, 1, 37, 45, generator=gen) > 0.3).float(),
          torch.rand(2, 3, 37, 45, generator=gen)][: len(net.config.inputs)]  # fmt: skip
    if len(xs) == 3:
        xs[2][1] = 0.0  # the "no reference" path too
    with torch.no_grad():
        want, got = net(*xs), fast(*xs)
    assert got.shape == want.shape
    scale = float(want.abs().max())
    assert float((got - want).abs().max()) <= 1e-5 * max(scale, 1.0)
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())  # the source is left unchanged


def test_optimized_model_restores_like_its_source(ref_model: Path, optimized: Path) -> None:
    source, fast = Restorer(ref_model, threads=1), Restorer(optimized, threads=1)
    assert fast.inputs == source.inputs == ("image", "valid", "reference")
    image, valid, reference = _views()
    for ref in (reference, None):
        a = source.restore(image, valid=valid, reference=ref).astype(int)
        b = fast.restore(image, valid=valid, reference=ref).astype(int)
        assert np.abs(a - b).max() <= 1  # float rounding may move a value across a half grey level
    # The float outputs agree within the export tolerance.
    feeds = source.feeds(image, valid=valid, reference=reference)
    (ya,), (yb,) = source.session.run(None, feeds), fast.session.run(None, feeds)
    assert np.abs(ya - yb).max() <= 1e-3


def test_optimized_model_carries_the_metadata_and_says_what_was_done(ref_model: Path, optimized: Path) -> None:
    def meta(path: Path) -> dict:
        return json.loads({p.key: p.value for p in onnx.load(str(path)).metadata_props}["r2c"])

    src, opt = meta(ref_model), meta(optimized)
    info = opt.pop("optimization")
    assert opt == src  # everything else as the source says (inputs, range, padding, provenance, checks)
    assert info["source"]["file"] == ref_model.name and info["ort_level"] == "extended"
    assert set(info["rewrites"]) >= {"fold-affine", "split-gates"}
    assert all(err <= 1e-3 for err in info["max_abs_error_vs_source"].values())
    # The rewrite removed the gates' slices and the residual scales' multiplications.
    plain = optimized.with_name("ref.plain.onnx")
    assert main(["export", "optimize", str(ref_model), "--out", str(plain), "--ort-level", "none"]) == 0
    ops = [n.op_type for n in onnx.load(str(plain)).graph.node]
    source_ops = [n.op_type for n in onnx.load(str(ref_model)).graph.node]
    assert ops.count("Slice") < source_ops.count("Slice") and ops.count("Mul") < source_ops.count("Mul")


def test_int8_model_is_calibrated_on_shift_views(ref_model: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "ref.int8.onnx"
    flags = ["--quantize", "int8", "--calibration", str(SHIFTS), "--calibration-views", "4"]
    assert main(["export", "optimize", str(ref_model), "--out", str(out), *flags]) == 0
    assert "int8 vs float on 4 calibration views" in capsys.readouterr().out
    restorer = Restorer(out, threads=1)
    assert restorer.info.precision == "int8"
    info = restorer.metadata["optimization"]
    assert info["quantize"] == "int8" and info["calibration"]["views"] == 4
    assert info["calibration"]["shiftset"] == SHIFTS.name and np.isfinite(info["int8_vs_float"]["max_abs"])
    model = onnx.load(str(out))
    assert any(n.op_type in ("QuantizeLinear", "QLinearConv", "DequantizeLinear") for n in model.graph.node)
    image, valid, reference = _views(32, 32)
    restored = restorer.restore(image, valid=valid, reference=reference)
    assert restored.shape == image.shape and restored.dtype == np.uint8


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--quantize", "int8"], "needs --calibration"),
        (["--calibration", str(SHIFTS)], "only used with --quantize"),
        (["--quantize", "int8", "--calibration", str(ROOT / "export")], "not a shift set"),
        (["--calibration-views", "0", "--quantize", "int8", "--calibration", str(SHIFTS)], "positive integer"),
    ],
)
def test_bad_flags_are_one_sentence(ref_model: Path, tmp_path: Path, capsys, flags: list, words: str) -> None:
    out = tmp_path / "x.onnx"
    assert main(["export", "optimize", str(ref_model), "--out", str(out), *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1 and words in err
    assert not out.exists()


def test_bad_models_are_one_sentence(ref_model: Path, optimized: Path, tmp_path: Path, capsys) -> None:
    foreign = tmp_path / "foreign.onnx"
    foreign.write_bytes(b"not a model")
    no_meta = tmp_path / "nometa.onnx"
    model = onnx.load(str(ref_model))
    del model.metadata_props[:]
    onnx.save(model, str(no_meta))
    cases = [
        (tmp_path / "missing.onnx", tmp_path / "a.onnx", "existing .onnx file"),
        (ref_model, tmp_path / "a.txt", "must name a .onnx file"),
        (ref_model, ref_model, "is the source model"),
        (foreign, tmp_path / "a.onnx", "cannot read"),
        (no_meta, tmp_path / "a.onnx", "no 'r2c' metadata"),
        (optimized, tmp_path / "a.onnx", "already an optimised graph"),
    ]
    for source, out, words in cases:
        assert main(["export", "optimize", str(source), "--out", str(out)]) == 2, words
        err = capsys.readouterr().err.strip()
        assert "Traceback" not in err and len(err.splitlines()) == 1 and words in err, err


def test_restorer_without_spinning_restores_the_same(ref_model: Path) -> None:
    image, valid, reference = _views()
    spinning, sleeping = Restorer(ref_model, threads=2, spinning=True), Restorer(ref_model, threads=2)
    assert spinning.spinning and not sleeping.spinning
    a = spinning.restore(image, valid=valid, reference=reference)
    assert np.array_equal(a, sleeping.restore(image, valid=valid, reference=reference))


def test_restorer_reports_its_provider_and_prefers_cuda(ref_model: Path, monkeypatch) -> None:
    restorer = Restorer(ref_model, threads=1)
    assert restorer.provider in restorer.session.get_providers()
    monkeypatch.setattr(ort, "get_available_providers", lambda: [CUDA_PROVIDER, CPU_PROVIDER])
    assert default_providers() == [CUDA_PROVIDER, CPU_PROVIDER]
    # A CUDA provider that cannot start (no GPU or driver) leaves the default Restorer on the CPU.
    real_session = ort.InferenceSession

    def session(path: str, sess_options: object = None, providers: list | None = None) -> object:
        if CUDA_PROVIDER in (providers or []):
            raise RuntimeError("CUDA failure 100: no CUDA-capable device is detected")
        return real_session(path, sess_options=sess_options, providers=providers)

    monkeypatch.setattr(ort, "InferenceSession", session)
    assert Restorer(ref_model, threads=1).provider == CPU_PROVIDER
    monkeypatch.setattr(ort, "get_available_providers", lambda: [CPU_PROVIDER])
    assert default_providers() == [CPU_PROVIDER]


@pytest.mark.skipif(CUDA_PROVIDER not in ort.get_available_providers(), reason="ONNX Runtime without CUDA here")
def test_cuda_outputs_agree_with_cpu(ref_model: Path, optimized: Path) -> None:
    for path in (ref_model, optimized):
        cpu = Restorer(path, providers=[CPU_PROVIDER])
        gpu = Restorer(path, providers=[CUDA_PROVIDER, CPU_PROVIDER])
        if gpu.provider != CUDA_PROVIDER:
            pytest.skip("the CUDA provider is installed but could not start (no GPU or driver)")
        image, valid, reference = _views(224, 224)
        feeds = cpu.feeds(image, valid=valid, reference=reference)
        (a,), (b,) = cpu.session.run(None, feeds), gpu.session.run(None, feeds)
        assert np.abs(a - b).max() <= 1e-3


def test_bench_pipeline_compares_two_models_in_one_run(ref_model: Path, optimized: Path, tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    flags = ["--size", "32", "--repeats", "2", "--threads", "2", "--json", str(out)]
    assert main(["bench", "pipeline", "--onnx", str(ref_model), "--compare", str(optimized), *flags]) == 0
    result = json.loads(out.read_text())
    assert result["model"] == ref_model.name and result["compare"]["model"] == optimized.name
    assert result["provider"] == result["compare"]["provider"] == CPU_PROVIDER
    assert result["spinning"] is False and result["compare"]["spinning"] is False
    assert result["parallel"] is True and result["compare"]["parallel"] is True
    assert set(result["ratio"]) == {"reproject", "restore", "total"}
    assert all(r > 0 for r in result["ratio"].values())
    assert main(["bench", "pipeline", "--onnx", str(ref_model), "--serial", *flags]) == 0
    assert json.loads(out.read_text())["parallel"] is False
    assert main(["bench", "pipeline", "--onnx", str(ref_model), "--compare-serial", *flags]) == 0
    both = json.loads(out.read_text())
    assert both["compare"]["model"] == both["model"]
    assert (both["parallel"], both["compare"]["parallel"]) == (True, False)


def test_bench_pipeline_refuses_a_missing_model(ref_model: Path, tmp_path: Path, capsys) -> None:
    missing = tmp_path / "missing.onnx"
    assert main(["bench", "pipeline", "--onnx", str(ref_model), "--compare", str(missing), "--repeats", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--compare" in err and "Traceback" not in err


def test_export_onnx_optimize_writes_the_optimised_graph_beside(
    checkpoint: Path,  # noqa: F811  (the fixture imported above)
    tmp_path: Path,
    capsys,
) -> None:
    out = tmp_path / "tiny.onnx"
    assert main(["export", "onnx", str(checkpoint), "--out", str(out), "--optimize"]) == 0
    opt = tmp_path / "tiny.opt.onnx"
    assert out.is_file() and opt.is_file() and "the optimised graph" in capsys.readouterr().out
    source, fast = Restorer(out, threads=1), Restorer(opt, threads=1)
    assert fast.metadata["optimization"]["source"]["file"] == "tiny.onnx"
    image = _views(29, 35)[0]
    assert np.abs(source.restore(image).astype(int) - fast.restore(image).astype(int)).max() <= 1
    assert main(["export", "onnx", str(checkpoint), "--out", str(tmp_path / "h.onnx"), "--optimize", "--fp16"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--fp16" in err and not (tmp_path / "h.onnx").exists()
