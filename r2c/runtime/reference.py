"""Choosing a reference frame for reference-guided restoration, and the reference file the pipeline loads.

A reference is a uint8 (H, W, 3) RGB frame of the TRAINING (nominal) camera taken at another moment in the same
workspace (typically a frame of the training dataset), at the re-render's size. The best one for a live scene
is the frame that agrees most with what the re-render does show (its valid pixels): the static workspace
(table, walls, fixtures) is the same, and what moved (the arm, objects) should only lower a candidate's score
by its own area, not swamp it. Hence a robust score: the share of valid pixels whose colour is close, rather
than a mean error that one moved object dominates.

numpy and OpenCV only (part of the torch-free runtime).

Reference file: ``NAME.png`` (8-bit RGB PNG) with a JSON sidecar ``NAME.json`` holding its provenance (dataset,
episode, frame, score, ...) and the SHA-256 of the PNG bytes, so a sidecar that does not belong to the image can
be told apart.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from r2c.atomic import atomic_write_bytes, atomic_write_json
from r2c.errors import R2CError

# Colour agreement threshold, in 8-bit levels, on the largest per-channel difference of two comparison cells
# (cell means, see GRID). Averaging a cell removes most codec noise (AV1/JPEG: a few levels) and much of the
# re-render's nearest-pixel resampling; what remains between two views of the same static surface is shading,
# stretched texture at large displacements and a moved camera's exposure/white-balance drift (~10-25 levels at
# 5-10 % gain), while another object, the arm or another scene differs by tens of levels (median 54 levels between
# frames of two libero-mini episodes). On the bundled shift set, 28-32 separated same-scene references from
# unrelated ones best (docs/runtime.md, "Choosing a reference frame"); the upper end leaves more room for drift.
AGREEMENT_THRESHOLD = 32.0
# The comparison runs on a grid whose longer side has about this many cells (a 224x224 view becomes 64x64 cells
# of ~3.5x3.5 pixels): 10-20x less work per candidate, and cell means are steadier than single pixels.
GRID = 64
# A cell takes part only when at least this share of its pixels is valid (mostly-hole cells carry little colour).
MIN_CELL_VALID = 0.5


@dataclass(frozen=True)
class ReferenceChoice:
    """The picked candidate: ``index`` into the candidates, its ``score`` in [0, 1] and every candidate's score
    (``scores``, in candidate order). Ties go to the lowest index. Against a re-render with no comparable area
    (:attr:`ReferenceScorer.comparable` False) every score is 0.0 and ``index`` is 0: nothing is known to fit."""

    index: int
    score: float
    scores: tuple[float, ...]


def _check_rgb(image: object, what: str) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        desc = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
        raise R2CError(f"{what} must be a uint8 (H, W, 3) RGB array, got {desc}.")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise R2CError(f"{what} is empty ({image.shape[0]}x{image.shape[1]}).")
    return image


def _check_valid(valid: object, size: tuple[int, int]) -> np.ndarray:
    if valid is None:
        return np.ones(size, dtype=bool)
    if not isinstance(valid, np.ndarray) or valid.dtype != np.bool_ or valid.shape != size:
        desc = f"{valid.dtype} {valid.shape}" if isinstance(valid, np.ndarray) else type(valid).__name__
        raise R2CError(f"valid must be a bool array of shape {size} like the re-render, got {desc}.")
    return valid


def grid_size(size: tuple[int, int], grid: int = GRID) -> tuple[int, int]:
    """(rows, cols) of the comparison grid of an image of ``size`` = (H, W): the longer side gets ``grid`` cells
    (never more cells than pixels)."""
    h, w = size
    scale = min(1.0, grid / max(h, w))
    return max(1, round(h * scale)), max(1, round(w * scale))


class ReferenceScorer:
    """Scores candidate frames against one live view; the view is reduced to its grid once, so scoring many
    candidates costs one area resize each.

    Args:
        rerender: uint8 (H, W, 3) RGB re-render in the training camera (holes may be black).
        valid: bool (H, W), True where the re-render has a pixel (``Reprojection.valid``); None = all valid.
        threshold: colour agreement threshold in 8-bit levels (see :data:`AGREEMENT_THRESHOLD`).
        allow_empty: a re-render with no grid cell at least half valid (a dropped or all-invalid depth frame)
            is refused with an R2CError when False (default); when True it is accepted, :attr:`comparable` is
            False and every candidate scores 0.0 (no agreement can be shown, so no gate lets a reference in).
    """

    def __init__(
        self,
        rerender: np.ndarray,
        valid: np.ndarray | None = None,
        *,
        threshold: float = AGREEMENT_THRESHOLD,
        allow_empty: bool = False,
    ) -> None:
        rerender = _check_rgb(rerender, "rerender")
        self.size: tuple[int, int] = (rerender.shape[0], rerender.shape[1])
        mask = _check_valid(valid, self.size)
        if not np.isfinite(threshold) or threshold <= 0:
            raise R2CError(f"threshold must be a positive number of 8-bit levels, got {threshold!r}.")
        self.threshold = float(threshold)
        self.grid = grid_size(self.size)
        self._mask = mask.astype(np.float32)
        self._mask3 = cv2.merge([self._mask] * 3)
        share = self._area(self._mask)
        self._cells = share >= MIN_CELL_VALID
        self.comparable = bool(self._cells.any())  # False: nothing of the view to compare (all-invalid depth)
        if not self.comparable and not allow_empty:
            raise R2CError(
                "the re-render has too few valid pixels to compare with a reference (no region is at least half "
                "valid)."
            )
        self._share = np.maximum(share, 1e-6)[..., None]
        self._view = self.reduce(rerender)

    def _area(self, plane: np.ndarray) -> np.ndarray:
        rows, cols = self.grid
        return cv2.resize(plane, (cols, rows), interpolation=cv2.INTER_AREA)

    def reduce(self, image: np.ndarray, what: str = "candidate") -> np.ndarray:
        """float32 (rows, cols, 3): mean colour of each grid cell over the view's valid pixels only (so a
        candidate is compared on exactly the pixels the re-render shows)."""
        image = _check_rgb(image, what)
        if image.shape[:2] != self.size:
            raise R2CError(
                f"{what} is {image.shape[0]}x{image.shape[1]} but the re-render is {self.size[0]}x{self.size[1]}; "
                "resize candidates to the re-render's size."
            )
        masked = cv2.multiply(image, self._mask3, dtype=cv2.CV_32F)  # = float32(image) * mask, 3x faster
        return self._area(masked) / self._share

    def score_reduced(self, reduced: np.ndarray) -> float:
        """Agreement in [0, 1] of a candidate already passed through :meth:`reduce` (0.0 when the view has no
        comparable area, see ``allow_empty``)."""
        if not self.comparable:
            return 0.0
        return _agreement(self._view, reduced, self._cells, self.threshold)

    def score(self, candidate: np.ndarray) -> float:
        """Agreement in [0, 1] of ``candidate`` (uint8 (H, W, 3) at the re-render's size): the share of the
        re-render's valid area whose colour matches within the threshold."""
        return self.score_reduced(self.reduce(candidate))

    def pick(self, candidates: Iterable[np.ndarray]) -> ReferenceChoice:
        """The best of ``candidates`` (any iterable of uint8 (H, W, 3) frames; a generator is consumed once)."""
        return _choice([self.score(c) for c in candidates])


def reference_agreement(
    rerender: np.ndarray,
    valid: np.ndarray | None,
    candidate: np.ndarray,
    *,
    threshold: float = AGREEMENT_THRESHOLD,
) -> float:
    """How well ``candidate`` agrees with the re-render on its valid pixels, in [0, 1].

    Args:
        rerender: uint8 (H, W, 3) RGB re-render in the training camera.
        valid: bool (H, W), True where the re-render has a pixel; None = all valid.
        candidate: uint8 (H, W, 3) RGB frame of the training camera, same size.
        threshold: 8-bit colour levels under which a cell agrees (:data:`AGREEMENT_THRESHOLD`).

    Returns:
        The share of valid grid cells (:data:`GRID` cells on the longer side, each the mean of its valid pixels)
        whose largest per-channel difference is below ``threshold``. A frame of the same workspace in which 15 %
        of the view moved still scores about 0.85; another scene scores far lower.

    Raises:
        R2CError: on a re-render with no grid cell at least half valid (:func:`usable_reference` and
        :func:`pick_reference` take such a view and score it 0.0).
    """
    return ReferenceScorer(rerender, valid, threshold=threshold).score(candidate)


# A reference that agrees with less of the view than this is not given to the model (r2c.runtime.RestorePipeline,
# r2c eval). On the development shift set (224x224, 0.1-0.9 m) a frame of the same task at another initial state
# scored 0.56-0.93 (5th percentile 0.74), a frame of an unrelated scene 0.26 (median); unrelated frames of the same
# LIBERO suite that share the room score as high as the view's own and are kept, which is right: they show it.
MIN_REFERENCE_AGREEMENT = 0.5


def usable_reference(
    rerender: np.ndarray,
    valid: np.ndarray,
    reference: np.ndarray | None,
    min_agreement: float = MIN_REFERENCE_AGREEMENT,
) -> tuple[np.ndarray | None, float | None]:
    """``(reference or None, its agreement)``: the reference when it agrees with the re-render's valid pixels at
    least ``min_agreement`` (:func:`reference_agreement`), else None, so a model never copies a wrong scene into
    the holes. ``reference`` None gives ``(None, None)``; a re-render with no comparable area (a dropped or
    all-invalid depth frame) gives ``(None, 0.0)``: no reference for that step, and no exception."""
    if reference is None:
        return None, None
    # allow_empty: a robot step whose depth frame dropped out must still restore, without a reference (even
    # with min_agreement 0: nothing of the view was compared, so nothing shows that the reference fits).
    scorer = ReferenceScorer(rerender, valid, allow_empty=True)
    score = scorer.score(reference)  # still checks the reference's dtype and size
    return (reference if scorer.comparable and score >= min_agreement else None), score


def _agreement(view: np.ndarray, reduced: np.ndarray, cells: np.ndarray, threshold: float) -> float:
    """Share of the ``cells`` where two reduced images differ by less than ``threshold`` in every channel."""
    diff = np.abs(reduced - view).max(axis=2)
    return float(np.count_nonzero(diff[cells] < threshold) / np.count_nonzero(cells))


def _choice(scores: list[float]) -> ReferenceChoice:
    if not scores:
        raise R2CError("there are no candidate frames to choose a reference from.")
    best = int(np.argmax(scores))  # first maximum: ties go to the lowest index
    return ReferenceChoice(index=best, score=scores[best], scores=tuple(scores))


def pick_reference(
    rerender: np.ndarray,
    valid: np.ndarray | None,
    candidates: Iterable[np.ndarray],
    *,
    threshold: float = AGREEMENT_THRESHOLD,
) -> ReferenceChoice:
    """The candidate that agrees best with the re-render (:func:`reference_agreement`).

    ``candidates``: uint8 (H, W, 3) frames at the re-render's size; any iterable (a generator is consumed once
    and never held in memory as a whole). ``rerender``: uint8 (H, W, 3); ``valid``: bool (H, W) or None.

    A re-render with no comparable area (no grid cell at least half valid: a dropped or all-invalid depth frame)
    is not an error: every candidate is still checked and scores 0.0, and the choice is index 0 with score 0.0,
    which no agreement gate (:data:`MIN_REFERENCE_AGREEMENT`) accepts.
    """
    # allow_empty: such a frame happens on a robot; the caller learns "nothing fits" from the score, not a crash.
    return ReferenceScorer(rerender, valid, threshold=threshold, allow_empty=True).pick(candidates)


def pick_typical(candidates: Iterable[np.ndarray], *, threshold: float = AGREEMENT_THRESHOLD) -> ReferenceChoice:
    """Without a live view: the candidate closest to the per-pixel median of all candidates (the workspace as
    it usually looks, arm and objects in their most common places). The median is taken on the comparison grid
    (:data:`GRID`), so only the reduced candidates are kept in memory. Scores are agreements with that median.
    """
    reduced: list[np.ndarray] = []
    scorer: ReferenceScorer | None = None
    for i, candidate in enumerate(candidates):
        if scorer is None:
            first = _check_rgb(candidate, "candidate 0")
            scorer = ReferenceScorer(first, None, threshold=threshold)  # all valid: reduce() is a plain area mean
        reduced.append(scorer.reduce(candidate, f"candidate {i}"))
    if scorer is None:
        return _choice([])
    median = np.median(np.stack(reduced), axis=0).astype(np.float32)
    cells = np.ones(scorer.grid, dtype=bool)
    return _choice([_agreement(median, r, cells, scorer.threshold) for r in reduced])


# ----- the reference file -----
def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """The provenance sidecar of a reference PNG: ``ref.png`` -> ``ref.json``."""
    return Path(path).with_suffix(".json")


def save_reference(path: str | os.PathLike[str], image: np.ndarray, provenance: dict[str, Any]) -> Path:
    """Write ``image`` (uint8 (H, W, 3) RGB) as the PNG ``path`` and its provenance as ``<name>.json``.

    ``provenance``: JSON-serialisable dict (for example dataset, camera, episode, frame, score); the sidecar adds
    ``size`` [H, W] and ``sha256`` of the PNG bytes. Each file is written atomically (a reader sees the old file or
    the new one); the sidecar is written after the PNG. Returns the sidecar's path.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise R2CError(f"a reference file must be a .png, got {path}.")
    if path.is_dir():
        raise R2CError(f"reference {path} is a folder; give a .png file name.")
    image = _check_rgb(image, "reference image")
    if not isinstance(provenance, dict):
        raise R2CError(f"provenance must be a dict, got {type(provenance).__name__}.")
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 3-channel image
        raise R2CError(f"OpenCV could not encode the reference image for {path}.")
    data = encoded.tobytes()
    record = {**provenance, "size": [int(image.shape[0]), int(image.shape[1])]}
    record["sha256"] = hashlib.sha256(data).hexdigest()
    try:
        json.dumps(record)
    except (TypeError, ValueError) as err:
        raise R2CError(f"provenance is not JSON-serialisable ({err}).") from err
    try:
        atomic_write_bytes(path, data)
        atomic_write_json(sidecar_path(path), record)
    except OSError as err:
        raise R2CError(f"cannot write reference {path}: {err.strerror or err}.") from err
    return sidecar_path(path)


def load_reference(path: str | os.PathLike[str], size: tuple[int, int] | None = None) -> np.ndarray:
    """Read a reference PNG as uint8 (H, W, 3) RGB; with ``size`` = (H, W), refuse one of another size."""
    path = Path(path)
    if path.is_dir():
        raise R2CError(f"reference {path} is a folder; give the .png file (r2c reference writes one).")
    if not path.is_file():
        raise R2CError(f"reference {path} does not exist (make one with r2c reference).")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise R2CError(f"cannot read reference {path}: the file is not a decodable image.")
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if size is not None and rgb.shape[:2] != tuple(size):
        raise R2CError(
            f"reference {path} is {rgb.shape[0]}x{rgb.shape[1]} but the re-render is {size[0]}x{size[1]}; "
            "make it at the training view's size (r2c reference --size H W)."
        )
    return rgb


def load_provenance(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The sidecar of reference ``path`` as a dict, or None when there is none. A sidecar whose ``sha256`` does
    not match the PNG (from an earlier reference) is refused with one sentence."""
    side = sidecar_path(path)
    if not side.is_file():
        return None
    try:
        record = json.loads(side.read_text())
        data = Path(path).read_bytes()
    except (OSError, ValueError) as err:
        raise R2CError(f"cannot read reference provenance {side}: {err}.") from err
    if not isinstance(record, dict):
        raise R2CError(f"reference provenance {side} is not a JSON object.")
    digest = record.get("sha256")
    if digest is not None and digest != hashlib.sha256(data).hexdigest():
        raise R2CError(f"reference provenance {side} does not belong to {path} (its sha256 differs).")
    return record
