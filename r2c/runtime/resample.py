"""Sub-pixel colour for a re-render: each destination pixel's surface point sampled back in the source image.

A one-pixel splat gives a destination pixel the colour of the source pixel whose point landed nearest to it, up
to half a pixel away, and crack closing copies a neighbour's colour; at texture edges (a bowl's rim, a label,
the arm's stripes) both leave colours a pixel off. Measured on the development shift set (224x224): valid pixels
more than 30/255 away from G0 were 2-7 % of the image but 31-48 % of the squared error after restoration, three
quarters of them on the right surface, only with the wrong colour.

Here each valid destination pixel is lifted with its z-buffer depth, moved into the source camera and projected
to a sub-pixel position there, where the source image is read bilinearly. This is kept only where the four source
pixels around that position lie on one surface and that surface is the one the z-buffer chose (both within the
depth tolerance); at silhouettes and depth edges the splat's own colour stays, so a colour never mixes two
surfaces. Validity, depth and holes do not change.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import cv2
import numpy as np

_CACHE: OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = OrderedDict()
_CACHE_SIZE = 4
_LOCK = threading.Lock()
# Destination points nearer than this to the source camera's centre (metres) are left alone.
_NEAR = 1e-4


def back_rays(
    k_src: np.ndarray, k_dst: np.ndarray, pose: np.ndarray, dst_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """(3, H', W') float32 ``K_src R^T K_dst^-1 [u, v, 1]`` and (3,) float32 ``K_src R^T t`` for ``pose`` = T_dst_src
    (R, t) (float64 arrays): a destination pixel at depth z is the source point ``z * rays - offset`` (homogeneous,
    in the source camera's image). Cached per calibration, like the splat's rays (read-only arrays)."""
    key = b"".join((k_src.tobytes(), k_dst.tobytes(), pose.tobytes(), np.asarray(dst_hw, np.int64).tobytes()))
    with _LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    rot_t = pose[:3, :3].T
    m = k_src @ rot_t @ np.linalg.inv(k_dst)
    h, w = dst_hw
    us = np.arange(w, dtype=np.float64)
    vs = np.arange(h, dtype=np.float64)[:, None]
    rays = np.empty((3, h, w), np.float32)
    for i in range(3):
        rays[i] = m[i, 0] * us + (m[i, 1] * vs + m[i, 2])
    offset = (k_src @ rot_t @ pose[:3, 3]).astype(np.float32)
    rays.flags.writeable = offset.flags.writeable = False  # shared by every caller of this calibration
    entry = (rays, offset)
    with _LOCK:
        _CACHE[key] = entry
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return entry


def _one_surface_blocks(depth: np.ndarray, tolerance: float) -> np.ndarray:
    """uint8 (H, W): 1 where the 2x2 block of source pixels starting at (row, column) are all valid and agree in
    depth within ``tolerance`` (relative), 0 elsewhere (the last row and column are 0)."""
    h, w = depth.shape
    a, b, c, d = depth[:-1, :-1], depth[:-1, 1:], depth[1:, :-1], depth[1:, 1:]
    lo = np.minimum(np.minimum(a, b), np.minimum(c, d))
    hi = np.maximum(np.maximum(a, b), np.maximum(c, d))
    out = np.zeros((h, w), np.uint8)
    with np.errstate(invalid="ignore"):
        out[:-1, :-1] = (lo > 0) & (hi <= lo * np.float32(1.0 + tolerance))
    return out


def resample_colours(
    image: np.ndarray,
    valid: np.ndarray,
    depth_dst: np.ndarray,
    rgb_src: np.ndarray,
    depth_src: np.ndarray,
    k_src: np.ndarray,
    k_dst: np.ndarray,
    pose: np.ndarray,
    tolerance: float,
) -> int:
    """Replace, in place, the colours of ``image`` by bilinear samples of the source where that is one surface.

    image: uint8 (H', W', 3), the splat's colours (modified in place); valid: bool (H', W'); depth_dst: float32
    (H', W') z-buffer depth in metres in the destination camera (0 where invalid). rgb_src: uint8 (H, W, 3) and
    depth_src: float32 (H, W) metres, the source view (invalid depth <= 0 or non-finite); k_src, k_dst: 3x3
    intrinsics; pose: 4x4 T_dst_src; tolerance: relative depth agreement of one surface. Returns the number of
    pixels resampled.
    """
    h, w = depth_src.shape
    rays, offset = back_rays(k_src, k_dst, pose, valid.shape)
    pz = depth_dst * rays[2] - offset[2]
    with np.errstate(invalid="ignore", divide="ignore"):
        su = cv2.divide(depth_dst * rays[0] - offset[0], pz)
        sv = cv2.divide(depth_dst * rays[1] - offset[1], pz)
    # Outside the source's pixel centres (or behind it) the splat's colour stays; NaN compares False.
    use = valid & (pz > _NEAR) & (su >= 0) & (su <= w - 1) & (sv >= 0) & (sv <= h - 1)
    if not use.any():
        return 0
    clean = np.where(np.isfinite(depth_src) & (depth_src > 0), depth_src, np.float32(0)).astype(np.float32, copy=False)
    # The 2x2 block whose top-left pixel is (floor(sv), floor(su)): a nearest lookup half a pixel up-left.
    blocks = _one_surface_blocks(clean, tolerance)
    block = cv2.remap(blocks, su - 0.5, sv - 0.5, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    sampled_depth = cv2.remap(clean, su, sv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    # The z-buffer's surface, not another one.
    use &= (block > 0) & (cv2.absdiff(sampled_depth, pz) <= np.float32(tolerance) * pz)
    sampled = cv2.remap(rgb_src, su, sv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    cv2.copyTo(sampled, use.view(np.uint8), image)
    return int(np.count_nonzero(use))
