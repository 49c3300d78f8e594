"""Depth cleaning before reprojection: flying pixels, small holes, axial noise (numpy + OpenCV only).

A real RGB-D camera's depth has pixels floating between a foreground and the background at every silhouette
(flying pixels) and small holes (stereo shadows, dark or shiny spots). Re-rendered into another camera, a flying
pixel becomes a speck of the wrong colour in mid-air, streaking the space between the two surfaces, and a hole
becomes a missing pixel the restorer has to invent. :func:`clean_depth` runs three cheap passes:

1. **Flying pixels.** A pixel lies between two surfaces when its depth is farther than the nearest depth of its
   5x5 window *and* nearer than the farthest, both by more than ``flying_jump`` (relative), and few of its
   8 neighbours (under ``min_support``, fewer next to holes) lie on its own depth (within
   ``support_tolerance``). On either side of a clean edge the pixel matches the window's min or max, and a
   steep ramp or a thin surface seen edge-on has neighbours along its contour, so neither is touched (on the
   clean LIBERO shift views 0.9 % of pixels are flagged, mostly grazing floor and wall, and snapping them costs
   0.03 dB). A flying pixel is snapped onto the surface it shows: the depth of the non-flying neighbour whose
   colour is closest to its own (without RGB: the neighbour depth closest to its own); ``flying_fix="remove"``
   makes it a hole instead.
2. **Small holes.** Connected invalid regions of at most ``max_hole`` pixels are filled from their valid
   neighbours, ring by ring from the outside in. Inside one surface (the valid pixels around the hole agree
   within ``edge_jump``) a pixel takes the median of its valid 8-neighbours. Where the hole touches a depth
   edge it never interpolates across it: with ``edge_fill="guided"`` (default) each pixel takes the depth of
   the valid neighbour that looks most like it in the RGB (so a stereo shadow, which shows the background,
   joins the background); ``"far"`` takes the farthest neighbour (the RealSense SDK's "farthest from around"
   hole filling; the fallback without RGB); ``"none"`` leaves such holes to the restorer. Larger holes are
   always left to the restorer.
3. **Axial noise.** A 5x5 bilateral filter whose depth sigma (2 cm) keeps surfaces apart smooths the noise
   within each surface (:func:`smooth_surfaces`); invalid pixels stay invalid.

Cost: OpenCV morphology over the image plus work proportional to the flagged and hole pixels: about 2 ms for a
noisy 128x128 frame and 5 ms at 224x224 on the development VM (see docs/runtime.md, "Real depth").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from r2c.errors import R2CError

EDGE_FILLS = ("guided", "far", "none")


@dataclass(frozen=True)
class DepthCleanConfig:
    """Settings of :func:`clean_depth` (the defaults are those measured in docs/runtime.md).

    remove_flying: run the flying-pixel pass.
    flying_fix: "snap" (a flying pixel takes the depth of the neighbouring surface it looks like, see
        :func:`snap_to_surface`) or "remove" (it becomes a hole, for the hole filling below).
    flying_window: odd window side (pixels) for the local nearest/farthest depth (5 reaches both surfaces
        across a band of flying pixels 2 pixels wide).
    flying_jump: relative margin by which a pixel must be farther than the window's nearest and nearer than its
        farthest depth to be removed (0.02 = 2 %).
    min_support: a pixel between two surfaces is removed only when fewer than this many of its 8 neighbours
        lie within ``support_tolerance`` (relative) of its depth (0: no support test).
    support_tolerance: relative depth difference of a supporting neighbour (0.01 = 1 %).
    max_hole: largest hole (8-connected invalid pixels) that is filled; 0 fills none; None (default): 0.5 % of
        the image's pixels, at least 16 (82 at 128x128, 251 at 224x224): sensor hole clumps grow with the
        resolution, and a fixed 16 left most of them open at 224x224 (docs/runtime.md).
    edge_jump: relative spread of the depths around a hole above which the hole touches a depth edge.
    edge_fill: how holes at a depth edge are filled: "guided" (each pixel takes the depth of the valid
        neighbour whose colour is closest to its own, so it joins the surface it shows; needs the RGB, else
        "far"), "far" (the farthest neighbour, i.e. the background) or "none" (left empty).
    smooth_depth_sigma: last, an edge-preserving (bilateral, 5x5) smoothing of the axial noise: neighbours whose
        depth differs by much more than this (metres) do not mix, so surfaces never blend; 0 turns it off.
    smooth_space_sigma: spatial width of that smoothing, pixels.
    """

    remove_flying: bool = True
    flying_fix: str = "snap"
    flying_window: int = 5
    flying_jump: float = 0.02
    min_support: int = 2
    support_tolerance: float = 0.01
    max_hole: int | None = None
    edge_jump: float = 0.03
    edge_fill: str = "guided"
    smooth_depth_sigma: float = 0.02
    smooth_space_sigma: float = 3.0

    def __post_init__(self) -> None:
        if self.flying_window < 3 or self.flying_window % 2 == 0:
            raise R2CError(f"flying_window must be an odd number >= 3, got {self.flying_window!r}.")
        if not 0 < self.flying_jump < 1 or not 0 < self.edge_jump < 1:
            raise R2CError("flying_jump and edge_jump are relative depth differences in (0, 1).")
        if self.flying_fix not in ("snap", "remove"):
            raise R2CError(f"flying_fix must be 'snap' or 'remove', got {self.flying_fix!r}.")
        if self.max_hole is not None and self.max_hole < 0:
            raise R2CError(f"max_hole must not be negative, got {self.max_hole!r}.")
        if not (self.smooth_depth_sigma >= 0 and self.smooth_space_sigma > 0):
            raise R2CError("smooth_depth_sigma must be >= 0 (metres) and smooth_space_sigma > 0 (pixels).")
        if self.edge_fill not in EDGE_FILLS:
            raise R2CError(f"edge_fill must be one of {', '.join(EDGE_FILLS)}, got {self.edge_fill!r}.")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def hole_limit(self, shape: tuple[int, ...]) -> int:
        """The largest hole filled in an image of ``shape`` (H, W, ...), in pixels."""
        if self.max_hole is not None:
            return int(self.max_hole)
        return max(MIN_HOLE_LIMIT, round(HOLE_SHARE * shape[0] * shape[1]))


HOLE_SHARE = 0.005  # default largest filled hole, as a share of the image's pixels
MIN_HOLE_LIMIT = 16

# The 8 neighbours as (row, column) offsets.
_NEIGHBOURS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)])


def _window_min_max(z: np.ndarray, valid: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest / farthest valid depth in each pixel's size x size window (inf / 0 where none is valid)."""
    kernel = np.ones((size, size), np.uint8)
    lo = cv2.erode(np.where(valid, z, np.inf).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(z, kernel, borderType=cv2.BORDER_REPLICATE)
    return lo, hi


def flying_pixels(depth: np.ndarray, config: DepthCleanConfig | None = None) -> np.ndarray:
    """bool (H, W): valid pixels of ``depth`` (float32 metres, 0 = invalid) that lie between two surfaces."""
    config = config or DepthCleanConfig()
    valid = depth > 0
    lo, hi = _window_min_max(depth, valid, config.flying_window)
    grow = np.float32(1.0 + config.flying_jump)
    between = valid & (depth > lo * grow) & (depth * grow < hi)
    if config.min_support <= 0:
        return between
    # Support: 8-neighbours on the pixel's own surface. A steep ramp or a thin surface seen edge-on has some
    # along its contour; a pixel floating between two surfaces has (almost) none.
    h, w = depth.shape
    padded = np.zeros((h + 2, w + 2), np.float32)
    padded[1:-1, 1:-1] = depth
    support = np.zeros((h, w), np.uint8)
    count = np.zeros((h, w), np.uint8)
    tol = depth * np.float32(config.support_tolerance)
    for dy, dx in _NEIGHBOURS:
        other = padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        support += (np.abs(other - depth) <= tol) & (other > 0)
        count += other > 0
    # Next to holes a surface pixel has fewer neighbours to agree with: ask for support from a share of them.
    need = np.minimum(config.min_support, count // 3)
    return between & (support < need)


def _pick(
    rows: np.ndarray, cols: np.ndarray, neighbours: np.ndarray, colour: np.ndarray | None, own: np.ndarray | None
) -> np.ndarray:
    """Per candidate pixel, the valid neighbour depth (N, 8 -> N) whose colour is closest to the pixel's (when
    ``colour``, int16 (H+2, W+2, 3) padded, is given), else the one closest to ``own`` depth (N,), else the
    farthest."""
    if colour is not None:
        near_rows, near_cols = rows[:, None] + 1 + _NEIGHBOURS[:, 0], cols[:, None] + 1 + _NEIGHBOURS[:, 1]
        cost = np.abs(colour[near_rows, near_cols] - colour[rows + 1, cols + 1][:, None]).sum(axis=2)
    elif own is not None:
        cost = np.abs(neighbours - own[:, None])
    else:
        cost = -neighbours
    cost = np.where(neighbours > 0, cost, np.inf)
    return np.take_along_axis(neighbours, cost.argmin(axis=1)[:, None], axis=1)[:, 0]


def _padded_colour(rgb: np.ndarray | None) -> np.ndarray | None:
    if rgb is None:
        return None
    colour = np.zeros((rgb.shape[0] + 2, rgb.shape[1] + 2, 3), np.int16)
    colour[1:-1, 1:-1] = rgb
    return colour


def snap_to_surface(depth: np.ndarray, flying: np.ndarray, rgb: np.ndarray | None = None) -> np.ndarray:
    """``depth`` (float32 (H, W) metres, 0 = invalid) with each ``flying`` pixel (bool (H, W)) moved onto one of the
    surfaces around it: the depth of the non-flying valid 8-neighbour whose colour in ``rgb`` (uint8 (H, W, 3))
    is closest to its own, or without ``rgb`` the neighbour depth closest to its own. Pixels with no such
    neighbour become invalid. Returns a new array."""
    h, w = depth.shape
    rows, cols = np.nonzero(flying)
    out = depth.copy()
    if rows.size == 0:
        return out
    padded = np.zeros((h + 2, w + 2), np.float32)
    padded[1:-1, 1:-1] = np.where(flying, 0, depth)
    neighbours = padded[rows[:, None] + 1 + _NEIGHBOURS[:, 0], cols[:, None] + 1 + _NEIGHBOURS[:, 1]]
    values = _pick(rows, cols, neighbours, _padded_colour(rgb), depth[rows, cols])
    out[rows, cols] = np.where(np.isfinite(values) & (values > 0), values, 0)
    return out


def fill_small_holes(
    depth: np.ndarray, config: DepthCleanConfig | None = None, rgb: np.ndarray | None = None
) -> np.ndarray:
    """``depth`` (float32 (H, W) metres, 0 = invalid) with its holes of at most ``config.max_hole`` pixels filled
    (a new array; see the module docstring for the rule at depth edges). ``rgb``: uint8 (H, W, 3) aligned with
    the depth, for ``edge_fill="guided"`` (None: such holes take the farthest neighbour)."""
    config = config or DepthCleanConfig()
    out = depth.copy()
    invalid = (depth <= 0).astype(np.uint8)
    limit = config.hole_limit(depth.shape)
    if limit <= 0 or not invalid.any():
        return out
    count, labels, stats, _ = cv2.connectedComponentsWithStats(invalid, connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] <= limit
    small[0] = False  # label 0 is the valid area
    if not small[1:].any():
        return out
    # Does each hole touch a depth edge? Spread of the valid depths in a 3x3 ring around it.
    valid = depth > 0
    lo, hi = _window_min_max(depth, valid, 3)
    ring_lo = np.full(count, np.inf, np.float32)
    ring_hi = np.zeros(count, np.float32)
    np.minimum.at(ring_lo, labels[invalid > 0], lo[invalid > 0])
    np.maximum.at(ring_hi, labels[invalid > 0], hi[invalid > 0])
    at_edge = ring_hi > ring_lo * (1.0 + config.edge_jump)
    fill = small & ~(at_edge & (config.edge_fill == "none"))
    todo = fill[labels] & (invalid > 0)
    use_far = (at_edge & fill)[labels]

    h, w = depth.shape
    padded = np.zeros((h + 2, w + 2), np.float32)
    padded[1:-1, 1:-1] = out
    colour = _padded_colour(rgb) if config.edge_fill == "guided" else None
    # Ring by ring: pixels with a valid neighbour are filled from the current valid neighbours only.
    for _ in range(limit):
        rows, cols = np.nonzero(todo)
        if rows.size == 0:
            break
        neighbours = padded[rows[:, None] + 1 + _NEIGHBOURS[:, 0], cols[:, None] + 1 + _NEIGHBOURS[:, 1]]
        has = (neighbours > 0).any(axis=1)
        if not has.any():
            break
        rows, cols, neighbours = rows[has], cols[has], neighbours[has]
        far = use_far[rows, cols]
        # Edge holes: the neighbour that looks most like the pixel (guided) or the farthest one.
        values = _pick(rows, cols, neighbours, colour, None)
        if (~far).any():  # median of the valid neighbours (invalid ones sort last as +inf)
            inner = np.sort(np.where(neighbours[~far] > 0, neighbours[~far], np.inf), axis=1)
            k = (inner < np.inf).sum(axis=1)
            lower = np.take_along_axis(inner, ((k - 1) // 2)[:, None], axis=1)[:, 0]
            upper = np.take_along_axis(inner, (k // 2)[:, None], axis=1)[:, 0]
            values[~far] = 0.5 * (lower + upper)
        padded[rows + 1, cols + 1] = values
        todo[rows, cols] = False
    return padded[1:-1, 1:-1].copy()


def clean_depth(
    depth: np.ndarray, config: DepthCleanConfig | None = None, rgb: np.ndarray | None = None
) -> np.ndarray:
    """Remove flying pixels, fill small holes, smooth the axial noise within surfaces (module docstring).

    Args:
        depth: float (H, W) or (H, W, 1) z-depth in metres, H, W >= 1; <= 0, NaN and inf are invalid.
        config: :class:`DepthCleanConfig` (None: the defaults).
        rgb: uint8 (H, W, 3) image aligned with the depth: guides the filling of holes at depth edges
            (None: they take the farthest neighbour).

    Returns:
        float32 (H, W) metres, 0 = invalid; a new array (the input is not modified).
    """
    config = config or DepthCleanConfig()
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2 or depth.dtype.kind != "f":
        raise R2CError(f"depth must be a float (H, W) array in metres, got {depth.dtype} of shape {depth.shape}.")
    if depth.size == 0:  # OpenCV's morphology asserts on an empty image instead of saying what is wrong
        raise R2CError(f"depth is empty ({depth.shape[0]}x{depth.shape[1]}); a depth frame needs at least one pixel.")
    z = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    if rgb is not None and (not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.shape != (*z.shape, 3)):
        raise R2CError(f"rgb must be a uint8 {(*z.shape, 3)} image aligned with the depth.")
    if config.remove_flying:
        flying = flying_pixels(z, config)
        z = snap_to_surface(z, flying, rgb) if config.flying_fix == "snap" else np.where(flying, 0, z)
    z = fill_small_holes(z, config, rgb)
    return smooth_surfaces(z, config)


def smooth_surfaces(depth: np.ndarray, config: DepthCleanConfig | None = None) -> np.ndarray:
    """Bilateral smoothing of a float32 (H, W) depth map (metres, 0 = invalid) that never mixes surfaces or
    fills holes (a new array). Real sensors' axial noise is the largest cost the other passes leave (measured at
    224x224, docs/runtime.md); it reaches sub-pixel parallax errors in the re-render."""
    config = config or DepthCleanConfig()
    if config.smooth_depth_sigma <= 0:
        return depth.copy()
    out = cv2.bilateralFilter(depth, 5, config.smooth_depth_sigma, config.smooth_space_sigma)
    return np.where(depth > 0, out, 0).astype(np.float32)
