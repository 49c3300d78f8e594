"""`r2c export optimize MODEL.onnx --out FILE.onnx [--ort-level L] [--quantize int8 --calibration SHIFTSET]`.

A faster graph of an exported R2C model, verified against it, with its metadata carried over:

1. the network is rebuilt from the model's metadata and weights and re-exported through
   :mod:`r2c.export.fast_graph` (LayerNorm affines and residual scales folded into convolutions, gates split,
   up-samplings as transposed convolutions, the pixel-unshuffle folded into the first convolution): the same
   function to float rounding, checked against the source model in ONNX Runtime at an odd size (250x318) and
   at 224x224 (fails above 1e-3, as ``r2c export onnx``);
2. ``--quantize int8`` (optional): ONNX Runtime's static quantisation of the convolutions (QDQ format, int8
   weights per output channel, uint8 activations, min-max calibration) on real inputs: views of a camera-shift
   set (``--calibration``, from ``r2c libero shifts``) re-rendered and prepared as ``RestorePipeline`` prepares
   them (visibility check, sub-pixel colour, reference gate, shading; every fourth view without a reference).
   Use views the model will be judged on only after choosing them (a development set), never a held-out set.
   The int8 graph's error against the float one on those views is printed and recorded; whether it ships is
   decided on the development views' PSNR (``r2c eval``);
3. ONNX Runtime's offline graph optimisation (``--ort-level``, default ``extended``: fusions that any
   machine's CPU provider runs; ``all`` adds the CPU-specific blocked layout, valid only on a CPU like the one
   that wrote it; ``none`` keeps the exporter's graph), saved as the file itself, so loading skips that work.
   The saved graph may use ONNX Runtime's own operators (``com.microsoft``): it is for ONNX Runtime, not for
   OpenCV's DNN module.

The output keeps the source's ``r2c`` metadata (inputs, range, provenance, ...) with an ``optimization`` entry
saying what was done and the measured errors; ``precision`` reads ``int8`` for a quantised graph.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_bytes, check_output_file
from r2c.errors import R2CError

ORT_LEVELS = ("none", "basic", "extended", "all")
QUANTIZE = ("int8",)
DEFAULT_CALIBRATION_VIEWS = 32


@dataclass
class OptimizeReport:
    """What ``optimize_onnx`` wrote and measured (errors are max |difference| on [0, 1] outputs)."""

    out: Path
    errors: dict[str, float] = field(default_factory=dict)  # rewritten float graph vs the source, per check size
    int8_errors: dict[str, float] = field(default_factory=dict)  # int8 graph vs float graph on calibration views
    metadata: dict[str, Any] = field(default_factory=dict)


def _ort_level(name: str) -> Any:
    import onnxruntime as ort

    levels = ort.GraphOptimizationLevel
    return {
        "none": levels.ORT_DISABLE_ALL,
        "basic": levels.ORT_ENABLE_BASIC,
        "extended": levels.ORT_ENABLE_EXTENDED,
        "all": levels.ORT_ENABLE_ALL,
    }[name]


def _session(model: bytes | str, level: str = "all", save_to: Path | None = None) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 3
    options.graph_optimization_level = _ort_level(level)
    if save_to is not None:
        options.optimized_model_filepath = str(save_to)
    return ort.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"])


def check_args(
    source: Path, out: Path, ort_level: str, quantize: str | None, calibration: Path | None, views: int
) -> None:
    """Refuse bad arguments with one sentence, before any work."""
    if source.suffix != ".onnx" or not source.is_file():
        raise R2CError(f"MODEL must be an existing .onnx file written by r2c export onnx, got {source}.")
    if out.suffix != ".onnx":
        raise R2CError(f"--out must name a .onnx file, got {out}.")
    if out.is_dir():
        raise R2CError(f"--out {out} is a folder; give a file name ending in .onnx.")
    if out.resolve() == source.resolve():
        raise R2CError(f"--out {out} is the source model; write the optimised graph to another file.")
    if ort_level not in ORT_LEVELS:
        raise R2CError(f"--ort-level takes one of {', '.join(ORT_LEVELS)}, got {ort_level!r}.")
    if quantize is not None and quantize not in QUANTIZE:
        raise R2CError(f"--quantize takes {', '.join(QUANTIZE)}, got {quantize!r}.")
    if quantize is not None and calibration is None:
        raise R2CError("--quantize int8 needs --calibration SHIFTSET (views to calibrate the activations on).")
    if calibration is not None and quantize is None:
        raise R2CError("--calibration is only used with --quantize int8.")
    if calibration is not None and not (calibration / "manifest.json").is_file():
        raise R2CError(f"--calibration {calibration} is not a shift set (no manifest.json; see r2c libero shifts).")
    if isinstance(views, bool) or not isinstance(views, int) or views < 1:
        raise R2CError(f"--calibration-views must be a positive integer, got {views!r}.")


def _source(source: Path) -> tuple[Any, dict[str, Any]]:
    """(onnx ModelProto, parsed r2c metadata) of an r2c export; refuses graphs it cannot rewrite."""
    import onnx

    from r2c.runtime.restorer import read_model_info

    try:
        model = onnx.load(str(source))
    except Exception as err:  # onnx raises DecodeError and others for foreign files
        raise R2CError(f"cannot read {source} as an ONNX model: {str(err).splitlines()[0][:200]}") from err
    info = read_model_info({p.key: p.value for p in model.metadata_props}, source)
    raw = info.raw
    if "optimization" in raw:
        raise R2CError(f"{source} is already an optimised graph; optimise the model r2c export onnx wrote.")
    if info.precision != "fp32":
        raise R2CError(f"{source} is a {info.precision} graph; optimise the fp32 model (export without --fp16).")
    if not isinstance(raw.get("config"), dict):
        raise R2CError(f"{source} has no NAFNet configuration in its r2c metadata; re-export it with r2c export onnx.")
    return model, raw


def _network(model: Any, raw: dict[str, Any], source: Path) -> Any:
    """The torch NAFNet of the source model (configuration from the metadata, weights from the initialisers)."""
    import torch
    from onnx import numpy_helper

    from r2c.model.nafnet import NAFNet, resolve_config

    net = NAFNet(**resolve_config(raw["config"]).to_dict())
    own = net.state_dict()
    state = {
        init.name: torch.from_numpy(np.array(numpy_helper.to_array(init), dtype=np.float32))
        for init in model.graph.initializer
        if init.name in own
    }
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as err:
        missing = sorted(set(own) - set(state))[:3]
        raise R2CError(
            f"{source}'s weights do not fit its metadata's NAFNet (missing {missing}); re-export it with r2c "
            "export onnx."
        ) from err
    return net.eval()


def _random_feeds(inputs: Sequence[str], sizes: Sequence[tuple[int, int, int]], seed: int = 0) -> list[dict[str, Any]]:
    """Seeded graph feeds per check size: image and reference in [0, 1], valid a 0/1 mask, the second image of a
    batch without reference (all zeros, the graph's "none")."""
    from r2c.export.onnx_export import GRAPH_INPUTS

    rng = np.random.default_rng(seed)
    out = []
    for n, h, w in sizes:
        feed = {}
        for name in inputs:
            if name == "valid":
                feed[GRAPH_INPUTS[name]] = (rng.random((n, 1, h, w)) > 0.3).astype(np.float32)
            else:
                feed[GRAPH_INPUTS[name]] = rng.random((n, 3, h, w), dtype=np.float32)
        if "reference" in inputs and n > 1:
            feed[GRAPH_INPUTS["reference"]][1:] = 0.0
        out.append(feed)
    return out


def _max_errors(a: Any, b: Any, feeds: Sequence[dict[str, Any]], labels: Sequence[str]) -> dict[str, float]:
    errors = {}
    for label, feed in zip(labels, feeds, strict=True):
        (ya,), (yb,) = a.run(None, feed), b.run(None, feed)
        if ya.shape != yb.shape:
            raise R2CError(f"the optimised graph returned shape {yb.shape} for {label}; the source {ya.shape}.")
        errors[label] = float(np.abs(ya.astype(np.float32) - yb.astype(np.float32)).max())
    return errors


def calibration_feeds(
    source: Path, shiftset: Path, views: int = DEFAULT_CALIBRATION_VIEWS, family: str | None = "shift"
) -> list[dict[str, np.ndarray]]:
    """Graph feeds of ``views`` views of ``shiftset`` (evenly spaced in manifest order), prepared as
    ``RestorePipeline`` prepares its restorer's inputs: re-render (visibility check, bilinear colour) into the
    nominal camera, the scene's first reference through the agreement gate and, when it passes, its shading on
    the valid pixels; every fourth view goes without a reference. Each feed: graph input -> float32
    (1, C, H, W)."""
    from r2c.evaluation.shiftset import ShiftSet
    from r2c.runtime.pipeline import restore_rendered
    from r2c.runtime.reference import usable_reference
    from r2c.runtime.reproject import RUNTIME_INTERPOLATION, RUNTIME_VISIBILITY_CHECK, reproject
    from r2c.runtime.restorer import Restorer

    restorer = Restorer(source, threads=1, providers=["CPUExecutionProvider"])
    shifts = ShiftSet(shiftset, family=family)
    if len(shifts) == 0:
        raise R2CError(f"--calibration {shiftset} has no views of the {family} family.")
    static = restorer.info.static_size
    if static is not None and tuple(shifts.size) != static:
        raise R2CError(f"{source.name} runs at {static[0]}x{static[1]} only but the calibration views are "
                       f"{shifts.size[0]}x{shifts.size[1]}.")  # fmt: skip
    picked = sorted({round(float(i)) for i in np.linspace(0, len(shifts) - 1, min(views, len(shifts)))})
    feeds: list[dict[str, np.ndarray]] = []

    class Recorder:  # stands in for the restorer inside restore_rendered, keeping its feeds
        inputs = restorer.inputs

        def restore(self, image: np.ndarray, **given: Any) -> np.ndarray:
            feeds.append(restorer.feeds(image, **given))
            return image

    for k, index in enumerate(picked):
        view = shifts[index]
        h, w = view.nominal_rgb.shape[:2]
        render = reproject(view.shifted_rgb, view.depth, view.K_src, view.K_dst, view.T_dst_src, (h, w),
                           visibility_check=RUNTIME_VISIBILITY_CHECK, interpolation=RUNTIME_INTERPOLATION)  # fmt: skip
        reference = None
        if "reference" in restorer.inputs and view.references and k % 4 != 3:
            reference = usable_reference(render.image, render.valid, view.references[0])[0]
        restore_rendered(Recorder(), render.image, render.valid, reference, keep_valid_below=0.0)  # type: ignore[arg-type]
    return feeds


def _quantize(graph: bytes, feeds: list[dict[str, np.ndarray]], workdir: Path) -> bytes:
    """Static int8 quantisation (QDQ) of the convolutions of ``graph``, calibrated on ``feeds``."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    float_path, pre_path, q_path = workdir / "float.onnx", workdir / "pre.onnx", workdir / "int8.onnx"
    float_path.write_bytes(graph)
    quant_pre_process(str(float_path), str(pre_path), skip_symbolic_shape=True)

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter(feeds)

        def get_next(self) -> dict[str, np.ndarray] | None:
            return next(self.items, None)

    quantize_static(
        str(pre_path), str(q_path), Reader(), quant_format=QuantFormat.QDQ, op_types_to_quantize=["Conv"],
        per_channel=True, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
    )  # fmt: skip
    return q_path.read_bytes()


def _with_metadata(graph: bytes, metadata: dict[str, Any]) -> bytes:
    """``graph`` with r2c's metadata entries (those ``r2c export onnx`` writes) replacing any it has."""
    import onnx

    import r2c

    model = onnx.load_from_string(graph)
    del model.metadata_props[:]
    entries = {
        "r2c": json.dumps(metadata, sort_keys=True),
        "r2c_version": str(metadata.get("r2c_version", r2c.__version__)),
        "preset": str(metadata.get("preset")),
        "input_range": ",".join(f"{v:g}" for v in metadata["input_range"]),
        "padding_multiple": str(metadata["padding_multiple"]),
    }
    for key, value in entries.items():
        model.metadata_props.add(key=key, value=value)
    model.producer_name, model.producer_version = "r2c", r2c.__version__
    return model.SerializeToString()


def rewrite_graph(net: Any, opset: int, inputs: Sequence[str], static: tuple[int, int] | None) -> bytes:
    """The :mod:`r2c.export.fast_graph` rewrite of ``net`` exported as ONNX bytes (dynamic axes unless
    ``static``), not yet verified."""
    from r2c.export.fast_graph import fast_inference_net
    from r2c.export.onnx_export import _export_bytes

    return _export_bytes(fast_inference_net(net), opset, inputs, static)


def ort_offline(graph: bytes, level: str, workdir: Path) -> bytes:
    """``graph`` as ONNX Runtime's CPU provider optimises it at ``level`` (the saved optimised model)."""
    if level == "none":
        return graph
    target = workdir / f"ort-{level}.onnx"
    _session(graph, level, save_to=target)
    return target.read_bytes()


def optimize_onnx(
    source: str | Path,
    out: str | Path,
    *,
    ort_level: str = "extended",
    quantize: str | None = None,
    calibration: str | Path | None = None,
    calibration_views: int = DEFAULT_CALIBRATION_VIEWS,
) -> OptimizeReport:
    """Write the optimised graph of ``source`` (an ``r2c export onnx`` model) to ``out``; see the module docstring.

    Raises R2CError (one sentence) for bad arguments, a source it cannot rewrite, or errors above 1e-3.
    """
    import onnxruntime as ort

    from r2c.export.onnx_export import CHECK_SIZES, FP32_TOLERANCE, MIN_OPSET

    source, out = Path(source), Path(out)
    calibration = None if calibration is None else Path(calibration)
    check_args(source, out, ort_level, quantize, calibration, calibration_views)
    model, raw = _source(source)
    net = _network(model, raw, source)
    inputs = tuple(net.config.inputs)
    static = None if raw.get("static_size") is None else (int(raw["static_size"][0]), int(raw["static_size"][1]))
    sizes = CHECK_SIZES if static is None else ((1, *static),)
    labels = [f"{n}x3x{h}x{w}" for n, h, w in sizes]
    checks = _random_feeds(inputs, sizes)
    with tempfile.TemporaryDirectory(prefix="r2c-optimize-") as tmp:
        work = Path(tmp)
        graph = rewrite_graph(net, int(raw.get("opset", MIN_OPSET)), inputs, static)
        reference_session = _session(model.SerializeToString())
        errors = _max_errors(reference_session, _session(graph), checks, labels)
        worst = max(errors.values())
        if not worst <= FP32_TOLERANCE:  # also catches NaN
            raise R2CError(f"the rewritten graph differs from {source.name} by {worst:.3g} > {FP32_TOLERANCE:g}.")
        int8_errors: dict[str, float] = {}
        calibration_info: dict[str, Any] | None = None
        if quantize == "int8":
            assert calibration is not None
            feeds = calibration_feeds(source, calibration, calibration_views)
            float_session = _session(graph)
            graph = _quantize(graph, feeds, work)
            q_session = _session(graph)
            diffs = [_max_errors(float_session, q_session, [f], ["view"])["view"] for f in feeds]
            mean_abs = [float(np.abs(float_session.run(None, f)[0] - q_session.run(None, f)[0]).mean()) for f in feeds]
            int8_errors = {"max_abs": float(max(diffs)), "mean_abs": float(np.mean(mean_abs))}
            if not np.isfinite(int8_errors["max_abs"]):
                raise R2CError("the int8 graph returns NaN or infinite values on the calibration views.")
            calibration_info = {
                "shiftset": calibration.name,
                "views": len(feeds),
                "manifest_sha256": hashlib.sha256((calibration / "manifest.json").read_bytes()).hexdigest(),
                "method": "minmax",
                "format": "QDQ",
                "ops": ["Conv"],
                "weights": "int8 per output channel",
                "activations": "uint8 per tensor",
            }
        graph = ort_offline(graph, ort_level, work)
        metadata = copy.deepcopy(raw)
        metadata["precision"] = "int8" if quantize else "fp32"
        metadata["optimization"] = {
            "source": {"file": source.name, "sha256": hashlib.sha256(source.read_bytes()).hexdigest()},
            "rewrites": list(_rewrites()),
            "ort_level": ort_level,
            "ort_version": ort.__version__,
            "max_abs_error_vs_source": errors,
            **({"quantize": quantize, "calibration": calibration_info, "int8_vs_float": int8_errors}
               if quantize else {}),
        }  # fmt: skip
        graph = _with_metadata(graph, metadata)
        final = _session(graph)  # the file loads and runs as written
        final_errors = _max_errors(reference_session, final, checks, labels)
        if not quantize and not max(final_errors.values()) <= FP32_TOLERANCE:
            raise R2CError(f"the saved graph differs from {source.name} by {max(final_errors.values()):.3g}.")
    atomic_write_bytes(out, graph)
    return OptimizeReport(out, errors, int8_errors, metadata)


def _rewrites() -> Sequence[str]:
    from r2c.export.fast_graph import REWRITES

    return REWRITES


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c export optimize",
        description="Write a faster graph of an exported R2C model (same function, verified against it; "
        "optionally int8-quantised on calibration views), metadata carried over.",
    )
    parser.add_argument("model", type=Path, help=".onnx model written by r2c export onnx (fp32)")
    parser.add_argument("--out", type=Path, required=True, help="output .onnx file (written atomically)")
    parser.add_argument(
        "--ort-level",
        default="extended",
        choices=ORT_LEVELS,
        help="ONNX Runtime offline optimisation saved in the file (default %(default)s; 'all' is "
        "valid only on a CPU like this one)",
    )
    parser.add_argument("--quantize", choices=QUANTIZE, help="static int8 quantisation of the convolutions")
    parser.add_argument(
        "--calibration", type=Path, help="camera-shift set (r2c libero shifts) whose views calibrate --quantize"
    )
    parser.add_argument(
        "--calibration-views",
        type=int,
        default=DEFAULT_CALIBRATION_VIEWS,
        help="views of --calibration to use, evenly spaced (default %(default)s)",
    )
    return parser


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    check_args(args.model, args.out, args.ort_level, args.quantize, args.calibration, args.calibration_views)
    check_output_file(args.out)
    report = optimize_onnx(
        args.model, args.out, ort_level=args.ort_level, quantize=args.quantize, calibration=args.calibration,
        calibration_views=args.calibration_views,
    )  # fmt: skip
    for size, err in report.errors.items():
        print(f"rewrite check {size}: max abs error vs {args.model.name} {err:.3g}")
    if report.int8_errors:
        print(
            f"int8 vs float on {report.metadata['optimization']['calibration']['views']} calibration views: "
            f"max abs error {report.int8_errors['max_abs']:.3g}, mean {report.int8_errors['mean_abs']:.3g} "
            "(judge it on the development views' PSNR: r2c eval)"
        )
    print(
        f"wrote {report.out} ({report.out.stat().st_size / 1e6:.2f} MB): {report.metadata['precision']}, "
        f"ONNX Runtime level {args.ort_level}"
    )
    return 0
