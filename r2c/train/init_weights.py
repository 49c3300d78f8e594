"""Read NAFNet weights from any file a user of r2c has, to start a training run from them (a warm start).

Accepted: a Lightning checkpoint of r2c (``state_dict`` with the ``net.`` prefix), an official NAFNet ``.pth``
(``params`` or ``params_ema``), a plain ``torch.save`` state dict, a ``.safetensors`` file, and an exported
r2c ``.onnx`` model (its initialisers keep the network's parameter names). The shipped models are ONNX files
only, so the last lets a longer run continue from what ships without the checkpoint that produced it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from r2c.errors import R2CError

_NET_PREFIX = "net."


def read_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """The NAFNet state dict held by ``path`` (float32 tensors keyed by the official parameter names).

    Raises R2CError (one sentence) when the file is missing, unreadable or holds no NAFNet weights.
    """
    path = Path(path)
    if not path.is_file():
        raise R2CError(f"initial weights file {path} does not exist.")
    suffix = path.suffix.lower()
    try:
        if suffix == ".onnx":
            state = _from_onnx(path)
        elif suffix == ".safetensors":
            from safetensors.torch import load_file

            state = dict(load_file(str(path)))
        else:
            state = _from_torch(torch.load(path, map_location="cpu", weights_only=True))
    except R2CError:
        raise
    except Exception as err:  # corrupt or foreign files: one sentence, not a traceback
        raise R2CError(f"cannot read initial weights from {path}: {err}.") from err
    if not state:
        raise R2CError(f"{path} holds no NAFNet parameters.")
    return {name: value.float() for name, value in state.items()}


def _from_torch(obj: object) -> dict[str, torch.Tensor]:
    if isinstance(obj, dict) and "state_dict" in obj:  # Lightning checkpoint: the module's keys carry "net."
        inner = obj["state_dict"]
        return {k[len(_NET_PREFIX) :]: v for k, v in inner.items() if k.startswith(_NET_PREFIX)}
    if isinstance(obj, dict):
        for key in ("params_ema", "params"):  # official NAFNet releases
            if isinstance(obj.get(key), dict):
                return dict(obj[key])
        return {k: v for k, v in obj.items() if isinstance(v, torch.Tensor)}
    raise R2CError(f"expected a state dict, found a {type(obj).__name__}")


def _from_onnx(path: Path) -> dict[str, torch.Tensor]:
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    # Only named parameters: constants that the exporter created (shapes, folded scalars) have other names.
    return {
        init.name: torch.from_numpy(np.array(numpy_helper.to_array(init), dtype=np.float32))
        for init in model.graph.initializer
        if init.name.endswith((".weight", ".bias", ".beta", ".gamma"))
    }
