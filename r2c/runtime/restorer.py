"""R2C restoration through ONNX Runtime: uint8 RGB images in, restored uint8 RGB images out. No torch.

The ONNX file comes from ``r2c export onnx``, which embeds a JSON metadata entry (key ``r2c``) that says what the
graph expects: float32 NCHW RGB in ``input_range`` (``[0, 1]``), any size, and whether the graph pads to its
``padding_multiple`` itself. The Restorer reads it, so a robot needs only the .onnx file.

Threads (ONNX Runtime session options):
- ``threads`` sets ``intra_op_num_threads``, the threads one convolution is split over. None keeps ONNX
  Runtime's default (one per physical core). On a robot computer that also runs the policy, give R2C fewer
  cores than the machine has (e.g. 1-2) so the two do not fight over them.
- ``inter_op_threads`` (default 1) runs independent graph branches in parallel; NAFNet is one chain, so more
  than 1 only adds overhead. The session runs in sequential execution mode.
- ``spinning`` (default False): whether ORT's intra-op worker threads busy-wait for work between operators and
  for a while after each run (ONNX Runtime's own default) or sleep. Busy-waiting workers steal the cores that the
  rest of a robot step needs (the re-render on the calling thread, the policy, other jobs): on the 2-core
  development VM shared with other jobs, a 224x224 re-render + reference-guided restore with 2 threads took
  ~2.3x as long spinning as sleeping (docs/runtime.md). ``spinning=True`` restores ORT's behaviour.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.errors import R2CError

METADATA_KEY = "r2c"
KNOWN_INPUTS = ("image", "valid", "reference")
CUDA_PROVIDER = "CUDAExecutionProvider"
CPU_PROVIDER = "CPUExecutionProvider"


def default_providers() -> list[str]:
    """The execution providers a Restorer uses when given none: CUDA (then the CPU for what CUDA lacks) when the
    installed ONNX Runtime has the CUDA provider, else the CPU provider alone."""
    import onnxruntime as ort

    return [CUDA_PROVIDER, CPU_PROVIDER] if CUDA_PROVIDER in ort.get_available_providers() else [CPU_PROVIDER]


@dataclass(frozen=True)
class ModelInfo:
    """What the export recorded about the model (the ``r2c`` metadata entry, parsed).

    input_range: (low, high) of the float input; images are scaled from [0, 255] to it and back.
    padding_multiple: the graph needs H and W to be multiples of this unless ``pads_internally``.
    pads_internally: the graph zero-pads to ``padding_multiple`` and crops back itself (r2c's NAFNet does).
    preset: NAFNet preset name, or None for a custom architecture.
    precision: "fp32", "fp16" or "int8" (the weights and activations inside; the graph's inputs stay float32;
        an "int8" graph, from ``r2c export optimize --quantize int8``, quantises its convolutions).
    raw: the whole metadata dict (r2c version, config, recipe, training data provenance, export checks).
    inputs: what the model takes, among "image", "valid", "reference" (models exported before conditioning
        existed take the image only). input_names: the graph input of each. optional_inputs: inputs that may be
        left out (fed as zeros: a reference-guided model was trained with pairs that had none).
    static_size: (H, W) of a fixed-size export (``r2c export onnx --static-size``, batch 1), which runs at that
        size only; None for a model of any size.
    """

    input_range: tuple[float, float]
    padding_multiple: int
    pads_internally: bool
    preset: str | None
    precision: str
    raw: dict[str, Any]
    inputs: tuple[str, ...] = ("image",)
    input_names: dict[str, str] = field(default_factory=lambda: {"image": "input"})
    optional_inputs: tuple[str, ...] = ()
    static_size: tuple[int, int] | None = None


def read_model_info(metadata: dict[str, str], path: str | os.PathLike[str]) -> ModelInfo:
    """Parse the custom metadata map of an ONNX model exported by ``r2c export onnx``."""
    text = metadata.get(METADATA_KEY)
    if text is None:
        raise R2CError(f"{path} has no '{METADATA_KEY}' metadata: export it with r2c export onnx.")
    try:
        raw = json.loads(text)
        low, high = (float(v) for v in raw["input_range"])
        multiple = int(raw["padding_multiple"])
        inputs = tuple(str(i) for i in raw.get("inputs", ["image"]))
        names = {str(k): str(v) for k, v in raw.get("input_names", {"image": raw.get("input_name", "input")}).items()}
        if inputs[:1] != ("image",) or set(inputs) - set(KNOWN_INPUTS) or set(inputs) - set(names):
            raise ValueError(f"unknown model inputs {list(inputs)}")
        info = ModelInfo(
            input_range=(low, high),
            padding_multiple=multiple,
            pads_internally=bool(raw.get("pads_internally", False)),
            preset=raw.get("preset"),
            precision=str(raw.get("precision", "fp32")),
            raw=raw,
            inputs=inputs,
            input_names=names,
            optional_inputs=tuple(str(i) for i in raw.get("optional_inputs", [])),
            static_size=None if raw.get("static_size") is None else _size(raw["static_size"]),
        )
    except (ValueError, TypeError, KeyError) as err:
        raise R2CError(f"{path} has unreadable r2c metadata ({err!r}): re-export it with r2c export onnx.") from err
    if not high > low or multiple < 1:
        raise R2CError(f"{path} has invalid r2c metadata: input_range {raw['input_range']}, padding {multiple}.")
    if raw.get("layout", "NCHW") != "NCHW" or raw.get("channels", "RGB") != "RGB":
        raise R2CError(f"{path} expects {raw.get('layout')} {raw.get('channels')} input; the Restorer feeds NCHW RGB.")
    return info


class Restorer:
    """Runs an exported R2C model on uint8 RGB images of any size.

    Args:
        onnx_path: the .onnx file written by ``r2c export onnx``.
        threads: ONNX Runtime intra-op threads; None = its default (one per physical core).
        inter_op_threads: ONNX Runtime inter-op threads (1 is right for NAFNet's single chain).
        spinning: let ORT's intra-op worker threads busy-wait when idle (ORT's default); False (default) = sleep.
        providers: ONNX Runtime execution providers, in order of preference; None = :func:`default_providers`
            (CUDA when ONNX Runtime has it, else CPU). ``provider`` reports the one the session runs on.

    ``restore(image)`` and ``restore_batch(images)`` are safe to call from one thread at a time per Restorer
    (ONNX Runtime sessions allow concurrent ``run`` calls, but the point is latency, not throughput).
    """

    def __init__(
        self,
        onnx_path: str | os.PathLike[str],
        threads: int | None = None,
        inter_op_threads: int = 1,
        providers: Sequence[str] | None = None,
        *,
        spinning: bool = False,
    ) -> None:
        import onnxruntime as ort  # a runtime dependency, imported here so `import r2c.runtime` stays light

        path = Path(onnx_path)
        if path.is_dir():
            raise R2CError(f"ONNX model {path} is a folder; give the .onnx file (r2c export onnx writes one).")
        if not path.is_file():
            raise R2CError(f"ONNX model {path} does not exist (make one with r2c export onnx).")
        if threads is not None and (not _is_int(threads) or threads < 1):
            raise R2CError(f"threads must be a positive integer or None, got {threads!r}.")
        if not _is_int(inter_op_threads) or inter_op_threads < 1:
            raise R2CError(f"inter_op_threads must be a positive integer, got {inter_op_threads!r}.")
        options = ort.SessionOptions()
        options.intra_op_num_threads = 0 if threads is None else int(threads)
        options.inter_op_num_threads = int(inter_op_threads)
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # errors only: ORT's warnings go to stderr on every load otherwise
        options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
        self.spinning = bool(spinning)
        chosen = list(providers or default_providers())
        try:
            try:
                self.session = ort.InferenceSession(str(path), sess_options=options, providers=chosen)
            except Exception:
                if providers is not None or chosen == [CPU_PROVIDER]:
                    raise
                # The default asked for CUDA (ONNX Runtime has it) but it cannot start here (no GPU, no driver):
                # the CPU provider alone, as on a machine without CUDA.
                self.session = ort.InferenceSession(str(path), sess_options=options, providers=[CPU_PROVIDER])
        except Exception as err:  # ORT raises its own exception types (InvalidProtobuf, Fail, ...)
            raise R2CError(f"ONNX Runtime cannot load {path}: {str(err).splitlines()[0][:300]}") from err
        self.path = path
        self.info = read_model_info(self.session.get_modelmeta().custom_metadata_map, path)
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        graph_names = {i.name for i in inputs}
        wanted = {self.info.input_names[name] for name in self.info.inputs}
        if graph_names != wanted or len(outputs) != 1:
            raise R2CError(
                f"{path} has graph inputs {sorted(graph_names)} and {len(outputs)} outputs, but its metadata "
                f"promises inputs {sorted(wanted)} and one output: re-export it with r2c export onnx."
            )
        _check_graph(path, self.info, inputs, outputs[0])
        self._output = outputs[0].name
        image_input = next(i for i in inputs if i.name == self.info.input_names["image"])
        self._dtype = np.float16 if image_input.type == "tensor(float16)" else np.float32
        self.threads = threads
        self.provider: str = self.session.get_providers()[0]  # what runs the graph, e.g. "CPUExecutionProvider"

    @property
    def inputs(self) -> tuple[str, ...]:
        """What the model takes, among "image", "valid" (the re-render's valid mask) and "reference"."""
        return self.info.inputs

    @property
    def metadata(self) -> dict[str, Any]:
        """The full metadata the export embedded (r2c version, preset, config, recipe, provenance, checks)."""
        return self.info.raw

    # ----- public -----
    def restore(
        self, image: np.ndarray, valid: np.ndarray | None = None, reference: np.ndarray | None = None
    ) -> np.ndarray:
        """Restore one image: uint8 (H, W, 3) RGB -> uint8 (H, W, 3) RGB, any H and W >= 1.

        valid: bool (H, W), True where the re-render has a pixel (``Reprojection.valid``); needed when
        ``"valid" in self.inputs``, ignored otherwise. reference: uint8 (H, W, 3), a frame of the training camera
        (another moment of the same workspace); used when ``"reference" in self.inputs``, None = no reference.
        """
        _check_image(image, "image")
        conditioning = self._conditioning(image.shape[:2], valid, reference)
        return self._run(image[None], *(c[None] for c in conditioning))[0]

    def _conditioning(
        self, size: tuple[int, ...], valid: np.ndarray | None, reference: np.ndarray | None
    ) -> list[np.ndarray]:
        """The extra inputs of one image as float32 (C, H, W) planes, checked, in graph order."""
        h, w = size
        planes = []
        if "valid" in self.info.inputs:
            if valid is None:
                raise R2CError(f"{self.path.name} takes the re-render's valid mask: pass valid= (Reprojection.valid).")
            if not isinstance(valid, np.ndarray) or valid.shape != (h, w):
                shape = getattr(valid, "shape", type(valid).__name__)
                raise R2CError(f"valid must be a bool array of shape ({h}, {w}) like the image, got {shape}.")
            planes.append(valid.astype(np.float32, copy=False)[None])
        if "reference" in self.info.inputs:
            if reference is None:
                planes.append(np.zeros((3, h, w), np.float32))
            else:
                _check_image(reference, "reference")
                if reference.shape[:2] != (h, w):
                    raise R2CError(
                        f"reference is {reference.shape[0]}x{reference.shape[1]} but the image is {h}x{w}; "
                        "give a frame of the training camera at the re-render's size."
                    )
                low, high = self.info.input_range
                ref = _to_planes(reference[None], (high - low) / 255.0, low)[0]
                # An all-zero reference means "none" in the graph; keep a real black frame distinguishable.
                planes.append(np.maximum(ref, np.float32(1e-6), out=ref))
        return planes

    def restore_batch(self, images: Sequence[np.ndarray] | np.ndarray) -> np.ndarray | list[np.ndarray]:
        """Restore several images in one graph run per size (image-only models; use :meth:`restore` for a model
        that takes a valid mask or a reference).

        ``images``: a uint8 (N, H, W, 3) array, or a sequence of uint8 (H, W, 3) arrays. Returns a uint8
        (N, H, W, 3) array for an array (or a sequence of equal-sized images), else a list in input order.
        """
        if self.info.inputs != ("image",):
            raise R2CError(f"{self.path.name} takes {', '.join(self.info.inputs)}: call restore() per image.")
        if isinstance(images, np.ndarray) and images.ndim == 4:
            if images.dtype != np.uint8 or images.shape[-1] != 3 or 0 in images.shape[1:3]:
                raise R2CError(f"images must be a uint8 (N, H, W, 3) array, got {images.dtype} {images.shape}.")
            return self._run(images) if len(images) else images.copy()
        items = list(images)
        for i, image in enumerate(items):
            _check_image(image, f"images[{i}]")
        if not items:
            return []
        if len({im.shape for im in items}) == 1:
            return self._run(np.stack(items))
        groups: dict[tuple[int, ...], list[int]] = {}
        for i, image in enumerate(items):
            groups.setdefault(image.shape, []).append(i)
        out: dict[int, np.ndarray] = {}
        for idx in groups.values():
            out.update(zip(idx, self._run(np.stack([items[i] for i in idx])), strict=True))
        return [out[i] for i in range(len(items))]

    # ----- internals -----
    def _run(self, batch: np.ndarray, *conditioning: np.ndarray) -> np.ndarray:
        """uint8 (N, H, W, 3) [+ float32 (N, C, H, W) conditioning in graph order] -> uint8 (N, H, W, 3)."""
        n, h, w, _ = batch.shape
        static = self.info.static_size
        if static is not None:
            if (h, w) != static:
                raise R2CError(
                    f"{self.path.name} was exported for {static[0]}x{static[1]} images only (--static-size), "
                    f"got {h}x{w}: resize the view or use a model exported without --static-size."
                )
            if n > 1:  # a static graph takes a batch of one
                return np.concatenate(
                    [self._run(batch[i : i + 1], *(c[i : i + 1] for c in conditioning)) for i in range(n)]
                )
        (y,) = self.session.run([self._output], self._feeds(batch, *conditioning))
        return self._to_uint8(y, h, w)

    def feeds(
        self, image: np.ndarray, valid: np.ndarray | None = None, reference: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """What :meth:`restore` gives ONNX Runtime for one image: graph input name -> float (1, C, H', W') array
        (the graph's dtype; H', W' padded to the padding multiple when the graph does not pad itself). Same
        arguments as :meth:`restore`; used to calibrate a quantised model on the inputs it will really get."""
        _check_image(image, "image")
        conditioning = self._conditioning(image.shape[:2], valid, reference)
        return self._feeds(image[None], *(c[None] for c in conditioning))

    def _feeds(self, batch: np.ndarray, *conditioning: np.ndarray) -> dict[str, np.ndarray]:
        """uint8 (N, H, W, 3) [+ float32 (N, C, H, W) conditioning in graph order] -> the graph's feeds."""
        _, h, w, _ = batch.shape
        low, high = self.info.input_range
        x = _to_planes(batch, (high - low) / 255.0, low)
        m = self.info.padding_multiple
        pad_h, pad_w = (-h) % m, (-w) % m
        arrays = [x, *conditioning]
        if (pad_h or pad_w) and not self.info.pads_internally:
            # Zero padding on the bottom/right, as NAFNet's own check_image_size does; cropped off below.
            arrays = [np.pad(a, ((0, 0), (0, 0), (0, pad_h), (0, pad_w))) for a in arrays]
        if self._dtype != np.float32:
            arrays = [a.astype(self._dtype) for a in arrays]
        names = [self.info.input_names[name] for name in self.info.inputs]
        return dict(zip(names, arrays, strict=True))

    def _to_uint8(self, y: np.ndarray, h: int, w: int) -> np.ndarray:
        """The graph's float (N, 3, H', W') output -> uint8 (N, h, w, 3), cropped, rounded and clamped."""
        low, high = self.info.input_range
        scale = (high - low) / 255.0
        y = np.asarray(y, dtype=np.float32)[:, :, :h, :w]
        # Back to [0, 255], rounded to the nearest integer and clamped (the network's output is not clamped).
        if low:
            y -= np.float32(low)
        y *= np.float32(1.0 / scale)
        y += np.float32(0.5)
        np.clip(y, 0.0, 255.0, out=y)
        # Cast the planes (contiguous), then interleave them with OpenCV: 3x faster than casting the transposed view.
        planes = y.astype(np.uint8)
        return np.stack([cv2.merge(list(p)).reshape(h, w, 3) for p in planes])


def _to_planes(images: np.ndarray, scale: float, low: float) -> np.ndarray:
    """uint8 (N, H, W, 3) -> float32 (N, 3, H, W) ``image * scale + low``. The channels split with OpenCV and then
    scaled plane by plane: 1.5-2.5x faster than scaling the transposed view, same values."""
    n, h, w, _ = images.shape
    out = np.empty((n, 3, h, w), np.float32)
    for i in range(n):
        for c, plane in enumerate(cv2.split(images[i])):
            np.multiply(plane.reshape(h, w), np.float32(scale), out=out[i, c], casting="unsafe")
    if low:
        out += np.float32(low)
    return out


CHANNELS = {"image": 3, "valid": 1, "reference": 3}  # the channels of each input, as the Restorer feeds them


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _check_graph(path: Path, info: ModelInfo, inputs: Sequence[Any], output: Any) -> None:
    """Refuse (one sentence) a graph whose inputs or output do not have the layout its metadata declares: float
    (N, C, H, W) inputs with each input's channels, a rank-4 output, and fixed sizes only for a static export.
    Otherwise such a file (r2c metadata copied onto another graph) would load and then fail inside ONNX Runtime
    at the first image."""
    by_name = {i.name: i for i in inputs}
    for name in info.inputs:
        node = by_name[info.input_names[name]]
        shape = list(node.shape) if isinstance(node.shape, (list, tuple)) else []
        want = CHANNELS[name]
        problem = None
        if node.type not in ("tensor(float)", "tensor(float16)"):
            problem = f"is {node.type}, not float"
        elif len(shape) != 4:
            problem = f"has rank {len(shape)} ({shape}), not (N, {want}, H, W)"
        elif _is_int(shape[1]) and shape[1] != want:
            problem = f"has {shape[1]} channels, not {want}"
        elif info.static_size is None and _is_int(shape[2]) and _is_int(shape[3]):
            problem = f"is fixed at {shape[2]}x{shape[3]} but the metadata declares a model of any size"
        elif info.static_size is not None and any(
            _is_int(d) and d != s for d, s in zip(shape[2:], info.static_size, strict=True)
        ):
            problem = f"is {shape[2]}x{shape[3]} but the metadata declares {info.static_size[0]}x{info.static_size[1]}"
        if problem:
            raise R2CError(f"{path}: graph input {node.name!r} (the {name}) {problem}, unlike what its r2c metadata "
                           "declares: re-export it with r2c export onnx.")  # fmt: skip
    out_shape = list(output.shape) if isinstance(output.shape, (list, tuple)) else []
    if len(out_shape) != 4 or (_is_int(out_shape[1]) and out_shape[1] != 3):
        raise R2CError(
            f"{path}: graph output {output.name!r} has shape {out_shape}, not the (N, 3, H, W) image its "
            "r2c metadata declares: re-export it with r2c export onnx."
        )


def _size(value: Any) -> tuple[int, int]:
    h, w = (int(v) for v in value)
    if h < 1 or w < 1:
        raise ValueError(f"static_size {value}")
    return h, w


def _check_image(image: object, name: str) -> None:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        desc = f"{image.dtype} array of shape {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise R2CError(f"{name} must be a uint8 RGB array of shape (H, W, 3), got {desc}.")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise R2CError(f"{name} is empty ({image.shape[0]}x{image.shape[1]}).")
