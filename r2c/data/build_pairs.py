"""`r2c build-pairs`: LeRobot demonstration frames -> a pair store of degraded inputs, targets and masks.

How a build runs:

1. plan (main process): open the dataset, choose the camera, sample each episode's frames, split whole episodes
   into train/val from the seed, and keep the episodes of this machine's slice (``--num-shards/--shard-index``);
2. build (:mod:`r2c.data.shard_builder`, run by :mod:`r2c.data.build_runner`): one shard per episode, written
   by one worker process (``--workers``); a shard whose ``pairs.json`` exists is complete and skipped, a
   partial one is deleted and rebuilt. Each pair's RNG is a function of (seed, episode, frame) only, so the
   bytes do not depend on the worker count or order;
3. finish: whichever run finds every episode of the dataset done (built or skipped) writes ``skipped.json``,
   ``preview.png`` and, last, ``manifest.json``, the marker of a complete store.

``DIR/build.json`` holds the arguments that decide the store's content; a rerun (or another machine of the same
job array) with different ones is refused, so a store is never a mix of two builds.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_bytes, atomic_write_json, check_output_folder
from r2c.data import pair_store
from r2c.data.build_runner import pool_context, run_tasks
from r2c.data.degrade import AppendixConfig, config_record
from r2c.data.degrade_geometric import GeometricConfig
from r2c.data.degrade_geometric import config_record as geometric_record
from r2c.data.empty_split import empty_split_reason
from r2c.data.lerobot_source import EpisodeReadError, open_source, sample_frame_indices
from r2c.data.pair_store import read_png, read_shard_index, shard_complete, shard_dir
from r2c.data.photometric import PhotometricConfig
from r2c.data.photometric import config_record as photometric_record
from r2c.data.preview import pick_evenly, preview_grid
from r2c.data.references import ReferenceConfig, draw_reference
from r2c.data.references import config_record as reference_record
from r2c.data.shard_builder import STREAM_SPLIT, ShardTask
from r2c.errors import R2CError

BUILD_FILE = "build.json"
SKIPPED_FILE = "skipped.json"
PREVIEW_FILE = "preview.png"
SKIP_DIR = "skips"  # one marker per skipped episode, so machines of a job array can merge their skips
# "auto" resolves to "mix" where the camera has depth and intrinsics and to "appendix" elsewhere: on our
# development shift set r2c-fast trained on appendix pairs alone lost to Telea by 1.9 dB, on mix pairs it won.
DEGRADATIONS = ("auto", "appendix", "geometric", "mix")


@dataclass(frozen=True)
class BuildConfig:
    """Arguments of one build-pairs run (the CLI flags, same names)."""

    out: Path
    repo_id: str | None = None
    root: str | None = None
    camera: str | None = None
    stride: int = 1
    max_frames: int | None = None
    size: tuple[int, int] | None = None
    severity: tuple[float, float] = (0.1, 1.0)
    val_fraction: float = 0.1
    seed: int = 0
    workers: int = 1
    on_error: str = "fail"
    num_shards: int = 1
    shard_index: int = 0
    degradation: str = "auto"
    appendix: AppendixConfig = field(default_factory=AppendixConfig)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    mix_geometric_share: float = 0.5  # with degradation="mix": probability that a pair is geometric
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)
    references: ReferenceConfig = field(default_factory=ReferenceConfig)
    # Scene label per episode for same-scene references (None: the episode's task in the LeRobot metadata).
    reference_groups: dict[int, str] | None = None
    preview_pairs: int = 6
    progress: bool = True

    def validate(self) -> None:
        """Raise R2CError (one sentence) for values no build can use."""
        if self.stride < 1:
            raise R2CError(f"--stride must be at least 1, got {self.stride}.")
        if self.max_frames is not None and self.max_frames < 1:
            raise R2CError(f"--max-frames must be at least 1, got {self.max_frames}.")
        if self.size is not None and (len(self.size) != 2 or min(self.size) < 8 or max(self.size) > 8192):
            raise R2CError(f"--size takes H W between 8 and 8192 pixels, got {' '.join(map(str, self.size))}.")
        lo, hi = self.severity
        if not (0.0 <= lo <= hi <= 1.0):
            raise R2CError(f"--severity takes LO HI with 0 <= LO <= HI <= 1, got {lo:g} {hi:g}.")
        if not 0.0 <= self.val_fraction < 1.0:
            raise R2CError(f"--val-fraction must lie in [0, 1), got {self.val_fraction:g}.")
        if self.workers < 1:
            raise R2CError(f"--workers must be at least 1, got {self.workers}.")
        if self.on_error not in ("fail", "skip"):
            raise R2CError(f"--on-error takes fail or skip, got {self.on_error}.")
        if self.num_shards < 1 or not 0 <= self.shard_index < self.num_shards:
            raise R2CError(f"--shard-index must lie in [0, --num-shards), got {self.shard_index} of {self.num_shards}.")
        if not 0.0 <= self.geometric.view_shading <= 1.0:
            raise R2CError(f"--view-shading must lie in [0, 1], got {self.geometric.view_shading:g}.")
        if self.degradation not in DEGRADATIONS:
            raise R2CError(f"--degradation takes one of {', '.join(DEGRADATIONS)}, got {self.degradation}.")
        try:
            self.photometric.validate()
            self.references.validate()
        except ValueError as err:
            raise R2CError(f"invalid build setting: {err}.") from None


@dataclass
class BuildReport:
    """What a run did. ``complete`` is True when the store's manifest exists after the run."""

    out: Path
    built: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    skipped: list[dict[str, Any]] = field(default_factory=list)
    frames: int = 0
    seconds: float = 0.0  # the whole run, dataset opening included
    startup_seconds: float = 0.0  # starting worker processes
    work_seconds: float = 0.0  # building shards once the workers run
    cpu_seconds: float = 0.0  # CPU time of the shard builds, summed over workers (insensitive to other load)
    complete: bool = False
    num_pairs: int = 0
    missing_episodes: int = 0

    @property
    def frames_per_s(self) -> float:
        """Build throughput: frames per second of work (worker start-up and dataset opening excluded)."""
        return self.frames / self.work_seconds if self.work_seconds > 0 else 0.0


def shard_name(episode_index: int) -> str:
    return f"episode_{episode_index:06d}"


def split_episodes(episodes: Sequence[int], val_fraction: float, seed: int) -> dict[int, str]:
    """Assign whole episodes to "train" or "val": a seeded permutation, the first ``round(f * n)`` go to val
    (at least one when f > 0 and there are two or more episodes, never all)."""
    episodes = sorted(int(e) for e in episodes)
    n = len(episodes)
    n_val = round(val_fraction * n)
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    order = np.random.default_rng([int(seed), 0, 0, STREAM_SPLIT]).permutation(n)
    val = {episodes[i] for i in order[:n_val]}
    return {e: ("val" if e in val else "train") for e in episodes}


def slice_episodes(episodes: Sequence[int], num_shards: int, shard_index: int) -> list[int]:
    """This machine's episodes of a job array: every ``num_shards``-th of the sorted list, from ``shard_index``."""
    return sorted(int(e) for e in episodes)[shard_index::num_shards]


def _identity(config: BuildConfig, provenance: dict[str, Any]) -> dict[str, Any]:
    """The arguments and dataset facts that decide the store's bytes (not workers, slice or on-error)."""
    return {
        "format": pair_store.FORMAT,
        "format_version": pair_store.FORMAT_VERSION,
        "dataset": {
            k: provenance[k] for k in ("repo_id", "codebase_version", "camera", "fps", "total_episodes", "total_frames")
        },
        "stride": config.stride,
        "max_frames": config.max_frames,
        "size": list(config.size) if config.size else None,
        "severity": list(config.severity),
        "val_fraction": config.val_fraction,
        "seed": config.seed,
        "degradation": config.degradation,
        "appendix": config_record(config.appendix),
        # Only geometric builds depend on these (appendix stores keep their identity).
        **(
            {"geometric": geometric_record(config.geometric), "mix_geometric_share": config.mix_geometric_share}
            if config.degradation != "appendix"
            else {}
        ),
        "photometric": photometric_record(config.photometric),
        "references": reference_record(config.references),
        # Where references come from; recorded only where it changes the pairs (stores built before it had val
        # episodes in the pool), so a store without val episodes or references keeps its identity.
        **({"reference_pool": "train"} if config.references.enabled and config.val_fraction > 0 else {}),
        "reference_groups": None if config.reference_groups is None else {
            str(k): v for k, v in sorted(config.reference_groups.items())
        },
    }


def _check_out(out: Path, identity: dict[str, Any]) -> None:
    """Refuse an --out that holds something else; record the identity for later runs and other machines."""
    build_path = out / BUILD_FILE
    if build_path.is_file():
        try:
            previous = json.loads(build_path.read_text())
        except json.JSONDecodeError:
            previous = None
        if previous != identity:
            changed = sorted(k for k in identity if previous is None or previous.get(k) != identity[k])
            raise R2CError(
                f"{out} holds a pair store built with different arguments ({', '.join(changed) or 'unknown'}); "
                "choose a new --out or delete it."
            )
        return
    if out.exists() and not out.is_dir():
        raise R2CError(f"--out {out} exists and is not a folder.")
    if out.is_dir() and any(p.name != pair_store.MANIFEST for p in out.iterdir() if not p.name.startswith(".")):
        raise R2CError(f"--out {out} is not empty and is not a pair store; choose an empty or new folder.")
    atomic_write_json(build_path, identity)


def _skip_marker(out: Path, shard: str) -> Path:
    return out / SKIP_DIR / f"{shard}.json"


def shard_done_handler(
    out: Path, report: BuildReport, on_error: str, what_skip_leaves_out: str
) -> Callable[[Any, dict | None, Exception | None], None]:
    """What :func:`r2c.data.build_runner.run_tasks` calls as each shard ends, for every kind of pair store.

    A built shard is counted in ``report`` and loses a skip marker left by an earlier run (it was repaired). A
    shard whose episode could not be read (:class:`EpisodeReadError`) stops the build with one sentence under
    ``on_error="fail"`` (naming ``what_skip_leaves_out``, e.g. "unreadable episodes", for ``--on-error skip``);
    under ``"skip"`` its reason is written atomically to the store's skip marker, so a later run reports it.
    """

    def on_done(task: Any, entry: dict | None, err: Exception | None) -> None:
        marker = _skip_marker(out, task.shard)
        if err is None:
            assert entry is not None
            report.built.append(task.shard)
            report.frames += entry["count"]
            report.cpu_seconds += entry["cpu_s"]
            marker.unlink(missing_ok=True)
            return
        assert isinstance(err, EpisodeReadError)
        if on_error == "fail":
            raise R2CError(f"{err}; rerun with --on-error skip to leave {what_skip_leaves_out} out.") from err
        record = {"episode_index": err.episode_index, "file": err.file, "reason": err.reason, "shard": task.shard,
                  "split": task.split}  # fmt: skip
        atomic_write_json(marker, record)
        report.skipped.append(record)

    return on_done


def build_pairs(config: BuildConfig) -> BuildReport:
    """Build (or finish) the pair store ``config.out``; see the module docstring for the steps.

    Returns a report of this run. Raises R2CError for bad arguments, an unreadable dataset, or, with
    ``on_error="fail"``, the first unreadable episode (named with its file).
    """
    config.validate()
    started = time.perf_counter()
    out = Path(config.out).expanduser().resolve()
    check_output_folder(out)  # before the dataset is opened: a bad --out is one sentence, not a traceback later
    if config.workers > 1:
        pool_context(start=True)
    source = open_source(config.repo_id, config.root)
    camera = source.resolve_camera(config.camera)
    depth_key, k_key = source.depth_for(camera.key), source.intrinsics_for(camera.key)
    if config.degradation == "auto":
        # Resolved before the store's identity is written, so a store records what it holds.
        config = replace(config, degradation="mix" if depth_key and k_key else "appendix")
        if config.progress:
            why = "has" if config.degradation == "mix" else "lacks"
            print(f"build-pairs: --degradation auto -> {config.degradation} ({camera.key} {why} depth and intrinsics)")
    geometric = config.degradation != "appendix"
    if geometric and (depth_key is None or k_key is None):
        name = camera.key.rsplit(".", 1)[-1]
        lacking = {(True, False): "depth", (False, True): "intrinsics"}.get(
            (depth_key is None, k_key is None), "depth and intrinsics"
        )
        raise R2CError(
            f"--degradation {config.degradation} needs a depth feature and per-frame intrinsics "
            f"(observation.camera.{name}.intrinsics) for camera {camera.key}, and this dataset has no "
            f"{lacking} for it; use --degradation appendix."
        )
    size = (int(config.size[0]), int(config.size[1])) if config.size else None
    provenance = source.provenance(camera.key)
    identity = _identity(config, provenance)
    _check_out(out, identity)
    report = BuildReport(out=out)

    episodes = source.episode_indices
    splits = split_episodes(episodes, config.val_fraction, config.seed)
    mine = slice_episodes(episodes, config.num_shards, config.shard_index)
    # Episodes without frames make no shard; every machine of a job array sees the same list.
    empty = {e for e in episodes if source.episode_length(e) == 0}
    pair_provenance = {k: provenance[k] for k in ("repo_id", "revision", "camera")}
    scenes = _episode_scenes(source, config, [e for e in episodes if e not in empty])
    lengths = {e: source.episode_length(e) for e in scenes}
    # References come from training episodes only: a training pair shown a frame of a validation episode leaks
    # it into training (and a validation pair scored with one is not what a robot gets: its training dataset).
    reference_pool = [e for e in scenes if splits[e] == "train"]
    tasks: list[ShardTask] = []
    for episode in mine:
        name = shard_name(episode)
        if episode in empty:
            continue
        if shard_complete(out, name):
            report.reused.append(name)
            continue
        frames = sample_frame_indices(source.episode_length(episode), config.stride, config.max_frames)
        picks = None
        if config.references.enabled:
            picks = tuple(
                draw_reference(config.seed, episode, f, scenes, lengths, config.references, reference_pool)
                for f in frames
            )
        ref_episodes = sorted({p.episode_index for p in picks or () if p.episode_index is not None})
        tasks.append(
            ShardTask(
                out=str(out),
                shard=name,
                split=splits[episode],
                source=source.episode_source(episode, camera, with_depth=geometric),
                frame_indices=tuple(frames),
                size=size,
                severity=tuple(config.severity),
                seed=config.seed,
                degradation=config.degradation,
                appendix=config.appendix,
                provenance=pair_provenance,
                geometric=config.geometric,
                mix_geometric_share=config.mix_geometric_share,
                native_size=(int(camera.shape[0]), int(camera.shape[1])),
                photometric=config.photometric if config.photometric.probability > 0 else None,
                references=picks,
                reference_sources=tuple(source.episode_source(e, camera) for e in ref_episodes),
            )
        )
    source.ensure_local([t.source for t in tasks])

    on_done = shard_done_handler(out, report, config.on_error, "unreadable episodes")
    report.startup_seconds, report.work_seconds = run_tasks(tasks, config.workers, config.progress, on_done)
    _finish(out, [e for e in episodes if e not in empty], splits, identity, provenance, config, report)
    report.seconds = time.perf_counter() - started
    return report


def _episode_scenes(source: Any, config: BuildConfig, episodes: Sequence[int]) -> dict[int, str]:
    """Scene label of each episode that can give references: the user's groups, else the LeRobot task text."""
    if config.reference_groups is not None:
        unknown = sorted(set(config.reference_groups) - set(episodes))
        if unknown:
            raise R2CError(f"--reference-groups names episode {unknown[0]}, which the dataset does not have.")
        return {e: config.reference_groups[e] for e in episodes if e in config.reference_groups}
    return {e: source.episode_task(e) for e in episodes}


def _finish(
    out: Path,
    episodes: Sequence[int],
    splits: dict[int, str],
    identity: dict[str, Any],
    provenance: dict[str, Any],
    config: BuildConfig,
    report: BuildReport,
) -> None:
    """Write skipped.json, preview.png and manifest.json when every episode of the dataset is done."""
    shards: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    missing = 0
    for episode in sorted(episodes):
        name = shard_name(episode)
        if shard_complete(out, name):
            rows = read_shard_index(out, name)
            if rows:
                shards.append({"name": name, "count": len(rows), "episode_index": episode, "split": splits[episode]})
        elif _skip_marker(out, name).is_file():
            skipped.append(json.loads(_skip_marker(out, name).read_text()))
        else:
            missing += 1
    report.missing_episodes = missing
    if missing:
        return
    if skipped:
        atomic_write_json(out / SKIPPED_FILE, {"skipped": skipped})
    else:
        (out / SKIPPED_FILE).unlink(missing_ok=True)
    if not shards:
        raise _no_pairs(out, skipped)
    _write_preview(out, shards, config.preview_pairs)
    build = {**identity, "source": provenance}
    pair_store.write_manifest(out, shards, build, provenance, skipped)
    report.complete = True
    report.num_pairs = sum(s["count"] for s in shards)
    for split in ("train", "val"):  # at most one is empty: the store has pairs
        if why := empty_split_reason(shards, skipped, build, split):
            word = "training" if split == "train" else "validation"
            print(f"build-pairs: warning: {out} has no {word} pairs: {why[0]}; r2c train needs both splits "
                  f"(rebuild with {why[1]}).", file=sys.stderr)


def _no_pairs(out: Path, skipped: Sequence[dict[str, Any]]) -> R2CError:
    """The sentence for a build that ends with no pair at all (no manifest is written: a rerun retries)."""
    if skipped:
        first = skipped[0]
        return R2CError(
            f"no pairs were built: all {len(skipped)} episodes with frames were unreadable and skipped (the first, "
            f"episode {first['episode_index']}: {first['reason']}; every reason is in {out / SKIPPED_FILE}), so "
            "the store is not complete."
        )
    return R2CError("no pairs were built: no episode of the dataset has frames.")


def _write_preview(out: Path, shards: Sequence[dict[str, Any]], wanted: int) -> None:
    """preview.png: ``wanted`` pairs spread over the store (deterministic), input | target | mask."""
    flat: list[tuple[str, str]] = []
    for shard in shards:
        flat.extend((shard["name"], row["file"]) for row in read_shard_index(out, shard["name"]))
    triples = []
    for i in pick_evenly(len(flat), wanted):
        name, stem = flat[i]
        folder = shard_dir(out, name)
        triples.append(
            (
                read_png(folder / f"{stem}.input.png", color=True),
                read_png(folder / f"{stem}.target.png", color=True),
                read_png(folder / f"{stem}.mask.png", color=False) > 127,
            )
        )
    atomic_write_bytes(out / PREVIEW_FILE, pair_store.encode_png(preview_grid(triples)))


def cpu_count() -> int:
    """CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
