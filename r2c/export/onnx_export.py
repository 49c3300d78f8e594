"""`r2c export onnx CHECKPOINT --out FILE.onnx [--opset N] [--fp16] [--static-size H W] [--optimize]`: a verified
ONNX model.

Steps: load ``R2CModule.load_from_checkpoint(CHECKPOINT).net``; export it with dynamic batch, height and width
(TorchScript-based exporter: NAFNet's pad-to-multiple and crop stay dynamic in the graph, and LayerNorm2d
becomes the opset-17 ``LayerNormalization`` op); run ``onnx.checker``; run ONNX Runtime against PyTorch at an
odd size (250x318) and at 224x224 and fail (exit 2) when the largest absolute error passes 1e-3; embed the
metadata that ``r2c.runtime.Restorer`` reads; write the file atomically.

``--fp16`` exports a half-precision graph (float32 inputs and outputs, casts inside) with LayerNorm kept in
float32, since NAFNet's activations can overflow a half-precision variance. It is checked against the float32
PyTorch model and its error printed; it fails above 5e-2 (visible damage on a 0-255 image is > 1/255 = 4e-3
per channel on average, 5e-2 is ~13 grey levels at the worst pixel). Note ONNX Runtime's CPU provider emulates
most fp16 kernels with casts, so fp16 is for GPU providers; on a CPU use the float32 model.

``--static-size H W`` exports for one input size, batch 1, for embedded runtimes that refuse dynamic shapes
(OpenCV's DNN module stops at the dynamic export's first ``Shape`` node): no dynamic axes, and every shape
computation (the pad to the padding multiple, the crop back) is resolved to constants at export time, so no
``Shape`` op remains. It is checked against PyTorch at that size (and, for a reference-guided model, once more
with no reference); the metadata records ``static_size`` and the Restorer refuses other sizes.

``--optimize`` also writes ``NAME.opt.onnx`` beside the model: the same model as a graph ONNX Runtime's CPU
provider runs faster, verified against it (``r2c export optimize`` with its defaults, :mod:`r2c.export.optimize`).
"""

from __future__ import annotations

import argparse
import copy
import datetime as dt
import hashlib
import io
import json
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_bytes, check_output_file
from r2c.errors import R2CError

FP32_TOLERANCE = 1e-3
FP16_TOLERANCE = 5e-2
CHECK_SIZES: tuple[tuple[int, int, int], ...] = ((1, 250, 318), (2, 224, 224))  # (batch, height, width)
MIN_OPSET = 17  # LayerNormalization


@dataclass
class ExportReport:
    """What an export did: where it wrote, and the largest absolute errors it measured per check size."""

    out: Path
    opset: int
    precision: str
    errors: dict[str, float] = field(default_factory=dict)
    fp16_errors: dict[str, float] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)


def _json_safe(value: Any) -> Any:
    """Hyper-parameters as plain JSON (tuples -> lists, paths and other objects -> str)."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    return str(value)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text()) if path.is_file() else None
    except (OSError, ValueError):
        return None


def _validation(raw: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """The validation figures of these weights, never those of another step of the same run.

    ``val_metrics.json`` holds the run's latest validation; ``best.ckpt`` is often an earlier step, so the file
    is kept under ``val_metrics`` only when its step is the checkpoint's, else under ``run_last_val_metrics``.
    ``val_psnr`` is the score ModelCheckpoint recorded for this checkpoint (dB, None if it did not run).
    """
    latest = _read_json(run_dir / "val_metrics.json")
    same_step = latest is not None and latest.get("step") == raw.get("global_step")
    score = None
    for name, state in (raw.get("callbacks") or {}).items():
        if "ModelCheckpoint" in str(name) and isinstance(state, dict) and state.get("monitor") == "val/psnr":
            value = state.get("current_score")
            score = None if value is None else float(value)
    return {
        "val_psnr": _json_safe(score),
        "val_metrics": latest if same_step else None,
        "run_last_val_metrics": None if same_step else latest,
    }


def _provenance(raw: dict[str, Any], checkpoint: Path) -> dict[str, Any]:
    """Recipe, training state and training data provenance, from the checkpoint and the files next to it."""
    hparams = _json_safe(dict(raw.get("hyper_parameters") or {}))
    data = _json_safe(dict(raw.get("datamodule_hyper_parameters") or {}))
    run_dir = checkpoint.parent
    config_yaml = run_dir / "config.yaml"
    recipe: dict[str, Any] = {"config_file": None}
    if config_yaml.is_file():
        text = config_yaml.read_text(errors="replace")
        recipe = {"config_file": config_yaml.name, "config_yaml": text}
        for line in text.splitlines():  # the run name, without a YAML dependency here
            if line.startswith("name:"):
                recipe["name"] = line.split(":", 1)[1].split("#")[0].strip().strip("'\"") or None
    stores = []
    roots = data.get("root")
    for root in [roots] if isinstance(roots, str) else roots if isinstance(roots, list) else []:
        manifest = _read_json(Path(str(root)) / "manifest.json")
        entry: dict[str, Any] = {"root": root, "found": manifest is not None}
        if manifest is not None:
            entry.update(
                num_pairs=manifest.get("num_pairs"),
                source=_json_safe(manifest.get("source")),
                build=_json_safe(manifest.get("build")),
            )
        stores.append(entry)
    # One store keeps 0.1.0's shape (a dict); several (data.root as a list) are a list.
    store: dict[str, Any] | list[dict[str, Any]] | None = stores[0] if len(stores) == 1 else stores or None
    return {
        "recipe": recipe,
        "training": {
            "global_step": raw.get("global_step"),
            "epoch": raw.get("epoch"),
            "lightning_version": raw.get("pytorch-lightning_version"),
            "hparams": hparams,
            **_validation(raw, run_dir),
        },
        "data": {"datamodule": data, "pair_store": store},
    }


def _load(checkpoint: Path) -> tuple[Any, dict[str, Any]]:
    """(NAFNet in eval mode on the CPU, the raw checkpoint dict)."""
    import torch

    from r2c.train.module import R2CModule

    if not checkpoint.is_file():
        raise R2CError(f"checkpoint {checkpoint} does not exist.")
    try:
        raw = torch.load(checkpoint, map_location="cpu", weights_only=False)
    except Exception as err:
        raise R2CError(f"cannot read checkpoint {checkpoint}: {str(err).splitlines()[0][:200]}") from err
    if not isinstance(raw, dict) or "state_dict" not in raw or "hyper_parameters" not in raw:
        raise R2CError(f"{checkpoint} is not a Lightning checkpoint of r2c train (no state_dict/hyper_parameters).")
    try:
        module = R2CModule.load_from_checkpoint(checkpoint, map_location="cpu")
    except R2CError:
        raise
    except Exception as err:
        raise R2CError(f"cannot load {checkpoint} as an R2CModule: {str(err).splitlines()[0][:200]}") from err
    return module.net.float().eval(), raw


class _HalfNet:
    """Builds the fp16 twin of a NAFNet: half weights and activations, LayerNorm in float32, float32 I/O."""

    @staticmethod
    def build(net: Any) -> Any:
        import torch

        from r2c.model.nafnet import LayerNorm2d

        class FloatLayerNorm(torch.nn.Module):
            def __init__(self, norm: torch.nn.Module) -> None:
                super().__init__()
                self.norm = norm.float()

            def forward(self, x: torch.Tensor) -> torch.Tensor:
                return self.norm(x.float()).to(x.dtype)

        class HalfWrapper(torch.nn.Module):
            def __init__(self, inner: torch.nn.Module) -> None:
                super().__init__()
                self.net = inner

            def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
                return self.net(*(t.half() for t in inputs)).float()

        half = copy.deepcopy(net).half()
        for module in list(half.modules()):
            for name, child in list(module.named_children()):
                if isinstance(child, LayerNorm2d):
                    setattr(module, name, FloatLayerNorm(child))
        return HalfWrapper(half).eval()


# Graph input names per model input (the image keeps 0.1.0's name, "input").
GRAPH_INPUTS = {"image": "input", "valid": "valid", "reference": "reference"}


def _example_inputs(inputs: Sequence[str], n: int, h: int, w: int, gen: Any = None) -> tuple[Any, ...]:
    """Seeded example tensors for the graph inputs: image and reference in [0, 1], valid a 0/1 mask."""
    import torch

    out = []
    for name in inputs:
        if name == "valid":
            out.append((torch.rand(n, 1, h, w, generator=gen) > 0.3).float())
        else:
            out.append(torch.rand(n, 3, h, w, generator=gen))
    return tuple(out)


def _export_bytes(
    model: Any, opset: int, inputs: Sequence[str] = ("image",), static_size: tuple[int, int] | None = None
) -> bytes:
    import torch

    dims = {0: "batch", 2: "height", 3: "width"}
    names = [GRAPH_INPUTS[i] for i in inputs]
    h, w = static_size or (64, 64)
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # The TorchScript exporter warns that it is deprecated and about traced shape arithmetic; the dynamic
        # pad/crop is checked numerically at two sizes below instead.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            _example_inputs(inputs, 1, h, w),
            buffer,
            input_names=names,
            output_names=["output"],
            dynamic_axes=None if static_size else {**{name: dims for name in names}, "output": dims},
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    return _freeze_shapes(buffer.getvalue()) if static_size else buffer.getvalue()


def _freeze_shapes(onnx_bytes: bytes) -> bytes:
    """A fixed-size graph with its shape arithmetic folded to constants: no ``Shape`` op left.

    The TorchScript exporter keeps NAFNet's pad/crop arithmetic (``Shape`` -> ``Mod`` -> ``Pad``/``Slice``) even
    when every input size is fixed. Shape inference knows each tensor's static shape, so every ``Shape`` node
    becomes a constant and every node computed from constants alone is evaluated (onnx's reference evaluator);
    a pad's size is only known once its pads are, so this repeats until nothing changes.
    """
    import onnx
    import onnxscript.optimizer

    model = onnx.load_from_string(onnx_bytes)
    for _ in range(16):
        model = onnx.shape_inference.infer_shapes(model, strict_mode=True)
        if not _fold_once(model):
            break
    model = onnxscript.optimizer.optimize(model)  # drops what no longer feeds the output
    left = sorted({n.op_type for n in model.graph.node} & {"Shape", "Size"})
    if left:
        raise R2CError(f"the static-size graph still computes shapes at run time ({', '.join(left)}).")
    return model.SerializeToString()


def _fold_once(model: Any, max_elements: int = 4096) -> int:
    """Replace Shape nodes of statically shaped tensors and small all-constant nodes by initializers (in place).

    Returns how many nodes were replaced. ``max_elements`` keeps large tensors (a zero image) computed at run
    time rather than stored in the file.
    """
    from onnx import numpy_helper
    from onnx.reference import ReferenceEvaluator

    graph = model.graph
    shapes: dict[str, list[int]] = {}
    for info in [*graph.input, *graph.value_info, *graph.output]:
        dims = info.type.tensor_type.shape.dim
        if all(d.HasField("dim_value") for d in dims):
            shapes[info.name] = [d.dim_value for d in dims]
    consts = {init.name: numpy_helper.to_array(init) for init in graph.initializer}
    kept, replaced = [], 0
    for node in graph.node:
        values: list[np.ndarray] | None = None
        if node.op_type == "Shape" and node.input[0] in shapes:
            attrs = {a.name: a.i for a in node.attribute}
            shape = shapes[node.input[0]]
            values = [np.array(shape[attrs.get("start", 0) : attrs.get("end", len(shape))], np.int64)]
        elif node.op_type == "Constant" or (node.input and all(not i or i in consts for i in node.input)):
            feeds = {i: consts[i] for i in node.input if i}
            outs = [np.asarray(v) for v in ReferenceEvaluator(node).run(None, feeds)]
            if all(v.size <= max_elements for v in outs):
                values = outs
        if values is None:
            kept.append(node)
            continue
        for name, value in zip(node.output, values, strict=True):
            consts[name] = value
            graph.initializer.append(numpy_helper.from_array(value, name))
        replaced += 1
    del graph.node[:]
    graph.node.extend(kept)
    return replaced


def _compare(
    onnx_bytes: bytes,
    net: Any,
    seed: int = 0,
    inputs: Sequence[str] = ("image",),
    sizes: Sequence[tuple[int, int, int]] = CHECK_SIZES,
) -> dict[str, float]:
    """Largest |ORT - PyTorch fp32| per check size, on seeded random images in [0, 1]."""
    import onnxruntime as ort
    import torch

    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(onnx_bytes, sess_options=options, providers=["CPUExecutionProvider"])
    gen = torch.Generator().manual_seed(seed)
    errors = {}
    # Without a batch of two (a static export) the "no reference" path gets a second run of its own.
    runs = [(n, h, w, False) for n, h, w in sizes]
    if "reference" in inputs and all(n == 1 for n, _, _ in sizes):
        runs += [(n, h, w, True) for n, h, w in sizes]
    for n, h, w, no_ref in runs:
        xs = _example_inputs(inputs, n, h, w, gen)
        if "reference" in inputs and (n > 1 or no_ref):
            xs[-1][0 if no_ref else 1 :] = 0  # also check the "no reference" path (an all-black reference)
        with torch.no_grad():
            ref = net(*xs).numpy()
        feed = {GRAPH_INPUTS[name]: x.numpy() for name, x in zip(inputs, xs, strict=True)}
        (y,) = session.run(None, feed)
        if y.shape != ref.shape:
            raise R2CError(
                f"the ONNX graph returned shape {y.shape} for input {tuple(xs[0].shape)}; expected {ref.shape}."
            )
        errors[f"{n}x3x{h}x{w}" + ("-no-reference" if no_ref else "")] = float(np.abs(y - ref).max())
    return errors


def export_onnx(
    checkpoint: str | Path,
    out: str | Path,
    opset: int = MIN_OPSET,
    fp16: bool = False,
    static_size: tuple[int, int] | None = None,
) -> ExportReport:
    """Export ``checkpoint``'s NAFNet to ``out`` (see the module docstring); returns the measured errors.

    static_size: (height, width) in pixels for a fixed-size, batch-1 graph; None = dynamic batch/height/width.

    Raises R2CError for a missing/bad checkpoint, a failing checker, or errors above the tolerances.
    """
    checkpoint, out = Path(checkpoint), Path(out)
    _check_args(out, opset, static_size)
    net, raw = _load(checkpoint)
    info = {
        "checkpoint": {"file": checkpoint.name, "sha256": hashlib.sha256(checkpoint.read_bytes()).hexdigest()},
        **_provenance(raw, checkpoint),
    }
    return export_network(net, out, opset=opset, fp16=fp16, provenance=info, static_size=static_size)


def _check_args(out: Path, opset: int, static_size: Sequence[int] | None = None) -> None:
    if opset < MIN_OPSET:
        raise R2CError(f"--opset must be at least {MIN_OPSET} (LayerNormalization), got {opset}.")
    if out.suffix != ".onnx":
        raise R2CError(f"--out must name a .onnx file, got {out}.")
    if out.is_dir():
        raise R2CError(f"--out {out} is a folder; give a file name ending in .onnx.")
    if static_size is not None and (len(static_size) != 2 or min(static_size) < 1):
        raise R2CError(f"--static-size takes a positive height and width in pixels, got {list(static_size)}.")


def export_network(
    net: Any,
    out: str | Path,
    opset: int = MIN_OPSET,
    fp16: bool = False,
    provenance: dict[str, Any] | None = None,
    static_size: tuple[int, int] | None = None,
) -> ExportReport:
    """Export an ``r2c.model.NAFNet`` to ``out``, verified and with metadata; ``provenance`` is merged into it.

    static_size: (height, width) for a fixed-size, batch-1 graph without shape ops; None = dynamic axes.
    """
    import onnx
    import torch

    import r2c
    from r2c.model import preset_name

    out = Path(out)
    _check_args(out, opset, static_size)
    static = None if static_size is None else (int(static_size[0]), int(static_size[1]))
    sizes = CHECK_SIZES if static is None else ((1, *static),)
    torch.manual_seed(0)
    net = net.float().eval()
    config = net.config
    inputs = tuple(config.inputs)
    graph32 = _export_bytes(net, opset, inputs, static)
    errors = _compare(graph32, net, inputs=inputs, sizes=sizes)
    worst = max(errors.values())
    if not worst <= FP32_TOLERANCE:  # also catches NaN
        raise R2CError(
            f"ONNX Runtime and PyTorch disagree: max abs error {worst:.3g} > {FP32_TOLERANCE:g} "
            f"({', '.join(f'{k}: {v:.3g}' for k, v in errors.items())})."
        )
    graph, fp16_errors = graph32, {}
    if fp16:
        graph = _export_bytes(_HalfNet.build(net), opset, inputs, static)
        fp16_errors = _compare(graph, net, inputs=inputs, sizes=sizes)
        worst16 = max(fp16_errors.values())
        if not worst16 <= FP16_TOLERANCE:
            raise R2CError(
                f"the fp16 graph is too far from fp32: max abs error {worst16:.3g} > {FP16_TOLERANCE:g}; "
                "export without --fp16."
            )

    model = onnx.load_from_string(graph)
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as err:
        raise R2CError(f"onnx.checker rejects the exported graph: {str(err).splitlines()[0][:300]}") from err
    metadata = {
        "format": "r2c-onnx",
        "format_version": 1,
        "r2c_version": r2c.__version__,
        "preset": preset_name(config),
        "config": config.to_dict(),
        "precision": "fp16" if fp16 else "fp32",
        "input_name": "input",
        "output_name": "output",
        # What the model takes (r2c.runtime.Restorer.inputs) and the graph input of each; a missing reference
        # is fed as all zeros (the model was trained with such pairs), a missing valid mask is refused.
        "inputs": list(inputs),
        "input_names": {name: GRAPH_INPUTS[name] for name in inputs},
        "optional_inputs": ["reference"] if "reference" in inputs else [],
        "layout": "NCHW",
        "channels": "RGB",
        "dtype": "float32",
        "input_range": [0.0, 1.0],
        "output_clamp": [0.0, 1.0],
        "padding_multiple": int(net.padder_size),
        "pads_internally": True,
        "dynamic_axes": ["batch", "height", "width"] if static is None else [],
        # [H, W] of a fixed-size graph (batch 1; the Restorer refuses other sizes), None for a dynamic one.
        "static_size": None if static is None else list(static),
        "opset": opset,
        "checks": {
            "fp32_max_abs_error": errors,
            "fp32_tolerance": FP32_TOLERANCE,
            **({"fp16_max_abs_error": fp16_errors, "fp16_tolerance": FP16_TOLERANCE} if fp16 else {}),
        },
        "exported_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "torch_version": torch.__version__,
        "onnx_version": onnx.__version__,
        **(provenance or {}),
    }
    del model.metadata_props[:]
    entries = {
        "r2c": json.dumps(metadata, sort_keys=True),
        "r2c_version": r2c.__version__,
        "preset": str(metadata["preset"]),
        "input_range": "0,1",
        "padding_multiple": str(metadata["padding_multiple"]),
    }
    for key, value in entries.items():
        model.metadata_props.add(key=key, value=value)
    model.producer_name, model.producer_version = "r2c", r2c.__version__
    atomic_write_bytes(out, model.SerializeToString())
    return ExportReport(out, opset, metadata["precision"], errors, fp16_errors, metadata)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="r2c export onnx",
        description="Export a trained R2C checkpoint to ONNX (dynamic batch/height/width), verified against "
        "PyTorch with ONNX Runtime, with the metadata the runtime needs embedded.",
    )
    parser.add_argument("checkpoint", type=Path, help="Lightning checkpoint written by r2c train (e.g. last.ckpt)")
    parser.add_argument("--out", type=Path, required=True, help="output .onnx file (written atomically)")
    parser.add_argument("--opset", type=int, default=MIN_OPSET,
                        help=f"ONNX opset, >= {MIN_OPSET} (default %(default)s)")
    parser.add_argument("--fp16", action="store_true", help="half-precision graph (LayerNorm in fp32), for GPUs")
    parser.add_argument("--static-size", type=int, nargs=2, metavar=("H", "W"),
                        help="fixed input size in pixels (batch 1, no shape ops) for runtimes that refuse dynamic "
                        "shapes, e.g. OpenCV DNN; the model then runs at this size only")
    parser.add_argument(
        "--optimize",
        action="store_true",
        help="also write NAME.opt.onnx beside --out: the same model as a faster graph for ONNX Runtime "
        "(r2c export optimize with its defaults)",
    )
    return parser


def optimized_path(out: Path) -> Path:
    """Where ``--optimize`` writes the optimised graph of ``out``: ``NAME.opt.onnx`` beside ``NAME.onnx``."""
    return out.with_name(f"{out.stem}.opt.onnx")


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(list(argv))
    static = None if args.static_size is None else tuple(args.static_size)
    _check_args(args.out, args.opset, static)
    check_output_file(args.out)  # a read-only or full disk is one sentence before the export, not after it
    if args.optimize and args.fp16:
        raise R2CError("--optimize rewrites the fp32 graph for CPUs; export without --fp16 to use it.")
    if args.optimize:
        check_output_file(optimized_path(args.out), "--optimize")
    report = export_onnx(args.checkpoint, args.out, opset=args.opset, fp16=args.fp16, static_size=static)
    for size, err in report.errors.items():
        print(f"fp32 check {size}: max abs error ORT vs PyTorch {err:.3g} (tolerance {FP32_TOLERANCE:g})")
    for size, err in report.fp16_errors.items():
        print(f"fp16 check {size}: max abs error fp16 ORT vs fp32 PyTorch {err:.3g} (tolerance {FP16_TOLERANCE:g})")
    meta = report.metadata
    print(
        f"wrote {report.out} ({report.out.stat().st_size / 1e6:.2f} MB): preset {meta['preset']}, "
        f"{report.precision}, opset {report.opset}, padding multiple {meta['padding_multiple']}"
        + (f", static size {meta['static_size'][0]}x{meta['static_size'][1]}" if meta["static_size"] else "")
    )
    if args.optimize:
        from r2c.export.optimize import optimize_onnx

        opt = optimize_onnx(report.out, optimized_path(report.out))
        worst = max(opt.errors.values())
        print(f"wrote {opt.out}: the optimised graph (max abs error vs {report.out.name} {worst:.3g})")
    return 0
