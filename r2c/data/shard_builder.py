"""Building one shard (one episode's pairs): what a build-pairs worker process runs.

Everything here is picklable or module-level so that it runs the same in-process and in a forkserver worker.
A pair's random numbers come only from (seed, episode, frame) and a fixed stream number, never from the worker
or the order of work, so the bytes of a shard do not depend on ``--workers``.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.data.degrade import AppendixConfig, Degradation, degrade_appendix, pair_rng
from r2c.data.degrade_geometric import GeometricConfig, degrade_geometric
from r2c.data.lerobot_source import (
    DECODE_BATCH,
    EpisodeReadError,
    EpisodeSource,
    read_depth,
    read_frames,
    read_intrinsics,
)
from r2c.data.pair_store import Pair, ShardWriter, shard_dir
from r2c.data.photometric import PhotometricConfig, apply_photometric
from r2c.data.references import ReferencePick
from r2c.runtime.reproject import scale_intrinsics

# RNG streams (the fourth seed word) kept apart so adding a draw in one place never shifts another.
STREAM_DEGRADE = 0
STREAM_SPLIT = 1
STREAM_CHOICE = 2
# 3 is STREAM_REFERENCE (r2c.data.references, where the reference choice is drawn).
STREAM_PHOTOMETRIC = 4


@dataclass(frozen=True)
class ShardTask:
    """One episode's work: picklable, sent to a worker process."""

    out: str
    shard: str
    split: str
    source: EpisodeSource
    frame_indices: tuple[int, ...]
    size: tuple[int, int] | None
    severity: tuple[float, float]
    seed: int
    degradation: str
    appendix: AppendixConfig
    provenance: dict[str, Any]
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    mix_geometric_share: float = 0.5
    native_size: tuple[int, int] | None = None  # the camera's stored (H, W): what the intrinsics refer to
    photometric: PhotometricConfig | None = None  # camera colour/sensor differences on the input's valid pixels
    references: tuple[ReferencePick, ...] | None = None  # one per frame of frame_indices, or None (no references)
    reference_sources: tuple[EpisodeSource, ...] = ()  # the episodes the references come from


# Worker process state ---------------------------------------------------------------------------------------
_progress_queue: Any = None


def init_worker(progress_queue: Any, parent_pid: int | None = None) -> None:
    """Worker start-up: one thread for each library (the workers are the parallelism), the progress queue, and
    a watchdog that ends the worker when the build process is gone (a ``kill -9`` of the build would otherwise
    leave forkserver workers finishing shards, or idling, on their own)."""
    global _progress_queue
    _progress_queue = progress_queue
    import cv2

    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # torch only comes in through LeRobot's decoder
        pass
    if parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="r2c-parent-watch").start()


def _watch_parent(parent_pid: int, interval_s: float = 0.5) -> None:
    while True:
        time.sleep(interval_s)
        try:
            os.kill(parent_pid, 0)  # signal 0: only checks that the process exists
        except ProcessLookupError:
            os._exit(1)  # a partial shard is rebuilt by the next run
        except PermissionError:  # exists, owned by someone else (the pid was reused): treat as gone
            os._exit(1)


def _report_progress(frames: int) -> None:
    if _progress_queue is not None and frames:
        _progress_queue.put(frames)


def _frames_with_geometry(
    task: ShardTask,
) -> Iterator[tuple[int, np.ndarray, np.ndarray | None, np.ndarray | None]]:
    """Yield (frame_index, rgb, depth or None, K or None) in frame order; depth and K (scaled to the output
    size) only when the task's degradation can use them. Read in the decoder's batches to bound memory."""
    source = task.source
    if task.degradation == "appendix":
        for frame_index, rgb in read_frames(source, task.frame_indices, task.size):
            yield frame_index, rgb, None, None
        return
    for start in range(0, len(task.frame_indices), DECODE_BATCH):
        batch = task.frame_indices[start : start + DECODE_BATCH]
        frames = list(read_frames(source, batch, task.size))
        out_size = frames[0][1].shape[:2]
        depths = read_depth(source, batch, out_size)
        ks = read_intrinsics(source, batch)
        native = task.native_size or out_size
        for (frame_index, rgb), depth, k in zip(frames, depths, ks, strict=True):
            yield frame_index, rgb, depth, scale_intrinsics(k, native, out_size)


def degrade_pair(
    task: ShardTask, frame_index: int, target: np.ndarray, depth: np.ndarray | None, k: np.ndarray | None
) -> Degradation:
    """The degradation of one pair, chosen and drawn from the pair's own RNG streams."""
    episode = task.source.episode_index
    rng = pair_rng(task.seed, episode, frame_index, STREAM_DEGRADE)
    use_geometric = task.degradation == "geometric"
    if task.degradation == "mix":
        choice = pair_rng(task.seed, episode, frame_index, STREAM_CHOICE)
        use_geometric = bool(choice.random() < task.mix_geometric_share)
    if use_geometric and depth is not None and k is not None:
        result = degrade_geometric(target, depth, k, rng, task.severity, task.geometric, task.appendix)
        if result is not None:
            return result
        fallback_rng = pair_rng(task.seed, episode, frame_index, STREAM_DEGRADE)
        result = degrade_appendix(target, fallback_rng, task.severity, task.appendix)
        result.params["fallback"] = "too little valid depth for the geometric degradation"
        return result
    return degrade_appendix(target, rng, task.severity, task.appendix)


def read_references(task: ShardTask) -> dict[tuple[int, int], np.ndarray]:
    """The reference frames of a shard, ``{(episode, frame): uint8 (H, W, 3)}`` at the task's output size.

    A reference episode that cannot be read gives no frames (its pairs are written without a reference and say
    why); the shard's own episode is what decides whether the shard is built or skipped.
    """
    if not task.references:
        return {}
    sources = {s.episode_index: s for s in task.reference_sources}
    wanted: dict[int, set[int]] = {}
    for pick in task.references:
        if pick.episode_index is not None and pick.frame_index is not None:
            wanted.setdefault(pick.episode_index, set()).add(pick.frame_index)
    frames: dict[tuple[int, int], np.ndarray] = {}
    for episode, indices in sorted(wanted.items()):
        try:
            for frame_index, rgb in read_frames(sources[episode], sorted(indices), task.size):
                frames[(episode, frame_index)] = rgb
        except EpisodeReadError:
            continue
    return frames


def _camera_effects(task: ShardTask, frame_index: int, result: Degradation) -> Degradation:
    """Photometric/sensor differences on the valid pixels of a damaged pair (clean pairs stay exact copies)."""
    if task.photometric is None or result.params.get("kind") == "clean":
        return result
    rng = pair_rng(task.seed, task.source.episode_index, frame_index, STREAM_PHOTOMETRIC)
    image, params = apply_photometric(result.image, ~result.mask, rng, task.photometric)
    return Degradation(image, result.mask, {**result.params, **params})


def build_shard(task: ShardTask, progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Build one episode's shard and return its manifest entry (name, count, episode_index, split).

    Reads the episode's frames, degrades each with its own RNG and writes the pairs, then the shard index.
    A partial shard left by a killed run is removed first. Raises EpisodeReadError when the episode cannot be
    read (the partial shard is removed then too).
    """
    report = progress or _report_progress
    cpu_started = time.process_time()
    out = Path(task.out)
    folder = shard_dir(out, task.shard)
    if folder.exists():
        shutil.rmtree(folder)
    writer = ShardWriter(out, task.shard)
    source = task.source
    pending = 0
    try:
        references = read_references(task)
        picks = dict(zip(task.frame_indices, task.references or (), strict=False))
        for frame_index, target, depth, k in _frames_with_geometry(task):
            result = _camera_effects(task, frame_index, degrade_pair(task, frame_index, target, depth, k))
            pick = picks.get(frame_index)
            reference = None if pick is None else references.get((pick.episode_index, pick.frame_index))
            ref_record = None if pick is None else pick.record()
            if ref_record is not None and reference is None and pick.kind != "none":
                ref_record.update(kind="none", error=f"episode {pick.episode_index} could not be read")
            if reference is not None and reference.shape != target.shape:
                reference = cv2.resize(reference, target.shape[1::-1], interpolation=cv2.INTER_AREA)
            meta = {
                "split": task.split,
                "episode_index": source.episode_index,
                "frame_index": int(frame_index),
                "timestamp": round(frame_index / source.fps, 6),
                "seed": task.seed,
                "rng": [task.seed, source.episode_index, int(frame_index)],
                **task.provenance,
                **result.params,
                **({"reference": ref_record} if ref_record is not None else {}),
            }
            writer.add(Pair(result.image, target, result.mask, meta, reference))
            pending += 1
            if pending >= 4:
                report(pending)
                pending = 0
        rows = writer.close()  # in the try: a shard whose index cannot be written (full disk) is removed too
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    report(pending)
    return {
        "name": task.shard,
        "count": len(rows),
        "episode_index": source.episode_index,
        "split": task.split,
        "cpu_s": time.process_time() - cpu_started,
    }
