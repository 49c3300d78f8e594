"""`r2c build-pairs --shift-set DIR` and `r2c build-pairs --sweep`: pair stores of real re-renders.

Two sources of posed RGB-D views of a static scene (:mod:`r2c.data.posed_views` makes each pair):

- **shift set** (``--shift-set DIR``, written by ``r2c libero shifts``): one store episode per scene (manifest
  order), one pair per shifted view of it (``frame_index`` = the view's position in the scene). Input: the
  shifted RGB-D re-rendered into the nominal camera; target: the nominal view; reference: one of the scene's
  reference frames (the same task at another initial state), a reference of a scene of another task, or none.
  Simulator depth is used as it is (``--depth-cleaning auto``).
- **sweep** (``--sweep`` with ``--root``/``--repo-id``): a LeRobot dataset whose camera moved over a static scene
  and recorded, per frame, depth (``observation.depth.<name>``), intrinsics (``observation.camera.<name>.
  intrinsics``, 9 floats, row-major K) and its pose (``observation.camera.<name>.pose``, 16 floats, row-major
  T_world_cam: OpenCV camera -> world, metres; the layout ``r2c libero record`` writes). Each sampled frame j is
  a target; its source is frame i = j +- gap of the same episode (gap drawn in ``--frame-gap LO HI``), and
  T_dst_src = inv(T_world_j) @ T_world_i. Real depth is cleaned first, as ``RestorePipeline(depth_cleaning=
  DepthCleanConfig())`` does (``--depth-cleaning auto``). The reference is the frame of another training
  episode of the same scene (same task text or ``--reference-groups`` group: another sweep of the workspace)
  whose camera pose is nearest to frame j's, when it lies within ``reference_tolerance``; an unrelated scene's
  nearest frame; or none.

Either way the store has the layout, meta fields, determinism and resumability of every pair store: whole
episodes (scenes) are split into train/val from the seed, a training pair's reference never comes from a
validation episode (nor, for a shift set, from an initial state of a validation scene of its task), every
random choice is a pure function of (seed, episode, frame), shards are written atomically and a rerun resumes.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.atomic import check_output_folder
from r2c.data import pair_store
from r2c.data.build_pairs import BuildReport, _check_out, _finish, shard_done_handler, shard_name, split_episodes
from r2c.data.build_runner import pool_context, run_tasks
from r2c.data.degrade import pair_rng
from r2c.data.lerobot_source import (
    DECODE_BATCH,
    EpisodeReadError,
    EpisodeSource,
    _read_parquet_column,
    open_source,
    read_depth,
    read_errors,
    read_frames,
    read_intrinsics,
    resize,
    sample_frame_indices,
)
from r2c.data.pair_store import Pair, ShardWriter, shard_complete, shard_dir
from r2c.data.posed_views import (
    check_pose_row,
    pipeline_rerender_settings,
    pose_distance,
    posed_pair_params,
    relative_pose,
    rerender_view,
    valid_depth_share,
)
from r2c.data.references import KINDS, ReferenceConfig
from r2c.data.references import config_record as reference_record
from r2c.errors import R2CError
from r2c.runtime.depth_clean import DepthCleanConfig
from r2c.runtime.reproject import scale_intrinsics

STREAM_POSED_REFERENCE = 3  # the reference choice (as r2c.data.references)
STREAM_POSED_GAP = 5  # a sweep pair's source frame
DEPTH_CLEANINGS = ("auto", "on", "off")
POSED_SOURCES = ("shift-set", "sweep")


@dataclass(frozen=True)
class PosedConfig:
    """Arguments of a posed-view build (the CLI flags, same names).

    source: "shift-set" (``shift_set`` is the set folder) or "sweep" (``repo_id``/``root`` name the dataset).
    size: (H, W) output size in pixels, None = native. frame_gap: (lo, hi) frames between a sweep pair's source
    and target. depth_cleaning: "auto" (sweeps on, shift sets off), "on" or "off". reference_tolerance: (metres,
    degrees) a sweep reference's camera may be off the target's and still count as the same view.
    """

    out: Path
    source: str = "shift-set"
    shift_set: Path | None = None
    repo_id: str | None = None
    root: str | None = None
    camera: str | None = None
    stride: int = 1
    max_frames: int | None = None
    size: tuple[int, int] | None = None
    val_fraction: float = 0.1
    seed: int = 0
    workers: int = 1
    on_error: str = "fail"
    frame_gap: tuple[int, int] = (5, 30)
    depth_cleaning: str = "auto"
    references: ReferenceConfig = field(default_factory=ReferenceConfig)
    reference_groups: dict[int, str] | None = None
    reference_tolerance: tuple[float, float] = (0.05, 5.0)
    preview_pairs: int = 6
    progress: bool = True

    def validate(self) -> None:
        """Raise R2CError (one sentence) for values no build can use."""
        if self.source not in POSED_SOURCES:
            raise R2CError(f"the posed-view source is one of {', '.join(POSED_SOURCES)}, got {self.source}.")
        if self.stride < 1 or (self.max_frames is not None and self.max_frames < 1):
            raise R2CError("--stride and --max-frames must be at least 1.")
        if self.size is not None and (len(self.size) != 2 or min(self.size) < 8 or max(self.size) > 8192):
            raise R2CError(f"--size takes H W between 8 and 8192 pixels, got {' '.join(map(str, self.size))}.")
        if not 0.0 <= self.val_fraction < 1.0:
            raise R2CError(f"--val-fraction must lie in [0, 1), got {self.val_fraction:g}.")
        if self.workers < 1:
            raise R2CError(f"--workers must be at least 1, got {self.workers}.")
        if self.on_error not in ("fail", "skip"):
            raise R2CError(f"--on-error takes fail or skip, got {self.on_error}.")
        lo, hi = self.frame_gap
        if not 1 <= lo <= hi:
            raise R2CError(f"--frame-gap takes LO HI with 1 <= LO <= HI frames, got {lo} {hi}.")
        if self.depth_cleaning not in DEPTH_CLEANINGS:
            raise R2CError(f"--depth-cleaning takes one of {', '.join(DEPTH_CLEANINGS)}, got {self.depth_cleaning}.")
        try:
            self.references.validate()
        except ValueError as err:
            raise R2CError(f"invalid build setting: {err}.") from None

    def cleaning(self) -> DepthCleanConfig | None:
        """The depth cleaning the re-render gets: the runtime's defaults for real depth, None for simulator depth."""
        on = self.depth_cleaning == "on" or (self.depth_cleaning == "auto" and self.source == "sweep")
        return DepthCleanConfig() if on else None


@dataclass(frozen=True)
class PosedReference:
    """A posed-view pair's reference: ``kind`` among KINDS, where it comes from, and the kind drawn
    (``requested``). Shift sets: ``scene`` and ``index`` (into the scene's references); sweeps: ``episode_index``,
    ``frame_index`` and how far its camera is from the target's (``pose_offset`` [m, deg])."""

    kind: str
    requested: str
    scene: str | None = None
    index: int | None = None
    episode_index: int | None = None
    frame_index: int | None = None
    pose_offset: tuple[float, float] | None = None
    reason: str | None = None

    def record(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, "requested": self.requested}
        for name in ("scene", "index", "episode_index", "frame_index", "reason"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        if self.pose_offset is not None:
            out["pose_offset"] = [round(v, 6) for v in self.pose_offset]
        return out


def _draw_kind(seed: int, episode: int, frame: int, config: ReferenceConfig) -> tuple[np.random.Generator, str]:
    rng = pair_rng(seed, episode, frame, STREAM_POSED_REFERENCE)
    u = float(rng.random())
    kind = "same-scene" if u < config.same_scene else "unrelated" if u < config.same_scene + config.unrelated \
        else "none"
    return rng, kind


# Shift sets ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ShiftSetTask:
    """One scene of a shift set: its shard (picklable, sent to a worker)."""

    out: str
    shard: str
    split: str
    set_root: str
    scene: str
    episode_index: int
    items: tuple[str, ...]  # item ids, in the scene's manifest order
    frame_indices: tuple[int, ...]  # their positions (the pairs' frame_index)
    size: tuple[int, int] | None
    seed: int
    provenance: dict[str, Any]
    references: tuple[PosedReference, ...] | None
    depth_cleaning: DepthCleanConfig | None


def _shift_set_identity(root: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(manifest, provenance) of a shift set; refuses a folder that is not one, or one without depth."""
    from r2c.evaluation.shiftset import ShiftSet

    if not root.exists():
        raise R2CError(f"shift set {root} does not exist.")
    shifts = ShiftSet(root)  # refuses a folder without a valid manifest, in one sentence
    for item in shifts.items:
        depth = root / "scenes" / item["scene"] / f"{item['id']}_depth.png"
        if not depth.is_file():
            raise R2CError(
                f"shift set {root} has no depth for view {item['scene']}/{item['id']} ({depth.name} is missing): "
                "posed-view pairs re-render a shifted RGB-D view; remake the set with r2c libero shifts."
            )
    digest = hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest()[:16]
    provenance = {
        "repo_id": f"shiftset/{root.name}", "root": str(root), "revision": digest, "camera": "agentview",
        "codebase_version": None, "fps": None, "total_episodes": len(shifts.scenes),
        "total_frames": len(shifts.items),
    }  # fmt: skip
    return shifts.manifest, provenance


def _task_key(scene: dict[str, Any]) -> tuple[Any, Any]:
    return scene.get("suite"), scene.get("task_index")


def plan_shift_set_references(
    manifest: dict[str, Any], splits: dict[int, str], seed: int, config: ReferenceConfig
) -> dict[tuple[int, int], PosedReference]:
    """The reference of every pair ``(episode, frame)`` of a shift set (episode = scene position in the
    manifest, frame = the view's position in its scene).

    Only training scenes give references, and none whose (suite, task, initial state) is a validation scene:
    same-scene = one of the scene's own reference frames; unrelated = a reference frame of a training scene of
    another (suite, task); the drawn kind falls back (same-scene -> unrelated -> none) as in
    :func:`r2c.data.references.draw_reference`.
    """
    scenes = manifest["scenes"]
    val_states = {(*_task_key(s), s.get("init_state")) for e, s in enumerate(scenes) if splits[e] == "val"}

    def usable(scene: dict[str, Any]) -> list[int]:
        refs = scene.get("references") or []
        return [k for k, r in enumerate(refs) if (*_task_key(scene), r.get("init_state")) not in val_states]

    train = [e for e in range(len(scenes)) if splits[e] == "train" and usable(scenes[e])]
    by_scene: dict[str, list[str]] = {}
    for item in manifest["items"]:
        by_scene.setdefault(item["scene"], []).append(item["id"])
    picks: dict[tuple[int, int], PosedReference] = {}
    for episode, scene in enumerate(scenes):
        own = usable(scene)
        others = [e for e in train if _task_key(scenes[e]) != _task_key(scene)]
        for frame in range(len(by_scene.get(scene["id"], []))):
            rng, requested = _draw_kind(seed, episode, frame, config)
            kind = requested
            if kind == "same-scene" and not own:
                kind = "unrelated"
            if kind == "unrelated" and not others:
                kind = "none"
            if kind == "none":
                picks[(episode, frame)] = PosedReference("none", requested)
            elif kind == "same-scene":
                picks[(episode, frame)] = PosedReference(kind, requested, scene["id"], own[int(rng.integers(len(own)))])
            else:
                other = scenes[others[int(rng.integers(len(others)))]]
                pool = usable(other)
                index = pool[int(rng.integers(len(pool)))]
                picks[(episode, frame)] = PosedReference(kind, requested, other["id"], index)
    return picks


def build_shift_set_shard(task: ShiftSetTask, progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Build one scene's shard of posed-view pairs; returns its manifest entry. A partial shard left by a
    killed run is removed first. Raises R2CError on a view without valid depth (one sentence naming it)."""
    from r2c.data.shard_builder import _report_progress
    from r2c.evaluation.shiftset import ShiftSet

    report = progress or _report_progress
    cpu_started = time.process_time()
    out = Path(task.out)
    folder = shard_dir(out, task.shard)
    if folder.exists():
        shutil.rmtree(folder)
    writer = ShardWriter(out, task.shard)
    shifts = ShiftSet(task.set_root)
    index = {(it["scene"], it["id"]): i for i, it in enumerate(shifts.items)}
    native = shifts.size
    size = task.size or native
    try:
        for n, (item_id, frame_index) in enumerate(zip(task.items, task.frame_indices, strict=True)):
            view = shifts[index[(task.scene, item_id)]]
            if valid_depth_share(view.depth) == 0:
                raise R2CError(
                    f"shift-set view {task.scene}/{item_id} has no valid depth (every pixel is 0, NaN or infinite), "
                    "so it cannot be re-rendered; remake the set or remove the view from its manifest."
                )
            rgb, depth = resize(view.shifted_rgb, size), resize(view.depth, size, cv2.INTER_NEAREST)
            k_src, k_dst = scale_intrinsics(view.K_src, native, size), scale_intrinsics(view.K_dst, native, size)
            rendered = rerender_view(rgb, depth, k_src, k_dst, view.T_dst_src, size, task.depth_cleaning)
            target = resize(view.nominal_rgb, size)
            pick = task.references[n] if task.references else None
            reference = None
            if pick is not None and pick.kind != "none":
                assert pick.scene is not None and pick.index is not None
                reference = resize(shifts.references(pick.scene)[pick.index], size)
            meta = {
                "split": task.split,
                "episode_index": task.episode_index,
                "frame_index": int(frame_index),
                "timestamp": 0.0,
                "seed": task.seed,
                "rng": [task.seed, task.episode_index, int(frame_index)],
                **task.provenance,
                **posed_pair_params(
                    rendered, view.T_dst_src, task.depth_cleaning, source="shift-set", scene=task.scene, view=item_id,
                    family=view.family, displacement_m=round(view.displacement, 6),
                ),
                **({"reference": pick.record()} if pick is not None else {}),
            }
            writer.add(Pair(rendered.image, target, ~rendered.valid, meta, reference))
            report(1)
        rows = writer.close()
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return {"name": task.shard, "count": len(rows), "episode_index": task.episode_index, "split": task.split,
            "cpu_s": time.process_time() - cpu_started}  # fmt: skip



# Sweeps ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepTask:
    """One episode of a sweep dataset: its shard (picklable, sent to a worker)."""

    out: str
    shard: str
    split: str
    source: EpisodeSource
    frame_indices: tuple[int, ...]  # targets j
    source_frames: tuple[int, ...]  # their source frames i
    poses: dict[int, tuple[float, ...]]  # row-major T_world_cam of every frame used
    size: tuple[int, int] | None
    native_size: tuple[int, int]
    seed: int
    provenance: dict[str, Any]
    references: tuple[PosedReference, ...] | None
    reference_sources: tuple[EpisodeSource, ...]
    depth_cleaning: DepthCleanConfig | None


def pose_key_for(camera: str) -> str:
    """The per-frame pose feature of ``camera``: ``observation.camera.<name>.pose``."""
    return f"observation.camera.{camera.rsplit('.', 1)[-1]}.pose"


def read_episode_poses(source: EpisodeSource, key: str) -> dict[int, np.ndarray]:
    """``{frame_index: float64 (4, 4) T_world_cam}`` of the episode's frames whose pose is finite (a tracker
    that lost the board or markers writes NaN: those frames are not used)."""
    try:
        indices, cells = _read_parquet_column(source.data_file, key, source.episode_index)
    except read_errors() as err:
        raise EpisodeReadError(source.episode_index, source.data_file, f"{type(err).__name__}: {err}") from err
    poses = {}
    for index, cell in zip(indices, cells, strict=True):
        pose = check_pose_row(cell, f"frame {index} of episode {source.episode_index}") if cell is not None else None
        if pose is not None and np.all(np.isfinite(pose)):
            poses[int(index)] = pose
    return poses


def source_frame(seed: int, episode: int, frame: int, length: int, gap: tuple[int, int], posed: set[int]) -> int | None:
    """The source frame i of target frame j = ``frame``: j +- a gap drawn uniformly in [lo, hi] frames (sign
    drawn too), the other sign when that leaves the episode, then the nearest posed frame on that side; None
    when the episode has no other posed frame."""
    rng = pair_rng(seed, episode, frame, STREAM_POSED_GAP)
    step = int(rng.integers(gap[0], gap[1] + 1))
    sign = 1 if rng.random() < 0.5 else -1
    for s in (sign, -sign):
        wanted = frame + s * step
        if 0 <= wanted < length:
            candidates = [i for i in posed if i != frame and (i - frame) * s > 0]
            if candidates:
                return min(candidates, key=lambda i: (abs(i - wanted), i))
    others = sorted(i for i in posed if i != frame)
    return min(others, key=lambda i: (abs(i - frame), i)) if others else None


def nearest_pose_frame(target: np.ndarray, poses: dict[int, np.ndarray]) -> tuple[int, float, float]:
    """(frame, metres, degrees) of the pose in ``poses`` nearest to ``target`` (centre distance + 0.01 m per
    degree; ties to the lower frame)."""
    best: tuple[float, int, float, float] | None = None
    for frame in sorted(poses):
        metres, degrees = pose_distance(target, poses[frame])
        score = metres + 0.01 * degrees
        if best is None or score < best[0]:
            best = (score, frame, metres, degrees)
    assert best is not None
    return best[1], best[2], best[3]


def plan_sweep_reference(
    seed: int, episode: int, frame: int, target_pose: np.ndarray, scenes: dict[int, str], train: Sequence[int],
    poses: dict[int, dict[int, np.ndarray]], config: ReferenceConfig, tolerance: tuple[float, float],
) -> PosedReference:
    """The reference of sweep pair (episode, frame): a training episode of the same scene (other than its own)
    drawn at random, its frame whose pose is nearest to ``target_pose``, kept when within ``tolerance`` (m, deg)
    (else kind none, with the reason); unrelated: a training episode of another scene, nearest frame, no
    tolerance; none. Kinds fall back as in :func:`r2c.data.references.draw_reference`."""
    rng, requested = _draw_kind(seed, episode, frame, config)
    same = [e for e in train if e != episode and scenes.get(e) == scenes.get(episode) and poses.get(e)]
    other = [e for e in train if scenes.get(e) != scenes.get(episode) and poses.get(e)]
    kind = requested
    if kind == "same-scene" and not same:
        kind = "unrelated"
    if kind == "unrelated" and not other:
        kind = "none"
    if kind == "none":
        return PosedReference("none", requested)
    pool = same if kind == "same-scene" else other
    ref_episode = pool[int(rng.integers(len(pool)))]
    ref_frame, metres, degrees = nearest_pose_frame(target_pose, poses[ref_episode])
    if kind == "same-scene" and (metres > tolerance[0] or degrees > tolerance[1]):
        return PosedReference("none", requested, episode_index=ref_episode, frame_index=ref_frame,
                              pose_offset=(metres, degrees),
                              reason=f"no frame of episode {ref_episode} within {tolerance[0]:g} m and "
                                     f"{tolerance[1]:g} deg of the target camera")  # fmt: skip
    return PosedReference(kind, requested, episode_index=ref_episode, frame_index=ref_frame,
                          pose_offset=(metres, degrees))  # fmt: skip


def build_sweep_shard(task: SweepTask, progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Build one sweep episode's shard of posed-view pairs (frame i re-rendered into frame j's camera); returns
    its manifest entry. Raises EpisodeReadError when the episode cannot be read or a source frame has no valid
    depth (named, with the file)."""
    from r2c.data.shard_builder import _report_progress

    report = progress or _report_progress
    cpu_started = time.process_time()
    out = Path(task.out)
    folder = shard_dir(out, task.shard)
    if folder.exists():
        shutil.rmtree(folder)
    writer = ShardWriter(out, task.shard)
    source = task.source
    try:
        ref_images: dict[tuple[int, int], np.ndarray] = {}
        ref_sources = {s.episode_index: s for s in task.reference_sources}
        wanted: dict[int, set[int]] = {}
        for pick in task.references or ():
            if pick.kind != "none" and pick.episode_index is not None and pick.frame_index is not None:
                wanted.setdefault(pick.episode_index, set()).add(pick.frame_index)
        for episode, frames in sorted(wanted.items()):
            for frame, rgb in read_frames(ref_sources[episode], sorted(frames), task.size):
                ref_images[(episode, frame)] = rgb
        pairs = list(zip(task.frame_indices, task.source_frames, strict=True))
        for start in range(0, len(pairs), DECODE_BATCH // 2):
            batch = pairs[start : start + DECODE_BATCH // 2]
            needed = sorted({f for pair in batch for f in pair})
            rgbs = dict(read_frames(source, needed, task.size))
            out_size = next(iter(rgbs.values())).shape[:2]
            srcs = sorted({i for _, i in batch})
            depths = dict(zip(srcs, read_depth(source, srcs, out_size), strict=True))
            ks = {f: scale_intrinsics(k, task.native_size, out_size)
                  for f, k in zip(needed, read_intrinsics(source, needed), strict=True)}  # fmt: skip
            for n, (j, i) in enumerate(batch, start):
                if valid_depth_share(depths[i]) == 0:
                    file = source.depth.file if source.depth is not None else source.data_file
                    raise EpisodeReadError(source.episode_index, file, f"frame {i} has no valid depth (every pixel "
                                           "is 0, NaN or infinite)")  # fmt: skip
                T = relative_pose(np.reshape(task.poses[i], (4, 4)), np.reshape(task.poses[j], (4, 4)))
                rendered = rerender_view(rgbs[i], depths[i], ks[i], ks[j], T, out_size, task.depth_cleaning)
                pick = task.references[n] if task.references else None
                reference = None
                if pick is not None and pick.kind != "none":
                    reference = ref_images[(pick.episode_index, pick.frame_index)]
                    if reference.shape != rgbs[j].shape:
                        reference = resize(reference, out_size)
                meta = {
                    "split": task.split,
                    "episode_index": source.episode_index,
                    "frame_index": int(j),
                    "timestamp": round(j / source.fps, 6),
                    "seed": task.seed,
                    "rng": [task.seed, source.episode_index, int(j)],
                    **task.provenance,
                    **posed_pair_params(rendered, T, task.depth_cleaning, source="sweep", source_frame_index=int(i)),
                    **({"reference": pick.record()} if pick is not None else {}),
                }
                writer.add(Pair(rendered.image, rgbs[j], ~rendered.valid, meta, reference))
                report(1)
        rows = writer.close()
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return {"name": task.shard, "count": len(rows), "episode_index": source.episode_index, "split": task.split,
            "cpu_s": time.process_time() - cpu_started}  # fmt: skip


# The build -------------------------------------------------------------------------------------------------
def _identity(config: PosedConfig, provenance: dict[str, Any]) -> dict[str, Any]:
    """The arguments and source facts that decide the store's bytes (not workers or on-error)."""
    return {
        "format": pair_store.FORMAT,
        "format_version": pair_store.FORMAT_VERSION,
        "source_kind": config.source,
        "dataset": {
            k: provenance.get(k)
            for k in ("repo_id", "revision", "codebase_version", "camera", "fps", "total_episodes", "total_frames")
        },
        "stride": config.stride if config.source == "sweep" else None,
        "max_frames": config.max_frames if config.source == "sweep" else None,
        "frame_gap": list(config.frame_gap) if config.source == "sweep" else None,
        "size": list(config.size) if config.size else None,
        "val_fraction": config.val_fraction,
        "seed": config.seed,
        "degradation": "posed-view",
        "rerender": dict(pipeline_rerender_settings()),
        "depth_cleaning": None if config.cleaning() is None else _clean_record(config.cleaning()),
        "references": reference_record(config.references),
        "reference_pool": "train",
        "reference_tolerance": list(config.reference_tolerance) if config.source == "sweep" else None,
        "reference_groups": None if config.reference_groups is None else {
            str(k): v for k, v in sorted(config.reference_groups.items())
        },
    }


def _clean_record(clean: DepthCleanConfig | None) -> dict[str, Any] | None:
    return None if clean is None else asdict(clean)


def build_posed_pairs(config: PosedConfig) -> BuildReport:
    """Build (or finish) the posed-view pair store ``config.out``. Returns a report of this run; raises R2CError
    (one sentence) for bad arguments or input: a missing path, a shift set without depth, an unknown camera, a
    camera without depth, intrinsics or poses, a view or episode without valid depth (``--on-error skip``
    leaves such sweep episodes out)."""
    config.validate()
    started = time.perf_counter()
    out = Path(config.out).expanduser().resolve()
    check_output_folder(out)
    if config.workers > 1:
        pool_context(start=True)
    if config.source == "shift-set":
        if config.shift_set is None:
            raise R2CError("give the shift set with --shift-set DIR.")
        tasks, splits, provenance, finish_episodes = _plan_shift_set(config, out)
        builder: Callable[..., dict] = build_shift_set_shard
    else:
        tasks, splits, provenance, finish_episodes = _plan_sweep(config, out)
        builder = build_sweep_shard
    identity = _identity(config, provenance)
    _check_out(out, identity)
    report = BuildReport(out=out)
    todo = []
    for task in tasks:
        if shard_complete(out, task.shard):
            report.reused.append(task.shard)
        else:
            todo.append(task)

    on_done = shard_done_handler(out, report, config.on_error, "such episodes")

    report.startup_seconds, report.work_seconds = run_tasks(todo, config.workers, config.progress, on_done, builder)
    _finish(out, finish_episodes, splits, identity, provenance, config, report)  # type: ignore[arg-type]
    report.seconds = time.perf_counter() - started
    return report


def _plan_shift_set(
    config: PosedConfig, out: Path
) -> tuple[list[ShiftSetTask], dict[int, str], dict[str, Any], list[int]]:
    """The shards of a shift set (one per scene with views), the split, the provenance and the episodes."""
    assert config.shift_set is not None
    root = Path(config.shift_set).expanduser().resolve()
    manifest, provenance = _shift_set_identity(root)
    scenes = manifest["scenes"]
    episodes = list(range(len(scenes)))
    splits = split_episodes(episodes, config.val_fraction, config.seed)
    picks = plan_shift_set_references(manifest, splits, config.seed, config.references) if config.references.enabled \
        else None
    by_scene: dict[str, list[str]] = {}
    for item in manifest["items"]:
        by_scene.setdefault(item["scene"], []).append(item["id"])
    pair_provenance = {k: provenance[k] for k in ("repo_id", "revision", "camera")}
    tasks = []
    for episode, scene in enumerate(scenes):
        items = by_scene.get(scene["id"], [])
        if not items:
            continue
        frames = tuple(range(len(items)))
        tasks.append(ShiftSetTask(
            out=str(out), shard=shard_name(episode), split=splits[episode], set_root=str(root), scene=scene["id"],
            episode_index=episode, items=tuple(items), frame_indices=frames,
            size=tuple(config.size) if config.size else None, seed=config.seed, provenance=pair_provenance,
            references=None if picks is None else tuple(picks[(episode, f)] for f in frames),
            depth_cleaning=config.cleaning(),
        ))  # fmt: skip
    return tasks, splits, provenance, [t.episode_index for t in tasks]


def _plan_sweep(config: PosedConfig, out: Path) -> tuple[list[SweepTask], dict[int, str], dict[str, Any], list[int]]:
    """The shards of a sweep dataset (one per episode with posed frames), the split, the provenance and the
    episodes; refuses a camera without depth, intrinsics or poses."""
    if config.repo_id is None and config.root is None:
        raise R2CError("--sweep needs the dataset: give --root PATH or --repo-id ID.")
    source = open_source(config.repo_id, config.root)
    camera = source.resolve_camera(config.camera)
    name = camera.key.rsplit(".", 1)[-1]
    depth_key, k_key = source.depth_for(camera.key), source.intrinsics_for(camera.key)
    pose_key = pose_key_for(camera.key)
    pose_feature = source.meta.features.get(pose_key)
    lacking = [what for what, ok in (
        ("depth (observation.depth." + name + ")", depth_key is not None),
        ("intrinsics (observation.camera." + name + ".intrinsics, 9 floats)", k_key is not None),
        ("poses (" + pose_key + ", 16 floats: row-major T_world_cam)",
         pose_feature is not None and int(np.prod(pose_feature["shape"])) == 16),
    ) if not ok]  # fmt: skip
    if lacking:
        raise R2CError(
            f"--sweep needs per-frame depth, intrinsics and a camera pose for camera {camera.key}, and this dataset "
            f"has no {' and no '.join(lacking)}; record the poses with a ChArUco board or PoseTracker."
        )
    provenance = source.provenance(camera.key)
    episodes = [e for e in source.episode_indices if source.episode_length(e) > 0]
    splits = split_episodes(source.episode_indices, config.val_fraction, config.seed)
    sources = {e: source.episode_source(e, camera, with_depth=True) for e in episodes}
    poses = {e: read_episode_poses(sources[e], pose_key) for e in episodes}
    if not any(poses.values()):
        raise R2CError(f"the poses of camera {camera.key} ({pose_key}) are missing (NaN) in every frame of the "
                       "dataset; record them with a ChArUco board or PoseTracker.")  # fmt: skip
    if config.reference_groups is not None:
        unknown = sorted(set(config.reference_groups) - set(episodes))
        if unknown:
            raise R2CError(f"--reference-groups names episode {unknown[0]}, which the dataset does not have.")
        scenes = dict(config.reference_groups)
    else:
        scenes = {e: source.episode_task(e) for e in episodes}
    train = [e for e in episodes if splits[e] == "train"]
    pair_provenance = {k: provenance[k] for k in ("repo_id", "revision", "camera")}
    tasks = []
    for episode in episodes:
        posed = set(poses[episode])
        frames, srcs, picks = [], [], []
        length = source.episode_length(episode)
        for j in sample_frame_indices(length, config.stride, config.max_frames):
            if j not in posed:
                continue
            i = source_frame(config.seed, episode, j, length, config.frame_gap, posed)
            if i is None:
                continue
            frames.append(j)
            srcs.append(i)
            if config.references.enabled:
                picks.append(plan_sweep_reference(config.seed, episode, j, poses[episode][j], scenes, train, poses,
                                                  config.references, config.reference_tolerance))  # fmt: skip
        if not frames:
            continue
        used = set(frames) | set(srcs)
        ref_episodes = sorted({p.episode_index for p in picks if p.kind != "none" and p.episode_index is not None})
        tasks.append(SweepTask(
            out=str(out), shard=shard_name(episode), split=splits[episode], source=sources[episode],
            frame_indices=tuple(frames), source_frames=tuple(srcs),
            poses={f: tuple(float(v) for v in poses[episode][f].reshape(-1)) for f in sorted(used)},
            size=tuple(config.size) if config.size else None, native_size=(int(camera.shape[0]), int(camera.shape[1])),
            seed=config.seed, provenance=pair_provenance,
            references=tuple(picks) if config.references.enabled else None,
            reference_sources=tuple(sources[e] for e in ref_episodes), depth_cleaning=config.cleaning(),
        ))  # fmt: skip
    if not tasks:
        raise R2CError(f"no pairs can be made: no episode of the dataset has two frames with a camera pose "
                       f"({pose_key}).")  # fmt: skip
    source.ensure_local([t.source for t in tasks])
    return tasks, splits, provenance, [t.source.episode_index for t in tasks]


__all__ = ["KINDS", "PosedConfig", "build_posed_pairs", "plan_shift_set_references", "source_frame"]
