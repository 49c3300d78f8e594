"""A LeRobot policy saved with ``save_pretrained`` (or by ``lerobot-train``), run on one observation at a time.

Loads the policy class named in ``config.json`` with its saved pre/post-processor pipelines (normalisation
statistics included), so the rollout feeds exactly what LeRobot's own evaluation would. Weights stored in half
precision (the shipped ``export/policy-libero/``) are loaded into the policy's float32 parameters.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from r2c.errors import R2CError

IMAGE_KEY = "observation.images.agentview"
STATE_KEY = "observation.state"


POLICY_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")


def check_saved_policy(path: str | Path) -> Path:
    """Refuse (one sentence) a folder that is not a complete saved LeRobot policy, without loading torch: a missing
    file, a ``config.json`` without a policy ``type``, or a ``model.safetensors`` that is not a whole safetensors
    file (a header that does not parse, or tensors that run past the end: a truncated copy or download)."""
    path = Path(path)
    for name in POLICY_FILES:
        if not (path / name).is_file():
            raise R2CError(f"{path} is not a saved LeRobot policy: {name} is missing.")
    try:
        config = json.loads((path / "config.json").read_text())
        kind = config["type"] if isinstance(config, dict) else None
    except (OSError, ValueError, KeyError):
        kind = None
    if not isinstance(kind, str):
        raise R2CError(f"{path / 'config.json'} is not a LeRobot policy config (no policy \"type\").")
    weights = path / "model.safetensors"
    size = weights.stat().st_size
    try:
        with weights.open("rb") as handle:
            head = handle.read(8)
            length = int.from_bytes(head, "little") if len(head) == 8 else -1
            if not 2 <= length <= size - 8:
                raise ValueError("header length")
            header = json.loads(handle.read(length))
        ends = [int(t["data_offsets"][1]) for k, t in header.items() if k != "__metadata__"]
    except (OSError, ValueError, TypeError, KeyError, IndexError, AttributeError):
        ends = None
    if ends is None or 8 + length + max(ends, default=0) > size:
        raise R2CError(f"{weights} is not a complete safetensors file ({size} bytes; truncated or damaged?): "
                       "copy the policy again.")
    return path


class LeRobotPolicy:
    """``act(image, state) -> action`` around a saved LeRobot policy (CPU).

    Args:
        path: folder with ``config.json``, ``model.safetensors`` and the ``policy_preprocessor.json`` /
            ``policy_postprocessor.json`` pipelines.
        threads: torch intra-op threads (None: torch's default).
    """

    def __init__(self, path: str | Path, threads: int | None = None) -> None:
        path = check_saved_policy(path)
        logging.getLogger("lerobot").setLevel(logging.ERROR)
        import torch
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors
        from safetensors import SafetensorError

        if threads:
            torch.set_num_threads(threads)
        try:
            kind = json.loads((path / "config.json").read_text())["type"]
            self.policy = get_policy_class(kind).from_pretrained(str(path))
            self.preprocess, self.postprocess = make_pre_post_processors(self.policy.config, pretrained_path=str(path))
        except (OSError, ValueError, KeyError, SafetensorError) as err:
            raise R2CError(f"cannot load the policy in {path}: {str(err).splitlines()[0][:300]}") from err
        self.policy.eval()
        self.config = self.policy.config
        missing = [k for k in (IMAGE_KEY, STATE_KEY) if k not in self.config.input_features]
        if missing:
            raise R2CError(f"the policy in {path} does not take {', '.join(missing)}.")
        self.image_shape = tuple(self.config.input_features[IMAGE_KEY].shape)  # (C, H, W)
        self._torch = torch
        self.inference_ms: list[float] = []  # wall time of the calls that ran the network (not a queued action)

    def reset(self) -> None:
        """Forget queued actions (call at the start of every episode)."""
        self.policy.reset()

    def _batch(self, image: np.ndarray, state: np.ndarray) -> dict[str, Any]:
        torch = self._torch
        c, h, w = self.image_shape
        if image.shape != (h, w, c) or image.dtype != np.uint8:
            raise R2CError(f"the policy takes uint8 ({h}, {w}, {c}) images, got {image.dtype} {image.shape}.")
        frame = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
        obs = {IMAGE_KEY: frame[None], STATE_KEY: torch.from_numpy(np.asarray(state, np.float32))[None]}
        return self.preprocess(obs)

    def act(self, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        """The next action (float32 (A,)) for a uint8 (H, W, 3) agentview image and the (S,) robot state."""
        queue = getattr(self.policy, "_action_queue", None)
        started = time.perf_counter()
        with self._torch.inference_mode():
            infers = queue is None or len(queue) == 0
            action = self.policy.select_action(self._batch(image, state))
            out = self.postprocess(action)[0].cpu().numpy().astype(np.float32)
        if infers:
            self.inference_ms.append((time.perf_counter() - started) * 1e3)
        return out

    def chunk(self, image: np.ndarray, state: np.ndarray) -> np.ndarray:
        """The whole predicted action chunk (float32 (N, A)), without queueing (for asynchronous execution)."""
        started = time.perf_counter()
        with self._torch.inference_mode():
            rows = self.policy.predict_action_chunk(self._batch(image, state))[0]
            out = self.postprocess(rows).cpu().numpy().astype(np.float32)
        self.inference_ms.append((time.perf_counter() - started) * 1e3)
        return out
