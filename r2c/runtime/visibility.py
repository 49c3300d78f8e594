"""Which re-rendered pixels the training camera may not really see (numpy + OpenCV only).

A z-buffer keeps the nearest of the points the moved camera observed. Where the training camera looks at a
surface the moved camera never saw (the front of a cabinet seen from above, an object's far side), that
surface is missing from the point cloud, so the z-buffer keeps what lies behind it (the table, the wall) and
marks the pixel valid: wrong colour, confidently. Measured on LIBERO shift views (224x224): after restoration,
the re-render's valid pixels still carry 50-70 % of the squared error, and most of their large errors are
such pixels (a surface behind the one the training view shows).

The test: walk the training camera's line of sight to each re-rendered point. Space the moved camera saw
through is empty; space *behind* a surface it saw is unknown and may hold an unseen occluder. If the line of
sight passes behind an observed surface before it reaches the point, the point may be hidden: the pixel is
dropped to a hole, which the restorer (or the reference frame) fills with what the training view normally
shows there. Out of the moved camera's view counts as empty (the air in front of the training camera is
seldom seen by the moved one).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

# Where along the line of sight (fractions of the point's depth) to look for unknown space; tuned on the
# shifts-dev224 development views (0.6/0.85 or a larger margin did no better).
FRACTIONS = (0.5, 0.7, 0.85, 0.93)


def unseen_occlusion(
    depth_src: np.ndarray,
    K_src: np.ndarray,
    depth_dst: np.ndarray,
    valid_dst: np.ndarray,
    K_dst: np.ndarray,
    T_dst_src: np.ndarray,
    *,
    tolerance: float = 0.03,
    fractions: Sequence[float] = FRACTIONS,
) -> np.ndarray:
    """Bool (H', W'): re-rendered pixels whose line of sight from the training camera passes behind a surface
    the moved camera observed, so that something it could not see may hide them.

    Args:
        depth_src: float32 (H, W) z-depth of the moved (source) camera in metres; <= 0 or non-finite = none.
        K_src: (3, 3) intrinsics of the moved camera.
        depth_dst: float32 (H', W') z-depth of the re-render in the training camera (``Reprojection.depth``).
        valid_dst: bool (H', W') valid pixels of the re-render.
        K_dst: (3, 3) intrinsics of the training camera.
        T_dst_src: (4, 4) moved -> training camera, metres.
        tolerance: relative depth margin (0.03 = 3 %) by which the line of sight must pass behind an observed
            surface to count (sensor noise stays below it). An unmoved camera flags nothing: its lines of sight
            are its own rays, in front of what it observed.
        fractions: where along the line of sight to test, as fractions of the point's depth.
    """
    h, w = valid_dst.shape
    v, u = np.nonzero(valid_dst)
    out = np.zeros((h, w), bool)
    if len(v) == 0:
        return out
    z = depth_dst[v, u].astype(np.float32)
    T_src_dst = np.linalg.inv(np.asarray(T_dst_src, np.float64))
    R, t = T_src_dst[:3, :3].astype(np.float32), T_src_dst[:3, 3].astype(np.float32)
    # The line of sight in the moved camera: q(s) = s * z * (R @ ray) + t, ray = K_dst^-1 (u, v, 1).
    x = ((u - K_dst[0, 2]) / K_dst[0, 0]).astype(np.float32) * z
    y = ((v - K_dst[1, 2]) / K_dst[1, 1]).astype(np.float32) * z
    dx, dy, dz = (R[i, 0] * x + R[i, 1] * y + R[i, 2] * z for i in range(3))
    # The farthest observed surface around each pixel: a line of sight counts as passing behind only if it is
    # behind every surface within a pixel, so rounding at a depth edge (foreground beside background) cannot
    # flag a point its own camera sees.
    seen = np.where(np.isfinite(depth_src) & (depth_src > 0), depth_src, 0).astype(np.float32)
    observed = cv2.dilate(seen, np.ones((3, 3), np.uint8)).ravel()
    observed[observed <= 0] = np.inf
    hs, ws = depth_src.shape
    fx, fy, cx, cy, skew = (np.float32(K_src[0, 0]), np.float32(K_src[1, 1]), np.float32(K_src[0, 2]),
                            np.float32(K_src[1, 2]), np.float32(K_src[0, 1]))  # fmt: skip
    hidden = np.zeros(len(z), bool)
    for s in fractions:
        s = np.float32(s)
        qx, qy, qz = s * dx + t[0], s * dy + t[1], s * dz + t[2]
        front = qz > 1e-3
        inv = np.float32(1.0) / np.where(front, qz, np.float32(1.0))
        uu = np.rint(fx * qx * inv + skew * qy * inv + cx)
        vv = np.rint(fy * qy * inv + cy)
        inside = front & (uu >= 0) & (uu < ws) & (vv >= 0) & (vv < hs)
        flat = np.where(inside, vv * ws + uu, 0).astype(np.intp)
        hidden |= inside & (qz > np.take(observed, flat) * np.float32(1.0 + tolerance))
    out[v[hidden], u[hidden]] = True
    return out
