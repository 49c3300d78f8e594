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

from r2c.runtime.resample import back_rays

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
    # Dense over the whole image (invalid pixels are computed and masked at the end): at 224x224 the valid pixels
    # are most of it, and gathering them (nonzero, fancy indexing) cost more than the arithmetic it saved.
    # The point at fraction s of depth z along a training-camera pixel's line of sight images in the moved camera
    # at s * z * rays - offset (homogeneous; rays = K_src R^T K_dst^-1 (u, v, 1), kept per calibration).
    K_src, K_dst, T_dst_src = (np.asarray(m, np.float64) for m in (K_src, K_dst, T_dst_src))
    rays, offset = back_rays(K_src, K_dst, T_dst_src, (h, w))
    b = -offset
    z = np.where(valid_dst, depth_dst, 0).astype(np.float32, copy=False)
    pu, pv, pz = rays[0] * z, rays[1] * z, rays[2] * z
    # The farthest observed surface around each pixel: a line of sight counts as passing behind only if it is
    # behind every surface within a pixel, so rounding at a depth edge (foreground beside background) cannot
    # flag a point its own camera sees. Unobserved pixels (and out of view, remap's border) count as empty.
    seen = np.where(np.isfinite(depth_src) & (depth_src > 0), depth_src, 0).astype(np.float32)
    observed = cv2.dilate(seen, np.ones((3, 3), np.uint8))
    observed[observed <= 0] = np.inf
    hidden = np.zeros((h, w), bool)
    limit = np.float32(1.0 + tolerance)
    for s in fractions:
        s = np.float32(s)
        qz = s * pz + b[2]
        with np.errstate(divide="ignore", invalid="ignore"):  # qz = 0 gives inf / NaN: replaced just below
            inv = np.float32(1.0) / qz
            mu = (s * pu + b[0]) * inv
            mv = (s * pv + b[1]) * inv
        behind = qz <= 1e-3  # behind (or at) the moved camera: out of its view
        mu[behind] = -8.0
        mv[behind] = -8.0
        # Nearest-pixel lookup (remap rounds to the nearest integer, as np.rint); out of the image -> +inf.
        surface = cv2.remap(observed, mu, mv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=np.inf)
        hidden |= qz > surface * limit
    return hidden & valid_dst
