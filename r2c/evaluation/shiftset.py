"""Read a camera-shift set written by `r2c libero shifts` (numpy + OpenCV only: no simulator, no torch).

Layout of a shift set folder (format ``r2c-shiftset`` version 1; see docs/libero.md):

```
SET/
  manifest.json                     format, version, size, command, seed, conventions, scenes, items
  scenes/<scene>/nominal_rgb.png    G0: the nominal (training) agentview camera, RGB
  scenes/<scene>/nominal_depth.png  its z-depth, uint16 millimetres (0 = invalid)
  scenes/<scene>/<item>_rgb.png     the shifted camera's RGB
  scenes/<scene>/<item>_depth.png   the shifted camera's z-depth, uint16 millimetres (0 = invalid)
  scenes/<scene>/reference_<k>_rgb.png  nominal-camera RGB of the same task at another initial state (optional)
```

``manifest.json`` holds, per scene, the nominal camera (``K``, ``T_world_cam``) and, per item, the shifted camera
(``K``, ``T_world_cam``), ``T_dst_src`` (shifted camera = source -> nominal camera = destination, OpenCV axes),
the displacement of the camera centre in metres, the family and its parameters. A scene's ``references`` list
(absent in sets made before references existed: read as empty) names its reference frames with their initial
state and seed.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.data.pair_store import read_png
from r2c.errors import R2CError

FORMAT = "r2c-shiftset"
VERSION = 1
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class ShiftItem:
    """One shifted view of a scene and what is needed to re-render it into the nominal camera.

    Attributes:
        scene: scene id (suite, task, initial state).
        item: item id inside the scene.
        nominal_rgb: G0, uint8 (H, W, 3), the nominal (training) camera's view.
        nominal_depth: float32 (H, W) z-depth of G0 in metres, 0 where invalid.
        shifted_rgb: uint8 (H, W, 3), the shifted camera's view.
        depth: float32 (H, W) z-depth of the shifted view in metres, 0 where invalid.
        K_src: (3, 3) float64 intrinsics of the shifted camera (OpenCV convention).
        K_dst: (3, 3) float64 intrinsics of the nominal camera.
        T_dst_src: (4, 4) float64: shifted-camera coordinates -> nominal-camera coordinates (metres).
        displacement: distance (m) between the shifted and the nominal camera centres.
        family: "shift" (the paper's displacement protocol) or a LIBERO-Plus family ("orbit", "distance", "yawpitch").
        params: the family's parameters (for example ``direction``, ``azimuth_deg``, ``scale``, ``yaw_deg``).
        references: uint8 (H, W, 3) nominal-camera frames of the same task at other initial states (objects and
            arm elsewhere), in manifest order; empty for a set without references.
        unrelated_reference: uint8 (H, W, 3), the first reference of the next scene (manifest order, wrapping
            around) of another (suite, task) that has references; None when no such scene exists.
    """

    scene: str
    item: str
    nominal_rgb: np.ndarray
    nominal_depth: np.ndarray
    shifted_rgb: np.ndarray
    depth: np.ndarray
    K_src: np.ndarray
    K_dst: np.ndarray
    T_dst_src: np.ndarray
    displacement: float
    family: str
    params: dict[str, Any] = field(default_factory=dict)
    references: list[np.ndarray] = field(default_factory=list)
    unrelated_reference: np.ndarray | None = None


def read_rgb_png(path: Path) -> np.ndarray:
    """uint8 RGB (H, W, 3) from a PNG file."""
    return read_png(path, color=True, what="shift-set image")


def read_depth_png(path: Path) -> np.ndarray:
    """float32 metres (H, W) from a uint16 millimetre PNG (0 stays 0 = invalid)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.dtype != np.uint16 or image.ndim != 2:
        raise R2CError(f"cannot read shift-set depth {path}: expected a single-channel 16-bit PNG.")
    return image.astype(np.float32) / 1000.0


def _png_shape(path: Path) -> tuple[int, int] | None:
    """(H, W) from a PNG file's header, without decoding it; None when it is not a readable PNG."""
    try:
        with path.open("rb") as handle:
            head = handle.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big")


class ShiftSet:
    """A camera-shift set on disk: ``len(s)``, ``s[i]`` -> :class:`ShiftItem`, iteration in manifest order.

    Args:
        path: the shift set folder (holding ``manifest.json``).
        family: keep only items of this family (None: all).
        displacements: keep only items whose displacement (m) is within 1 mm of one of these (None: all).
    """

    def __init__(self, path: str | Path, family: str | None = None, displacements: list[float] | None = None) -> None:
        self.root = Path(path)
        manifest_path = self.root / MANIFEST
        if not manifest_path.is_file():
            raise R2CError(f"{self.root} is not a shift set: it has no {MANIFEST} (make one with r2c libero shifts).")
        try:
            manifest = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as err:
            raise R2CError(f"the shift-set manifest {manifest_path} is not valid JSON ({err.msg}).") from None
        if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
            raise R2CError(
                f"{manifest_path} is not an {FORMAT} version {VERSION} manifest "
                f"(found format {manifest.get('format')!r}, version {manifest.get('version')!r})."
            )
        self.manifest: dict[str, Any] = manifest
        self.scenes: dict[str, dict[str, Any]] = {s["id"]: s for s in manifest["scenes"]}
        items = manifest["items"]
        if family is not None:
            items = [it for it in items if it["family"] == family]
        if displacements is not None:
            items = [it for it in items if any(abs(it["displacement"] - d) < 1e-3 for d in displacements)]
        self.items: list[dict[str, Any]] = items
        self._nominal_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._reference_cache: dict[str, list[np.ndarray]] = {}

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) of every image in the set."""
        h, w = self.manifest["size"]
        return int(h), int(w)

    @property
    def families(self) -> list[str]:
        """Families present, in first-appearance order."""
        return list(dict.fromkeys(it["family"] for it in self.items))

    @property
    def displacements(self) -> list[float]:
        """Sorted distinct displacements (m), rounded to the millimetre."""
        return sorted({round(float(it["displacement"]), 3) for it in self.items})

    def __len__(self) -> int:
        return len(self.items)

    def holdings(self, family: str | None = None) -> str:
        """What the whole set holds (filters ignored), for messages: each family with its displacements (m),
        e.g. ``"shift at 0.0, 0.1, 0.3 m; orbit at 0.299, 0.314 m"``; only ``family`` when it is in the set."""
        by_family: dict[str, set[float]] = {}
        for it in self.manifest["items"]:
            by_family.setdefault(str(it["family"]), set()).add(round(float(it["displacement"]), 3))
        if family in by_family:
            by_family = {family: by_family[family]}
        parts = []
        for name, values in by_family.items():
            ordered = sorted(values)
            if len(ordered) > 10:  # LIBERO-Plus families: displacements follow from random angles and scales
                parts.append(f"{name} at {len(ordered)} displacements from {ordered[0]:g} to {ordered[-1]:g} m")
            else:
                parts.append(f"{name} at {', '.join(f'{v:g}' for v in ordered)} m")
        return "; ".join(parts) or "no views at all"

    def _nominal(self, scene_id: str) -> tuple[np.ndarray, np.ndarray]:
        if scene_id not in self._nominal_cache:
            folder = self.root / "scenes" / scene_id
            # Keep a few scenes only: sets are read item by item, grouped by scene.
            if len(self._nominal_cache) >= 4:
                self._nominal_cache.pop(next(iter(self._nominal_cache)))
            self._nominal_cache[scene_id] = (
                read_rgb_png(folder / "nominal_rgb.png"),
                read_depth_png(folder / "nominal_depth.png"),
            )
        return self._nominal_cache[scene_id]

    @property
    def has_references(self) -> bool:
        """Whether any scene of the set holds reference frames."""
        return any(scene.get("references") for scene in self.scenes.values())

    def references(self, scene_id: str) -> list[np.ndarray]:
        """The scene's reference frames, uint8 (H, W, 3) each, in manifest order (empty for older sets)."""
        if scene_id not in self._reference_cache:
            if len(self._reference_cache) >= 8:  # the scenes being read and their unrelated partners
                self._reference_cache.pop(next(iter(self._reference_cache)))
            folder = self.root / "scenes" / scene_id
            entries = self.scenes[scene_id].get("references") or []
            self._reference_cache[scene_id] = [read_rgb_png(folder / str(entry["file"])) for entry in entries]
        return self._reference_cache[scene_id]

    def unrelated_scene(self, scene_id: str) -> str | None:
        """The next scene after ``scene_id`` in manifest order (wrapping around) whose (suite, task) differs and
        that has references; None when there is none (for example a set of one task)."""
        order = list(self.scenes)
        start = order.index(scene_id)
        own = self.scenes[scene_id]
        for other in order[start + 1 :] + order[:start]:
            meta = self.scenes[other]
            if (meta.get("suite"), meta.get("task_index")) != (own.get("suite"), own.get("task_index")) and meta.get(
                "references"
            ):
                return other
        return None

    def __getitem__(self, index: int) -> ShiftItem:
        if not -len(self) <= index < len(self):
            raise IndexError(f"shift-set index {index} out of range for {len(self)} items")
        meta = self.items[index]
        scene = self.scenes[meta["scene"]]
        folder = self.root / "scenes" / meta["scene"]
        nominal_rgb, nominal_depth = self._nominal(meta["scene"])
        unrelated = self.unrelated_scene(meta["scene"])
        references = list(self.references(meta["scene"]))
        unrelated_reference = None if unrelated is None else self.references(unrelated)[0]
        self._check_reference_sizes(meta, nominal_rgb, references, unrelated, unrelated_reference)
        return ShiftItem(
            scene=meta["scene"],
            item=meta["id"],
            nominal_rgb=nominal_rgb,
            nominal_depth=nominal_depth,
            shifted_rgb=read_rgb_png(folder / f"{meta['id']}_rgb.png"),
            depth=read_depth_png(folder / f"{meta['id']}_depth.png"),
            K_src=np.asarray(meta["K"], dtype=np.float64),
            K_dst=np.asarray(scene["K"], dtype=np.float64),
            T_dst_src=np.asarray(meta["T_dst_src"], dtype=np.float64),
            displacement=float(meta["displacement"]),
            family=str(meta["family"]),
            params=dict(meta.get("params", {})),
            references=references,
            unrelated_reference=unrelated_reference,
        )

    def check_reference_sizes(self) -> None:
        """Refuse (one sentence, as reading the item would) a set whose items would meet a reference frame of
        another size than their nominal view, before any work: reads the PNG headers only."""
        first_item: dict[str, dict[str, Any]] = {}
        for meta in self.items:
            first_item.setdefault(meta["scene"], meta)
        for scene_id, meta in first_item.items():
            folder = self.root / "scenes" / scene_id
            nominal = _png_shape(folder / "nominal_rgb.png")
            if nominal is None:
                continue  # unreadable: reading the item says so
            partner = self.unrelated_scene(scene_id)
            entries = [(scene_id, e) for e in self.scenes[scene_id].get("references") or []]
            if partner is not None:
                entries.append((partner, (self.scenes[partner].get("references") or [{}])[0]))
            for scene, entry in entries:
                shape = _png_shape(self.root / "scenes" / scene / str(entry.get("file")))
                if shape is not None and shape != nominal[:2]:
                    raise R2CError(
                        f"shift-set item {meta['id']} (scene {scene_id}): reference scenes/{scene}/{entry.get('file')} "
                        f"is {shape[0]}x{shape[1]} (HxW) but the nominal view is {nominal[0]}x{nominal[1]}; re-make "
                        "the reference at the nominal camera's size."
                    )

    def _check_reference_sizes(self, meta: dict[str, Any], nominal: np.ndarray, references: list[np.ndarray],
                               unrelated: str | None, unrelated_reference: np.ndarray | None) -> None:
        """Refuse (one sentence naming the item, the file and both sizes) a reference frame whose size is not
        the nominal view's: references are compared and blended pixel by pixel with the re-render."""
        h, w = nominal.shape[:2]
        entries = self.scenes[meta["scene"]].get("references") or []
        found = [(meta["scene"], entry, ref) for entry, ref in zip(entries, references, strict=False)]
        if unrelated is not None and unrelated_reference is not None:
            first = (self.scenes[unrelated].get("references") or [{}])[0]
            found.append((unrelated, first, unrelated_reference))
        for scene, entry, ref in found:
            if ref.shape[:2] != (h, w):
                raise R2CError(
                    f"shift-set item {meta['id']} (scene {meta['scene']}): reference scenes/{scene}/"
                    f"{entry.get('file')} is {ref.shape[0]}x{ref.shape[1]} (HxW) but the nominal view is {h}x{w}; "
                    "re-make the reference at the nominal camera's size."
                )

    def __iter__(self) -> Iterator[ShiftItem]:
        for i in range(len(self)):
            yield self[i]
