"""Training-camera frames for a policy or a pose estimator: PNGs in a folder, or first frames of a LeRobot dataset.

Shared by the policy export (frames shipped beside the weights), the closed-loop rollout and the simulator's
views, so that each reads references the same way.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from r2c.errors import R2CError

EXTERNAL_CAMERA = "observation.images.agentview"  # r2c's upright external camera in its recordings


def load_reference_frames(
    source: str | Path, size: tuple[int, int], count: int = 24, camera: str = EXTERNAL_CAMERA
) -> list[np.ndarray]:
    """Up to ``count`` uint8 (H, W, 3) RGB frames of the training camera at ``size`` (H, W).

    ``source``: a folder of PNGs (read in name order), or a LeRobot dataset root, from which the first frame of
    ``count`` episodes spread evenly over the dataset is read from ``camera``. Raises R2CError for a missing
    source, an unreadable image, no frames, or frames of another size.
    """
    import cv2

    source = Path(source)
    if not source.exists():
        raise R2CError(f"reference source {source} does not exist.")
    frames: list[np.ndarray] = []
    if (source / "meta" / "info.json").is_file():
        from r2c.data.lerobot_source import open_source, read_frames

        dataset = open_source(None, source)
        key = dataset.resolve_camera(camera)
        episodes = list(dataset.episode_indices)
        picked = [episodes[i] for i in np.linspace(0, len(episodes) - 1, min(count, len(episodes))).astype(int)]
        for episode in dict.fromkeys(picked):
            frames += [image for _, image in read_frames(dataset.episode_source(episode, key), [0], size)]
    else:
        for png in sorted(source.glob("*.png"))[:count]:
            image = cv2.imread(str(png), cv2.IMREAD_COLOR)
            if image is None:
                raise R2CError(f"cannot read reference image {png}.")
            frames.append(np.ascontiguousarray(image[:, :, ::-1]))
    if not frames:
        raise R2CError(f"no reference frames found in {source}.")
    bad = [f.shape for f in frames if f.shape != (*size, 3)]
    if bad:
        raise R2CError(f"reference frames are {bad[0][:2]}, the policy's camera is {size}.")
    return frames
