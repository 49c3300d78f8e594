"""Reading camera frames out of a LeRobot v3 dataset (hub id or local root, video or image cameras).

The main process opens the dataset once (:func:`open_source`) and turns each episode into an
:class:`EpisodeSource`, a small picklable record of where that episode's frames live; worker processes then
read frames from it with :func:`read_frames` without reopening the dataset's metadata. Video cameras are
decoded in bulk with LeRobot's ``decode_video_frames`` (PyAV backend: torchcodec does not load on every
machine); image cameras are PNG bytes in the data parquet. Depth cameras are read the LeRobot way too
(:func:`read_depth`, metres).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.errors import R2CError
from r2c.runtime.reproject import warn_if_not_metres

# Camera names that mark a wrist/hand camera, which never becomes the default external view.
WRIST_MARKERS = ("wrist", "hand", "eye_in_hand", "gripper")
# Frames decoded per decode_video_frames call: bounds memory on long, large episodes (PyAV keeps every frame
# between the first and last requested timestamp) while keeping the per-call seek cost small.
DECODE_BATCH = 32


@dataclass(frozen=True)
class CameraInfo:
    """A camera feature of the dataset: ``key``, storage ``kind`` ("video" or "image"), ``shape`` (H, W, C)."""

    key: str
    kind: str
    shape: tuple[int, ...]
    is_depth: bool = False


@dataclass(frozen=True)
class DepthSource:
    """Where an episode's depth frames live, with the parameters LeRobot needs to dequantise them."""

    key: str
    kind: str  # "video" (LeRobot's quantised HEVC depth) or "image"
    file: str
    from_timestamp: float
    video_info: dict[str, Any] = field(default_factory=dict)
    stored_unit: str | None = None  # unit of image-stored depth ("m" or "mm"); video depth is dequantised to m


@dataclass(frozen=True)
class EpisodeSource:
    """Everything a worker needs to read one episode's frames of one camera (picklable, no open handles).

    file: absolute path of the mp4 (video camera) or of the data parquet (image camera).
    from_timestamp: where the episode starts inside a shared mp4, seconds.
    """

    episode_index: int
    length: int
    camera: str
    kind: str
    file: str
    from_timestamp: float
    fps: int
    data_file: str
    depth: DepthSource | None = None
    intrinsics_key: str | None = None


class EpisodeReadError(R2CError):
    """An episode's frames could not be read; names the episode and the file."""

    def __init__(self, episode_index: int, file: str, reason: str) -> None:
        # Keep all three as args so the exception pickles across worker processes.
        super().__init__(episode_index, file, reason)
        self.episode_index = episode_index
        self.file = file
        self.reason = reason

    def __str__(self) -> str:
        return f"cannot read episode {self.episode_index} from {self.file} ({self.reason})"


class FrameDataError(ValueError):
    """A frame's stored data is missing or not decodable (an image cell without bytes, a frame index absent from
    the parquet, intrinsics of the wrong size)."""


@functools.cache
def read_errors() -> tuple[type[BaseException], ...]:
    """The exception types that mean "this episode's files cannot be read": I/O errors, PyAV/FFmpeg decoding
    errors, LeRobot's frame-timestamp errors, Arrow (parquet) errors, OpenCV decoding errors and
    :class:`FrameDataError`. Anything else (a TypeError, an AttributeError, ...) is a bug and propagates."""
    import av
    import pyarrow as pa
    from lerobot.datasets.video_utils import FrameTimestampError

    return (OSError, EOFError, av.error.FFmpegError, FrameTimestampError, pa.ArrowException, cv2.error, FrameDataError)


def _frame_cell(by_index: dict[int, Any], index: int, file: str) -> Any:
    if index not in by_index:
        raise FrameDataError(f"frame {index} is not in {Path(file).name}")
    return by_index[index]


def is_wrist_camera(key: str) -> bool:
    """True for camera keys that name a wrist or hand camera (e.g. ``observation.images.wrist``)."""
    name = key.lower()
    return any(marker in name for marker in WRIST_MARKERS)


def sample_frame_indices(length: int, stride: int, max_frames: int | None) -> list[int]:
    """Frame indices of an episode: every ``stride``-th frame, then at most ``max_frames`` of them spread
    evenly over the episode (first and last sampled frame kept)."""
    picked = list(range(0, length, stride))
    if max_frames is not None and len(picked) > max_frames:
        positions = np.linspace(0, len(picked) - 1, max_frames).round().astype(int)
        picked = [picked[p] for p in positions]
    return picked


def resize(image: np.ndarray, size: tuple[int, int] | None, interpolation: int | None = None) -> np.ndarray:
    """Resize an (H, W, ...) image to ``size`` = (H', W'); area averaging when shrinking, bilinear otherwise."""
    if size is None or tuple(image.shape[:2]) == tuple(size):
        return image
    h, w = size
    if interpolation is None:
        interpolation = cv2.INTER_AREA if h * w < image.shape[0] * image.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(image, (w, h), interpolation=interpolation)


class LeRobotSource:
    """An opened LeRobot dataset: metadata, cameras and per-episode frame locations.

    Use :func:`open_source` to make one; it turns every failure into a one-sentence :class:`R2CError`.
    """

    def __init__(self, meta: Any, repo_id: str, requested_root: str | None, fetch: bool) -> None:
        self.meta = meta
        self.repo_id = repo_id
        self.requested_root = requested_root
        self.root = Path(meta.root).resolve()
        self.fps = int(meta.fps)
        self.revision = str(meta.revision)
        self.codebase_version = str(meta.info.codebase_version)
        self._fetch = fetch
        # Row access on the HF episodes table decodes every column each time (slow on large datasets); read the
        # needed columns once instead.
        table = meta.episodes
        wanted = [
            c for c in table.column_names
            if c in ("episode_index", "length", "tasks") or c.startswith(("data/", "videos/"))
        ]
        columns = {c: table[c] for c in wanted}
        self._episodes: dict[int, dict[str, Any]] = {
            int(ep): {c: columns[c][i] for c in wanted} for i, ep in enumerate(columns["episode_index"])
        }
        depth_keys = set(meta.depth_keys)
        self.cameras = [
            CameraInfo(key, meta.features[key]["dtype"], tuple(meta.features[key]["shape"]), key in depth_keys)
            for key in meta.camera_keys
        ]

    # Cameras -------------------------------------------------------------------------------------------
    @property
    def rgb_cameras(self) -> list[str]:
        """Keys of the colour cameras (video or image), in the dataset's feature order."""
        return [c.key for c in self.cameras if not c.is_depth]

    def default_camera(self) -> str:
        """The first video key that is not a wrist camera (else the first non-wrist image key)."""
        for kind in ("video", "image"):
            for cam in self.cameras:
                if cam.kind == kind and not cam.is_depth and not is_wrist_camera(cam.key):
                    return cam.key
        raise R2CError(
            f"dataset {self.repo_id} has no external (non-wrist) colour camera; cameras: "
            f"{', '.join(self.rgb_cameras) or 'none'}; choose one with --camera."
        )

    def resolve_camera(self, key: str | None) -> CameraInfo:
        """The camera to read: ``key`` if given (refused with the list of keys when unknown), else the default."""
        key = key or self.default_camera()
        for cam in self.cameras:
            if cam.key == key and not cam.is_depth:
                return cam
        raise R2CError(
            f"camera '{key}' is not a colour camera of dataset {self.repo_id}; available: "
            f"{', '.join(self.rgb_cameras) or 'none'}."
        )

    def depth_for(self, camera: str) -> str | None:
        """The depth key that belongs to ``camera`` (same last name component, e.g. ``...images.agentview`` and
        ``...depth.agentview``), or None."""
        name = camera.rsplit(".", 1)[-1]
        for cam in self.cameras:
            if cam.is_depth and cam.key.rsplit(".", 1)[-1] == name:
                return cam.key
        return None

    def intrinsics_for(self, camera: str) -> str | None:
        """The per-frame intrinsics feature of ``camera`` (``observation.camera.<name>.intrinsics``, 9 floats,
        row-major K), or None."""
        name = camera.rsplit(".", 1)[-1]
        key = f"observation.camera.{name}.intrinsics"
        feature = self.meta.features.get(key)
        if feature is not None and int(np.prod(feature["shape"])) == 9:
            return key
        return None

    # Episodes ------------------------------------------------------------------------------------------
    @property
    def episode_indices(self) -> list[int]:
        return sorted(self._episodes)

    def episode_length(self, episode_index: int) -> int:
        return int(self._episodes[episode_index]["length"])

    def episode_task(self, episode_index: int) -> str:
        """The episode's task text(s) from the LeRobot metadata, joined with " | " ("" when none is recorded)."""
        tasks = self._episodes[episode_index].get("tasks") or []
        return " | ".join(str(t) for t in (tasks if isinstance(tasks, list | tuple) else [tasks]))

    def _data_file(self, row: dict[str, Any]) -> str:
        rel = self.meta.data_path.format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        return str(self.root / rel)

    def _video_file(self, row: dict[str, Any], key: str) -> str:
        rel = self.meta.video_path.format(
            video_key=key, chunk_index=row[f"videos/{key}/chunk_index"], file_index=row[f"videos/{key}/file_index"]
        )
        return str(self.root / rel)

    def episode_source(self, episode_index: int, camera: CameraInfo, with_depth: bool = False) -> EpisodeSource:
        """Where ``episode_index``'s frames of ``camera`` live (and its depth, when ``with_depth``)."""
        row = self._episodes[episode_index]
        data_file = self._data_file(row)
        if camera.kind == "video":
            file = self._video_file(row, camera.key)
            start = float(row[f"videos/{camera.key}/from_timestamp"])
        else:
            file, start = data_file, 0.0
        depth = None
        intrinsics_key = None
        if with_depth:
            depth_key = self.depth_for(camera.key)
            intrinsics_key = self.intrinsics_for(camera.key)
            if depth_key is not None:
                feature = self.meta.features[depth_key]
                info = dict(feature.get("info") or {})
                if feature["dtype"] == "video":
                    depth = DepthSource(
                        depth_key,
                        "video",
                        self._video_file(row, depth_key),
                        float(row[f"videos/{depth_key}/from_timestamp"]),
                        info,
                    )
                else:
                    depth = DepthSource(depth_key, "image", data_file, 0.0, info, info.get("depth_unit"))
        return EpisodeSource(
            episode_index=int(episode_index),
            length=int(row["length"]),
            camera=camera.key,
            kind=camera.kind,
            file=file,
            from_timestamp=start,
            fps=self.fps,
            data_file=data_file,
            depth=depth,
            intrinsics_key=intrinsics_key,
        )

    def ensure_local(self, sources: Sequence[EpisodeSource]) -> None:
        """Download the files of ``sources`` that are missing locally, when the dataset came from the hub."""
        missing = [s for s in sources if not (Path(s.file).is_file() and Path(s.data_file).is_file())]
        if not missing or not self._fetch:
            return
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        try:
            LeRobotDataset(
                self.repo_id,
                root=self.requested_root,
                revision=self.revision,
                episodes=sorted({s.episode_index for s in missing}),
                video_backend="pyav",
            )
        except Exception as err:  # the hub client raises many types; the user needs one sentence
            raise R2CError(
                f"cannot download the frames of dataset {self.repo_id} ({type(err).__name__}: {_first_line(err)})."
            ) from err

    def provenance(self, camera: str) -> dict[str, Any]:
        """Dataset provenance recorded in the pair store."""
        return {
            "repo_id": self.repo_id,
            "root": str(self.root),
            "revision": self.revision,
            "codebase_version": self.codebase_version,
            "camera": camera,
            "fps": self.fps,
            "total_episodes": int(self.meta.total_episodes),
            "total_frames": int(self.meta.total_frames),
        }


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def open_source(repo_id: str | None, root: str | os.PathLike[str] | None) -> LeRobotSource:
    """Open a LeRobot dataset by hub id (``repo_id``), local folder (``root``) or both (hub id stored at root).

    Raises R2CError with one sentence when the folder is missing, is not a LeRobot dataset, or the hub cannot
    be reached.
    """
    if repo_id is None and root is None:
        raise R2CError("give a dataset with --repo-id ID or --root PATH.")
    root_path = Path(root).expanduser() if root is not None else None
    if repo_id is None:
        assert root_path is not None
        if not root_path.exists():
            raise R2CError(f"dataset folder {root_path} does not exist.")
        if not (root_path / "meta" / "info.json").is_file():
            raise R2CError(f"{root_path} is not a LeRobot dataset (no meta/info.json).")
        repo_id = f"local/{root_path.resolve().name}"
        fetch = False
    else:
        fetch = True
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    try:
        meta = LeRobotDatasetMetadata(repo_id, root=root_path)
    except Exception as err:
        # Offline, a hub-cache-only dataset fails on the version lookup; a branch name resolves from the cache.
        if fetch and "offline" in str(err).lower():
            try:
                meta = LeRobotDatasetMetadata(repo_id, root=root_path, revision="main")
            except Exception as err2:
                raise R2CError(
                    f"dataset {repo_id} is not in the local LeRobot cache and the hub is offline (HF_HUB_OFFLINE); "
                    "download it while online or pass --root PATH."
                ) from err2
        else:
            where = f" at {root_path}" if root_path is not None else ""
            raise R2CError(
                f"cannot open LeRobot dataset {repo_id}{where} ({type(err).__name__}: {_first_line(err)})."
            ) from err
    if meta.total_episodes == 0 or meta.episodes is None:
        raise R2CError(f"dataset {repo_id} has no episodes.")
    return LeRobotSource(meta, repo_id, str(root_path) if root_path is not None else None, fetch)


# Frame reading (runs in workers) ------------------------------------------------------------------------
def _decode_video(path: str, timestamps: list[float], fps: int, is_depth: bool = False) -> np.ndarray:
    from lerobot.datasets.video_utils import decode_video_frames

    # Half a frame period: the nearest decoded frame is the right one, and float32 parquet timestamps pass.
    tolerance = 0.45 / fps
    frames = decode_video_frames(path, timestamps, tolerance, backend="pyav", return_uint8=True, is_depth=is_depth)
    return frames.numpy()


def _read_parquet_column(path: str, key: str, episode_index: int) -> tuple[list[int], list[Any]]:
    import pyarrow.parquet as pq

    table = pq.read_table(path, columns=[key, "frame_index"], filters=[("episode_index", "=", episode_index)])
    return [int(i) for i in table.column("frame_index").to_pylist()], table.column(key).to_pylist()


def _decode_png(cell: Any, root: Path, flags: int) -> np.ndarray:
    data = cell.get("bytes") if isinstance(cell, dict) else cell
    if data is None and isinstance(cell, dict) and cell.get("path"):
        data = (root / cell["path"]).read_bytes()
    if data is None:
        raise FrameDataError("an image cell holds neither bytes nor a path")
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    if image is None:
        raise FrameDataError("an image cell is not a decodable image")
    return image


def read_frames(
    source: EpisodeSource, frame_indices: Sequence[int], size: tuple[int, int] | None
) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(frame_index, rgb)`` for each requested frame, rgb uint8 (H, W, 3) resized to ``size`` (H, W).

    Video cameras are decoded in batches of :data:`DECODE_BATCH` frames; image cameras are decoded from the
    parquet's PNG bytes. A read or decoding failure (:func:`read_errors`) becomes an :class:`EpisodeReadError`
    naming the episode and the file; other exceptions are bugs and propagate.
    """
    try:
        if source.kind == "video":
            for start in range(0, len(frame_indices), DECODE_BATCH):
                batch = list(frame_indices[start : start + DECODE_BATCH])
                stamps = [source.from_timestamp + i / source.fps for i in batch]
                frames = _decode_video(source.file, stamps, source.fps)
                for index, chw in zip(batch, frames, strict=True):
                    yield index, resize(np.ascontiguousarray(chw.transpose(1, 2, 0)), size)
        else:
            indices, cells = _read_parquet_column(source.file, source.camera, source.episode_index)
            by_index = dict(zip(indices, cells, strict=True))
            root = Path(source.file).parents[2]
            for index in frame_indices:
                bgr = _decode_png(_frame_cell(by_index, index, source.file), root, cv2.IMREAD_COLOR)
                yield index, resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size)
    except read_errors() as err:
        raise EpisodeReadError(source.episode_index, source.file, f"{type(err).__name__}: {_first_line(err)}") from err


def read_depth(source: EpisodeSource, frame_indices: Sequence[int], size: tuple[int, int] | None) -> np.ndarray:
    """Depth of the requested frames as float32 (N, H, W) metres (0 where invalid), resized (nearest) to ``size``.

    Video depth is LeRobot's quantised HEVC: decoded with ``decode_video_frames(is_depth=True)`` and dequantised
    with ``dequantize_depth(..., output_unit="m")`` using the feature's own encoder parameters (the recorded
    ``depth_unit`` only says what went in; the codes are metres-based). Image depth is scaled by its recorded
    ``depth_unit`` (mm -> m).
    """
    depth = source.depth
    if depth is None:
        raise R2CError(f"camera {source.camera} has no depth feature.")
    if depth.kind == "video":
        import torch
        from lerobot.configs.video import DepthEncoderConfig
        from lerobot.datasets.depth_utils import dequantize_depth

        config = DepthEncoderConfig.from_video_info(depth.video_info)
    try:
        if depth.kind == "video":
            # Quantisation clips to [depth_min, depth_max]: a stored 0 (no depth) comes back as depth_min and
            # anything beyond the range as depth_max; neither is a real surface, so both become invalid (0).
            clip_lo, clip_hi = config.depth_min * 1.001 + 1e-6, config.depth_max * 0.999
            out = []
            for start in range(0, len(frame_indices), DECODE_BATCH):
                batch = list(frame_indices[start : start + DECODE_BATCH])
                stamps = [depth.from_timestamp + i / source.fps for i in batch]
                codes = torch.from_numpy(_decode_video(depth.file, stamps, source.fps, is_depth=True))
                metres = dequantize_depth(
                    codes,
                    depth_min=config.depth_min,
                    depth_max=config.depth_max,
                    shift=config.shift,
                    use_log=config.use_log,
                    output_unit="m",
                )
                metres = np.asarray(metres, dtype=np.float32)[:, 0]
                metres[(metres <= clip_lo) | (metres >= clip_hi)] = 0.0
                out.extend(metres)
        else:
            indices, cells = _read_parquet_column(depth.file, depth.key, source.episode_index)
            by_index = dict(zip(indices, cells, strict=True))
            root = Path(depth.file).parents[2]
            scale = 0.001 if depth.stored_unit == "mm" else 1.0
            cells = [_frame_cell(by_index, i, depth.file) for i in frame_indices]
            out = [_decode_png(c, root, cv2.IMREAD_UNCHANGED).astype(np.float32).squeeze() * scale for c in cells]
        frames = np.stack(out).astype(np.float32)
    except read_errors() as err:
        raise EpisodeReadError(source.episode_index, depth.file, f"{type(err).__name__}: {_first_line(err)}") from err
    frames[~np.isfinite(frames) | (frames <= 0)] = 0.0
    # Image depth stored in millimetres without a recorded unit reads as metres a thousand times too far.
    warn_if_not_metres(frames, f"depth {depth.key}")
    if size is not None and tuple(frames.shape[1:]) != tuple(size):
        frames = np.stack([resize(f, size, cv2.INTER_NEAREST) for f in frames])
    return frames


def read_intrinsics(source: EpisodeSource, frame_indices: Sequence[int]) -> np.ndarray:
    """Per-frame intrinsics (N, 3, 3) float64 from the data parquet (row-major 9 floats per frame)."""
    if source.intrinsics_key is None:
        raise R2CError(f"camera {source.camera} has no intrinsics feature.")
    try:
        indices, cells = _read_parquet_column(source.data_file, source.intrinsics_key, source.episode_index)
        by_index = dict(zip(indices, cells, strict=True))
        out = []
        for i in frame_indices:
            cell = _frame_cell(by_index, i, source.data_file)
            try:
                k = np.asarray(cell, dtype=np.float64)
            except (TypeError, ValueError) as err:  # a cell that holds no numbers
                raise FrameDataError(f"frame {i} has intrinsics that are not numbers ({err})") from err
            if k.size != 9:
                raise FrameDataError(f"frame {i} has {k.size} intrinsics values, not 9")
            out.append(k.reshape(3, 3))
        return np.stack(out)
    except read_errors() as err:
        raise EpisodeReadError(
            source.episode_index, source.data_file, f"{type(err).__name__}: {_first_line(err)}"
        ) from err
