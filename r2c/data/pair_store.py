"""The pair store: degraded inputs, targets and missing masks as inspectable PNG files, plus a manifest.

Layout of a store ``DIR``::

    DIR/manifest.json               written last; the store is complete once it exists
    DIR/shards/<shard>/pairs.json   per-shard metadata, written after the shard's images (completion marker)
    DIR/shards/<shard>/000000.input.png, 000000.target.png, 000000.mask.png, ...
    DIR/shards/<shard>/000000.reference.png  the pair's reference frame, when it has one (meta ``reference``)
    DIR/preview.png                 input | target | mask grid of a few pairs
    DIR/skipped.json                episodes skipped with --on-error skip (when any)

A shard holds the pairs of one source episode, so the train/val split (by episode) and resuming after a
kill are both decided per shard. Every file is written atomically.
"""

from __future__ import annotations

import ctypes
import json
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.atomic import atomic_write_bytes, atomic_write_json
from r2c.errors import R2CError

MANIFEST = "manifest.json"
SHARD_INDEX = "pairs.json"
FORMAT = "r2c-pairs"
FORMAT_VERSION = 1
# Fixed PNG settings keep the bytes identical for identical pixels. The "up" filter with fast RLE deflate
# encodes a 256x256 frame about 3x faster than zlib level 3 for files about 10% larger (measured here), which
# keeps PNG writing from dominating build-pairs.
_PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_RLE,
    cv2.IMWRITE_PNG_FILTER,
    cv2.IMWRITE_PNG_FILTER_UP,
]


@dataclass
class Pair:
    """One training pair.

    input: uint8 (H, W, 3) RGB, the degraded twin, black where ``mask`` is True.
    target: uint8 (H, W, 3) RGB, the original frame G0.
    mask: bool (H, W), True where the input pixel is missing.
    meta: JSON-serialisable provenance and degradation parameters.
    reference: uint8 (H, W, 3) RGB, a frame of the same camera at another moment (see r2c.data.references),
        or None.
    """

    input: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    reference: np.ndarray | None = None


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a uint8 RGB (H, W, 3) or grayscale (H, W) image."""
    if image.dtype != np.uint8:
        raise ValueError(f"expected uint8 image, got {image.dtype}")
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", bgr, _PNG_PARAMS)
    if not ok:
        raise RuntimeError("OpenCV failed to encode a PNG")
    return buf.tobytes()


def read_png(path: Path, color: bool, what: str = "pair image") -> np.ndarray:
    """Read a PNG as uint8 RGB (H, W, 3) when ``color`` else grayscale (H, W); ``what`` names it in errors."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise R2CError(f"cannot read {what} {path}: the file is missing or corrupt.")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if color else image


def shard_dir(root: Path, shard: str) -> Path:
    return Path(root) / "shards" / shard


def shard_complete(root: Path, shard: str) -> bool:
    """True when the shard's index file exists (it is written after all of the shard's images)."""
    return (shard_dir(root, shard) / SHARD_INDEX).is_file()


def _flush_to_disk(folder: Path, files: Sequence[Path]) -> None:
    """Make ``files`` durable: one ``syncfs`` of their file system on Linux (one call instead of an fsync per
    image, which cost 3 ms a file here), else an fsync of each file."""
    syncfs = getattr(_libc(), "syncfs", None) if sys.platform.startswith("linux") else None
    if syncfs is not None:
        fd = os.open(folder, os.O_RDONLY)
        try:
            if syncfs(fd) == 0:
                return
        finally:
            os.close(fd)
    for path in files:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _libc() -> Any:
    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None


class ShardWriter:
    """Writes one shard pair by pair (so a long episode never sits in memory), then its index.

    ``add`` writes a pair's three PNGs (each atomically); ``close`` makes them durable, then writes
    ``pairs.json``, the shard's completion marker. A shard killed before ``close`` has no index and is rebuilt
    from scratch by the next run.
    """

    def __init__(self, root: Path, shard: str) -> None:
        self.shard = shard
        self.folder = shard_dir(root, shard)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rows: list[dict[str, Any]] = []
        self._files: list[Path] = []

    def add(self, pair: Pair) -> None:
        stem = f"{len(self.rows):06d}"
        images = [("input", pair.input), ("target", pair.target), ("mask", pair.mask.astype(np.uint8) * 255)]
        if pair.reference is not None:
            images.append(("reference", pair.reference))
        for kind, image in images:
            path = self.folder / f"{stem}.{kind}.png"
            # No fsync per image: close() makes the whole shard durable at once (one syncfs).
            atomic_write_bytes(path, encode_png(image), fsync=False)
            self._files.append(path)
        self.rows.append({**pair.meta, "file": stem})

    def close(self) -> list[dict[str, Any]]:
        if self._files:
            _flush_to_disk(self.folder, self._files)
        atomic_write_json(self.folder / SHARD_INDEX, {"shard": self.shard, "pairs": self.rows})
        return self.rows


def write_shard(root: Path, shard: str, pairs: Sequence[Pair]) -> list[dict[str, Any]]:
    """Write a shard's images, then its index; returns the metadata rows (with file names) written."""
    writer = ShardWriter(root, shard)
    for pair in pairs:
        writer.add(pair)
    return writer.close()


def read_shard_index(root: Path, shard: str) -> list[dict[str, Any]]:
    return json.loads((shard_dir(root, shard) / SHARD_INDEX).read_text())["pairs"]


def write_manifest(
    root: Path,
    shards: Sequence[dict[str, Any]],
    build: dict[str, Any],
    source: dict[str, Any],
    skipped: Sequence[dict[str, Any]] = (),
) -> None:
    """Write ``manifest.json`` last, which marks the store complete.

    shards: one dict per shard with at least ``name``, ``count``, ``episode_index`` and ``split``, in store order.
    build: the build arguments (seed, severity, size, ...).
    source: dataset provenance (repo id, root, revision, camera).
    skipped: episodes left out because they could not be read (``--on-error skip``), with the reason.
    """
    atomic_write_json(
        Path(root) / MANIFEST,
        {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "num_pairs": int(sum(s["count"] for s in shards)),
            "shards": list(shards),
            "build": build,
            "source": source,
            "skipped": list(skipped),
        },
    )


class PairStore:
    """Read access to a built pair store.

    ``store[i]`` is a dict with ``input`` (uint8 HxWx3), ``target`` (uint8 HxWx3), ``mask`` (bool HxW, True where
    the input pixel is missing), ``reference`` (uint8 HxWx3 or None: the pair's reference frame) and ``meta``
    (dict with ``split``, ``episode_index``, ``frame_index``, ``seed``, ``reference`` and the degradation
    parameters, plus the dataset provenance of the manifest: ``repo_id``, ``root``, ``revision``,
    ``camera``). ``split`` restricts the store to ``"train"`` or ``"val"`` pairs; ``references=False`` skips
    reading the reference images (``reference`` is then None), for models that do not take one.
    """

    def __init__(self, path: str | Path, split: str | None = None, references: bool = True) -> None:
        self.root = Path(path)
        manifest_path = self.root / MANIFEST
        if not manifest_path.is_file():
            if self.root.is_dir() and (self.root / "shards").is_dir():
                raise R2CError(
                    f"pair store {self.root} is incomplete (no {MANIFEST}): rerun the same r2c build-pairs "
                    "command to finish it."
                )
            raise R2CError(f"no pair store at {self.root}: build one with 'r2c build-pairs --out {self.root} ...'.")
        try:
            self.manifest: dict[str, Any] = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as err:
            raise R2CError(f"pair store manifest {manifest_path} is not valid JSON ({err}).") from err
        if self.manifest.get("format") != FORMAT:
            raise R2CError(f"{manifest_path} is not an r2c pair-store manifest.")
        source = self.manifest.get("source") or {}
        self._provenance = {k: source[k] for k in ("repo_id", "root", "revision", "camera") if k in source}
        self._items: list[tuple[str, dict[str, Any]]] = []
        for shard in self.manifest["shards"]:
            for row in read_shard_index(self.root, shard["name"]):
                if split is None or row["split"] == split:
                    self._items.append((shard["name"], row))
        self.split = split
        self.references = references

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(len(self)):
            yield self[i]

    @property
    def metas(self) -> list[dict[str, Any]]:
        """Metadata of every pair, in store order (no image is read)."""
        return [{**self._provenance, **row} for _, row in self._items]

    def paths(self, index: int) -> dict[str, Path]:
        """Paths of the PNG files of pair ``index`` (input, target, mask, and reference when it has one)."""
        shard, row = self._items[index]
        folder = shard_dir(self.root, shard)
        kinds = ["input", "target", "mask"]
        if (row.get("reference") or {}).get("kind", "none") != "none":
            kinds.append("reference")
        return {kind: folder / f"{row['file']}.{kind}.png" for kind in kinds}

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"pair index {index} out of range for a store of {len(self)} pairs")
        index %= len(self)
        paths = self.paths(index)
        return {
            "input": read_png(paths["input"], color=True),
            "target": read_png(paths["target"], color=True),
            "mask": read_png(paths["mask"], color=False) > 127,
            "reference": read_png(paths["reference"], color=True)
            if self.references and "reference" in paths
            else None,
            "meta": {**self._provenance, **self._items[index][1]},
        }
