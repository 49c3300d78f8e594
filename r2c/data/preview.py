"""The preview grid of a pair store: one row per pair, columns input | target | mask."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

GAP = 4  # pixels of white between cells
MASK_COLOUR = np.array([255, 0, 255], dtype=np.uint8)  # missing pixels in the mask column


def preview_grid(pairs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """A uint8 (H', W', 3) RGB grid from ``(input, target, mask)`` triples.

    input/target: uint8 (H, W, 3); mask: bool (H, W), True = missing (drawn magenta on black). Rows of different
    sizes are padded to the widest row.
    """
    if not pairs:
        raise ValueError("no pairs to preview")
    rows = []
    for degraded, target, mask in pairs:
        mask_rgb = np.zeros_like(target)
        mask_rgb[mask] = MASK_COLOUR
        h = target.shape[0]
        gap = np.full((h, GAP, 3), 255, dtype=np.uint8)
        rows.append(np.concatenate([degraded, gap, target, gap, mask_rgb], axis=1))
    width = max(r.shape[1] for r in rows)
    padded = []
    for i, row in enumerate(rows):
        if row.shape[1] < width:
            row = np.pad(row, ((0, 0), (0, width - row.shape[1]), (0, 0)), constant_values=255)
        padded.append(row)
        if i < len(rows) - 1:
            padded.append(np.full((GAP, width, 3), 255, dtype=np.uint8))
    return np.concatenate(padded, axis=0)


def pick_evenly(count: int, wanted: int) -> list[int]:
    """Up to ``wanted`` indices spread evenly over ``range(count)`` (deterministic)."""
    if count <= 0:
        return []
    wanted = min(wanted, count)
    return sorted(set(np.linspace(0, count - 1, wanted).round().astype(int).tolist()))
