"""Small real LeRobot v3 datasets written with ``LeRobotDataset.create``, for tests that need a dataset on disk.

The scenes are synthetic but structured: a textured table plane with a few coloured boxes that move from
frame to frame, so edges (for contour gaps) and depth discontinuities (for reprojection) exist. Every camera
is a real LeRobot feature, encoded and stored by LeRobot itself:

- ``observation.images.front``: an RGB video camera (AV1, LeRobot's default codec);
- ``observation.images.wrist``: an RGB video camera named like a wrist camera (never the default);
- ``observation.images.side``: an RGB image camera (PNG bytes inside the data parquet);
- with ``depth=True``: ``observation.depth.front`` (LeRobot depth video, float32 metres in),
  ``observation.camera.front.intrinsics`` (9 float32, row-major 3x3 K) and
  ``observation.camera.front.pose`` (16 float32, row-major 4x4 T_world_cam, OpenCV axes), the layout the
  LIBERO recorder uses.

Other test modules import these helpers; keep their signatures stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

VIDEO_KEY = "observation.images.front"
WRIST_KEY = "observation.images.wrist"
IMAGE_KEY = "observation.images.side"
DEPTH_KEY = "observation.depth.front"
INTRINSICS_KEY = "observation.camera.front.intrinsics"
POSE_KEY = "observation.camera.front.pose"


@dataclass(frozen=True)
class FixtureSpec:
    """What :func:`make_dataset` writes: episode lengths, image size (H, W), fps and whether depth is included."""

    episode_lengths: tuple[int, ...] = (6, 5, 7)
    size: tuple[int, int] = (64, 64)
    fps: int = 10
    depth: bool = False
    repo_id: str = "local/r2c-fixture"
    # One mp4 per episode (instead of LeRobot's shared file), so one episode's video can be corrupted alone.
    video_file_per_episode: bool = False


def intrinsics(size: tuple[int, int], fovy_deg: float = 45.0) -> np.ndarray:
    """Pinhole K (3x3 float64) for an image of ``size`` (H, W) with vertical field of view ``fovy_deg``."""
    h, w = size
    f = 0.5 * h / math.tan(math.radians(fovy_deg) / 2)
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def render_frame(size: tuple[int, int], episode: int, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic RGB (H, W, 3 uint8) and z-depth (H, W float32 metres) frame of a table with boxes.

    The table is a tilted plane 0.9-1.4 m away with a checker texture; three boxes 0.25-0.45 m nearer move
    with ``frame`` and differ with ``episode``.
    """
    h, w = size
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    depth = 0.9 + 0.5 * (1.0 - rows / max(h - 1, 1))
    checker = ((rows // 8 + cols // 8) % 2).astype(np.float32)
    rgb = np.stack([110 + 40 * checker, 90 + 30 * checker, 70 + 20 * checker], axis=-1)
    palette = [(220, 40, 40), (40, 200, 60), (50, 80, 230), (230, 200, 40)]
    rng = np.random.default_rng(1000 + episode)
    for b in range(3):
        bh, bw = rng.integers(h // 6, h // 3), rng.integers(w // 6, w // 3)
        r0 = int(rng.integers(0, h - bh))
        c0 = int((rng.integers(0, w - bw) + 2 * frame * (b + 1)) % (w - bw))
        rgb[r0 : r0 + bh, c0 : c0 + bw] = palette[(b + episode) % len(palette)]
        depth[r0 : r0 + bh, c0 : c0 + bw] -= 0.25 + 0.1 * b
    return np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32)


def _features(spec: FixtureSpec) -> dict:
    h, w = spec.size
    names = ["height", "width", "channels"]
    features = {
        VIDEO_KEY: {"dtype": "video", "shape": (h, w, 3), "names": names},
        WRIST_KEY: {"dtype": "video", "shape": (h, w, 3), "names": names},
        IMAGE_KEY: {"dtype": "image", "shape": (h, w, 3), "names": names},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    }
    if spec.depth:
        features[DEPTH_KEY] = {"dtype": "video", "shape": (h, w, 1), "names": names, "info": {"is_depth_map": True}}
        features[INTRINSICS_KEY] = {"dtype": "float32", "shape": (9,), "names": None}
        features[POSE_KEY] = {"dtype": "float32", "shape": (16,), "names": None}
    return features


def make_dataset(root: Path, spec: FixtureSpec = FixtureSpec()) -> Path:
    """Write a finalised LeRobot v3 dataset to ``root`` (which must not exist) and return ``root``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(
        spec.repo_id,
        fps=spec.fps,
        features=_features(spec),
        root=root,
        use_videos=True,
        # Any positive size below one episode's mp4 makes the writer start a new file for every episode.
        video_files_size_in_mb=1e-6 if spec.video_file_per_episode else None,
    )
    k = intrinsics(spec.size).astype(np.float32).reshape(9)
    pose = np.eye(4, dtype=np.float32).reshape(16)
    for episode, length in enumerate(spec.episode_lengths):
        for frame in range(length):
            rgb, depth = render_frame(spec.size, episode, frame)
            item = {
                VIDEO_KEY: rgb,
                WRIST_KEY: rgb[::-1].copy(),
                IMAGE_KEY: rgb[:, ::-1].copy(),
                "observation.state": np.array([episode, frame], dtype=np.float32),
                "action": np.zeros(2, dtype=np.float32),
                "task": f"task {episode % 2}",
            }
            if spec.depth:
                item[DEPTH_KEY] = depth[..., None]
                item[INTRINSICS_KEY] = k
                item[POSE_KEY] = pose
            ds.add_frame(item)
        # Serial encoding: a fork from the (threaded) test process would warn and could deadlock.
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    return root


def video_path(root: Path, episode: int, key: str = VIDEO_KEY) -> Path:
    """The mp4 file that holds ``episode``'s frames of camera ``key``."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/r2c-fixture", root=root)
    return root / meta.get_video_file_path(episode, key)


def corrupt_video(root: Path, episode: int = 0, key: str = VIDEO_KEY) -> Path:
    """Overwrite the mp4 holding ``episode``'s frames of ``key`` with garbage bytes and return its path."""
    path = video_path(root, episode, key)
    path.write_bytes(b"not a video" * 100)
    return path
