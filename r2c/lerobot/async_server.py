"""LeRobot's asynchronous policy server with R2C in its preprocessor (the robot client stays unchanged).

The server (``lerobot.async_inference.policy_server``) rebuilds the policy's preprocessor from the checkpoint's
``policy_preprocessor.json``, so a preprocessor saved with an ``r2c_restore`` step runs R2C on every observation
before inference. Two things in LeRobot 0.6.1 stand in the way, and this module handles both:

1. The server never imports plug-ins, so the registry does not know ``r2c_restore``: :func:`serve` imports
   :mod:`r2c.lerobot` first.
2. The server's ``raw_observation_to_observation`` keeps only ``observation.state``, ``task`` and the
   ``observation.images.*`` keys, each resized to the shape of the policy's feature of that name, and raises
   KeyError on a camera the policy does not take, such as the depth camera R2C needs. This module's
   :func:`raw_observation_to_observation` does the same for the policy's own cameras and passes the other cameras
   through at their own size (channel-first, batch of one; uint8 colour in [0, 1] as LeRobot does, depth values
   unchanged).

The policy's RGB camera is still resized to the policy's shape before the step; the step scales K_src to it
(``src_size`` / the depth's size) and resizes the depth to match.

Run: ``python -m r2c.lerobot.async_server --host=0.0.0.0 --port=8080`` (the options of LeRobot's
``policy_server``; it needs LeRobot's ``async`` extra, grpcio).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from lerobot.async_inference import helpers
from lerobot.utils.constants import OBS_IMAGES, OBS_STR
from lerobot.utils.feature_utils import build_dataset_frame

from r2c.errors import R2CError


def _camera_tensor(value: Any) -> torch.Tensor:
    """A robot camera frame (H, W, C) -> (1, C, H, W): uint8 becomes float in [0, 1], anything else float32."""
    frame = torch.as_tensor(np.asarray(value))
    if frame.ndim == 2:
        frame = frame.unsqueeze(-1)
    frame = frame.permute(2, 0, 1).unsqueeze(0)
    if frame.dtype == torch.uint8:
        return frame.to(torch.float32).div_(255.0).contiguous()
    return frame.to(torch.float32).contiguous()


def raw_observation_to_observation(
    raw_observation: dict[str, Any],
    lerobot_features: dict[str, dict],
    policy_image_features: dict[str, Any],
) -> dict[str, Any]:
    """LeRobot's server conversion, except that cameras the policy does not take pass through unresized.

    Args:
        raw_observation: the robot's ``get_observation()`` dict (joint floats, camera arrays (H, W, C), task).
        lerobot_features: the client's dataset-style features (``map_robot_keys_to_lerobot_features``).
        policy_image_features: the policy's image features (key -> PolicyFeature with shape (C, H, W)).

    Returns:
        LeRobot's observation (state (1, S), the policy's cameras (1, C, H, W) float at its shape, task) plus
        every other camera as (1, C, H, W) float32 at its own size.
    """
    others = {
        key: ft
        for key, ft in lerobot_features.items()
        if key.startswith(OBS_IMAGES) and key not in policy_image_features
    }
    kept = {key: ft for key, ft in lerobot_features.items() if key not in others}
    observation = helpers.raw_observation_to_observation(raw_observation, kept, policy_image_features)
    for key, value in build_dataset_frame(others, raw_observation, prefix=OBS_STR).items():
        observation[key] = _camera_tensor(value)
    return observation


def serve() -> None:
    """Start LeRobot's policy server with ``r2c_restore`` registered and depth cameras passed through
    (command-line options as ``python -m lerobot.async_inference.policy_server``)."""
    import r2c.lerobot  # noqa: F401  (registers r2c_restore before the server loads the preprocessor)

    try:
        from lerobot.async_inference import policy_server
    except ImportError as err:
        raise R2CError(f"LeRobot's policy server needs its async extra ({err}): pip install 'lerobot[async]'.") from err
    # The server module imported the helper by name; rebinding that name is the one hook it offers.
    policy_server.raw_observation_to_observation = raw_observation_to_observation
    policy_server.serve()


if __name__ == "__main__":
    import sys

    try:
        serve()
    except R2CError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
