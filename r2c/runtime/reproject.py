"""RGB-D forward reprojection to another camera: the paper's equation 1, with a z-buffer and crack closing.

Every source pixel u with valid depth is lifted to ``X_s = D_s(u) K_s^-1 [u, v, 1]^T``, moved to the destination
camera with ``X_0 = R X_s + t`` (``T_dst_src = [R | t]``) and projected with ``v = pi(K_0 X_0)``. Points are
splatted to their nearest destination pixel; where several land on one pixel the nearest surface wins.

Two passes, numpy and OpenCV only (no torch, no compiled code of our own):

1. Point splat with an exact z-buffer. Each point carries one int64 key, ``float32 depth bits << 32 | source
   pixel`` (the source pixel as ``row << 16 | column``); positive float32 values order like their bit patterns,
   so one ``np.minimum.at`` per destination pixel keeps the nearest point and, on exact ties, the lowest source
   pixel (deterministic; no reliance on the order of duplicate writes).
2. Crack closing, the point footprint. Where the destination view magnifies the source, neighbouring source
   pixels land more than one pixel apart and a one-pixel splat leaves cracks, through which farther surfaces
   also show. A pixel is rewritten from a pair of pixels on opposite sides of it (left/right, then up/down;
   gaps up to ``max_gap`` wide) only when the pair came from source pixels closer together than they are in
   the destination (the view magnifies there), their depths agree within ``depth_tolerance`` (one surface),
   and that surface is nearer than what the pixel holds (holes hold +inf). A silhouette therefore never grows
   (just outside a foreground edge the pair is foreground on one side and background on the other), a gap that
   the source saw too stays open, and an identity pose returns its input exactly. Disocclusions and
   out-of-view regions stay holes (``valid`` False): the restorer's job.

Geometry that depends only on the calibration (rays per source pixel, premultiplied by ``K_dst R``) is cached,
so a robot with a fixed calibration pays for it once.
"""

from __future__ import annotations

import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from r2c.errors import R2CError
from r2c.runtime.beside import run_beside
from r2c.runtime.resample import resample_colours
from r2c.runtime.visibility import unseen_occlusion

# An empty z-buffer cell: high word = float32 +inf bits, low word = -1 (no source pixel). Every real point's key
# (finite positive depth bits in the high word) is smaller.
_EMPTY = np.int64((0x7F800000 << 32) | 0xFFFFFFFF)
# Points closer than this to the destination camera's centre (metres, along its axis) are dropped: they would
# project to huge coordinates and are behind any real lens anyway.
_NEAR = 1e-4
# Depths at or beyond this (metres) are treated as invalid: it keeps every projected coordinate finite.
_FAR = 1e6
# Which int32 half of an int64 is the high word.
_HIGH = 1 if np.little_endian else 0
# A median valid depth beyond this (metres) is implausible for a robot's camera: most likely millimetres passed
# as float metres, which would otherwise be re-rendered silently as a scene a kilometre away.
IMPLAUSIBLE_DEPTH_M = 20.0
# How a re-rendered pixel gets its colour (see reproject's ``interpolation``).
INTERPOLATIONS = ("nearest", "bilinear")
# The runtime's re-render (RestorePipeline's defaults): the visibility check and sub-pixel colour. Whatever must
# judge what the runtime shows (evaluation, benchmarks, reference picking) reads these instead of repeating them.
RUNTIME_VISIBILITY_CHECK = True
RUNTIME_INTERPOLATION = "bilinear"


class DepthUnitWarning(UserWarning):
    """Depth values that look like millimetres (or another unit) where metres are expected."""


def warn_if_not_metres(depth: np.ndarray, what: str = "depth", stacklevel: int = 1) -> None:
    """Warn (:class:`DepthUnitWarning`, one sentence) when the median valid depth of ``depth`` (float, any shape
    whose last two axes are H, W; metres expected) exceeds :data:`IMPLAUSIBLE_DEPTH_M`.

    Looks at every 8th row and column only (a median of a few thousand values: microseconds), and ignores
    invalid pixels (NaN, inf, <= 0) as :func:`reproject` does. The message is the same on every call, so Python's
    default filter shows it once per calling line instead of once per frame. ``stacklevel`` counts from the
    caller (1: the line that calls this function).
    """
    sample = np.asarray(depth)[..., ::8, ::8]
    valid = sample[np.isfinite(sample) & (sample > 0)]
    if valid.size and float(np.median(valid)) > IMPLAUSIBLE_DEPTH_M:
        warnings.warn(
            f"{what} has a median valid value beyond {IMPLAUSIBLE_DEPTH_M:g} m, implausible for a camera: it must be "
            "in metres (divide millimetres by 1000).",
            DepthUnitWarning,
            stacklevel=stacklevel + 1,
        )


@dataclass(frozen=True)
class Reprojection:
    """The re-rendered destination view.

    Attributes:
        image: uint8 (H', W', 3) RGB; pixels with no surface are black (0, 0, 0).
        valid: bool (H', W'); True where a surface was rendered (splatted or crack-closed).
        depth: float32 (H', W'); z-depth in metres in the destination camera, 0 where ``valid`` is False.
        filled: bool (H', W'); True where crack closing (not a splatted point) supplied the pixel.
    """

    image: np.ndarray
    valid: np.ndarray
    depth: np.ndarray
    filled: np.ndarray

    @property
    def hole_fraction(self) -> float:
        """Share of destination pixels with no surface, in [0, 1]."""
        return 1.0 - float(np.count_nonzero(self.valid)) / self.valid.size


# ----------------------------------------------------------------------------------------------- validation


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """Intrinsics (float64 (3, 3)) of an image resized from ``from_size`` to ``to_size`` (both (H, W) pixels),
    pixel centres at integers: u' = (u + 0.5) * s - 0.5, so fx' = s_x fx and cx' = s_x (cx + 0.5) - 0.5 (and
    likewise for y)."""
    sy, sx = to_size[0] / from_size[0], to_size[1] / from_size[1]
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ np.asarray(K, dtype=np.float64)


def _check_matrix(name: str, m: object, shape: tuple[int, int]) -> np.ndarray:
    arr = np.asarray(m, dtype=np.float64)
    if arr.shape != shape:
        raise R2CError(f"{name} must be a {shape[0]}x{shape[1]} matrix, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise R2CError(f"{name} contains NaN or infinite values.")
    return arr


def _check_intrinsics(name: str, k: object) -> np.ndarray:
    arr = _check_matrix(name, k, (3, 3))
    if arr[0, 0] <= 0 or arr[1, 1] <= 0 or not np.allclose(arr[2], (0.0, 0.0, 1.0)) or arr[1, 0] != 0:
        raise R2CError(
            f"{name} must be a pinhole intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0."
        )
    return arr


def _check_pose(t: object) -> np.ndarray:
    arr = _check_matrix("T_dst_src", t, (4, 4))
    rot = arr[:3, :3]
    if not np.allclose(arr[3], (0.0, 0.0, 0.0, 1.0)) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-5):
        raise R2CError("T_dst_src must be a rigid 4x4 transform: orthonormal rotation, last row [0, 0, 0, 1].")
    if np.linalg.det(rot) < 0:
        raise R2CError("T_dst_src has a reflection (rotation determinant -1); it must be a proper rigid transform.")
    return arr


def _check_size(dst_size: object) -> tuple[int, int]:
    try:
        if isinstance(dst_size, (str, bytes)) or any(isinstance(x, (str, bytes, bool)) for x in dst_size):  # type: ignore[union-attr]
            raise TypeError("a size is two numbers, not text")  # "12" would read as (1, 2)
        h, w = (int(x) for x in dst_size)  # type: ignore[union-attr]
        ok = all(float(x) == int(x) for x in dst_size)  # type: ignore[union-attr]
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok or h < 1 or w < 1:
        raise R2CError(f"dst_size must be (height, width) with two positive integers, got {dst_size!r}.")
    if (h + 2) * (w + 2) >= 2**31:
        raise R2CError(f"dst_size {h}x{w} is too large to re-render.")
    return h, w


def _check_images(rgb: object, depth: object) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        desc = f"{rgb.dtype} array of shape {rgb.shape}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise R2CError(f"rgb must be a uint8 array of shape (H, W, 3), got {desc}.")
    if not isinstance(depth, np.ndarray) or depth.dtype.kind != "f":
        desc = str(depth.dtype) if isinstance(depth, np.ndarray) else type(depth).__name__
        raise R2CError(f"depth must be a float array in metres (convert millimetres with depth / 1000), got {desc}.")
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.shape != rgb.shape[:2]:
        raise R2CError(f"depth has shape {depth.shape} but rgb is {rgb.shape[:2]}; they must be aligned (H, W).")
    if rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise R2CError(f"rgb is empty ({rgb.shape[0]}x{rgb.shape[1]}); a source image needs at least one pixel.")
    if max(rgb.shape[:2]) >= 2**15:
        raise R2CError(f"source image {rgb.shape[0]}x{rgb.shape[1]} is too large to re-render (max 32767 a side).")
    return np.ascontiguousarray(rgb), np.ascontiguousarray(depth, dtype=np.float32)


# ----------------------------------------------------------------------------------------------- geometry cache


@dataclass(frozen=True)
class _Projector:
    """Per-calibration constants: ``p = z * a + b`` gives the destination (u + s, v + s, z) numerators.

    ``a`` is (3, H, W) float32: ``K_dst R K_src^-1 [u, v, 1]^T`` per source pixel, with the rows for u and v
    shifted by ``s = pad + 0.5`` so that truncating ``p[0] / p[2]`` lands directly on a column of a destination
    buffer padded by ``pad`` pixels on every side (pixel centres at integers; the pad catches what falls outside).
    """

    a: np.ndarray
    b: np.ndarray
    key_template: np.ndarray  # int64 (H*W,): the source pixel (row << 16 | column) in each key's low word


_CACHE: OrderedDict[bytes, _Projector] = OrderedDict()
_CACHE_SIZE = 4
_CACHE_LOCK = threading.Lock()


def _projector(k_src: np.ndarray, k_dst: np.ndarray, pose: np.ndarray, src_hw: tuple[int, int], pad: int) -> _Projector:
    key = b"".join((k_src.tobytes(), k_dst.tobytes(), pose.tobytes(), np.asarray((*src_hw, pad), np.int64).tobytes()))
    with _CACHE_LOCK:
        hit = _CACHE.get(key)
        if hit is not None:
            _CACHE.move_to_end(key)
            return hit
    h, w = src_hw
    m = k_dst @ pose[:3, :3] @ np.linalg.inv(k_src)
    b = k_dst @ pose[:3, 3]
    s = pad + 0.5
    shift = np.array([[1, 0, s], [0, 1, s], [0, 0, 1]])  # (u, v) -> (u + s, v + s) in homogeneous form
    m, b = shift @ m, shift @ b
    us = np.arange(w, dtype=np.float64)
    vs = np.arange(h, dtype=np.float64)[:, None]
    a = np.empty((3, h, w), np.float32)
    for i in range(3):
        a[i] = m[i, 0] * us + (m[i, 1] * vs + m[i, 2])
    rows, cols = np.divmod(np.arange(h * w, dtype=np.int64), w)
    proj = _Projector(a=a, b=b.astype(np.float32), key_template=(rows << 16) | cols)
    with _CACHE_LOCK:
        _CACHE[key] = proj
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return proj


# ----------------------------------------------------------------------------------------------- passes


class _Workspace:
    """Scratch buffers for one (source size, destination size, pad), reused call after call.

    Fresh multi-megabyte arrays cost page faults on every call (more than the arithmetic at 640x480), so each
    thread keeps its own set; nothing here is returned to the caller.
    """

    def __init__(self, src_hw: tuple[int, int], dst_hw: tuple[int, int], pad: int) -> None:
        n = src_hw[0] * src_hw[1]
        hp, wp = dst_hw[0] + 2 * pad, dst_hw[1] + 2 * pad
        self.zd = np.empty(src_hw, np.float32)
        self.col = np.empty(src_hw, np.float32)
        self.row = np.empty(src_hw, np.float32)
        self.ci = np.empty(src_hw, np.int32)
        self.pix = np.empty(src_hw, np.int32)
        self.ok = np.empty(src_hw, bool)
        self.okf = np.empty(src_hw, bool)
        self.keys = np.empty(n, np.int64)
        self.zbuf = np.empty((hp, wp), np.int64)
        self.z = np.empty((hp, wp), np.float32)
        self.src = np.empty((hp, wp), np.int32)
        self.rgba = np.zeros(n + src_hw[1] + 1, np.uint32)  # W + 1 black entries first (see _colour)
        self.colour = np.empty(dst_hw, np.uint32)
        self.index = np.empty(dst_hw, np.int32)
        # Crack closing works on the image plus the first ring of the pad (see _close_cracks).
        work = (hp - 2 * (pad - 1), wp - 2 * (pad - 1))
        self.far = np.empty(work, np.float32)
        self.near = np.empty(work, np.float32)
        self.upd = np.empty(work, np.uint8)
        self.tmp = np.empty(work, np.uint8)
        self.dist = np.empty((*work, 2), np.int16)


_LOCAL = threading.local()


def _workspace(src_hw: tuple[int, int], dst_hw: tuple[int, int], pad: int) -> _Workspace:
    cache: dict[tuple[int, ...], _Workspace] = _LOCAL.__dict__.setdefault("workspaces", {})
    key = (*src_hw, *dst_hw, pad)
    ws = cache.get(key)
    if ws is None:
        if len(cache) >= _CACHE_SIZE:
            cache.pop(next(iter(cache)))
        ws = cache[key] = _Workspace(src_hw, dst_hw, pad)
    return ws


def _splat(depth: np.ndarray, proj: _Projector, ws: _Workspace) -> None:
    """Z-buffered one-pixel splat into ``ws.z`` / ``ws.src``, buffers padded by ``pad`` pixels on every side.

    Leaves ``ws.z`` float32 (H'+2p, W'+2p) with +inf where empty (the outermost ring is always empty) and
    ``ws.src`` int32 (H'+2p, W'+2p), the source pixel drawn there as ``row << 16 | column`` (two int16 lanes:
    column, row), -1 in both lanes where empty. Exact depth ties go to the lowest (row, column).
    """
    hp, wp = ws.z.shape
    a, b = proj.a, proj.b
    zd, col, row, ci, pix, ok = ws.zd, ws.col, ws.row, ws.ci, ws.pix, ws.ok
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        cv2.multiply(depth, a[2], dst=zd)
        zd += b[2]
        cv2.multiply(depth, a[0], dst=col)
        col += b[0]
        cv2.divide(col, zd, dst=col)
        cv2.multiply(depth, a[1], dst=row)
        row += b[1]
        cv2.divide(row, zd, dst=row)
        # Clamp into the padded buffer before the cast; the truncation is a floor for everything in view.
        # NaN (only from invalid points, which are zeroed below) casts to INT_MIN and is harmless.
        np.clip(col, 0, wp - 1, out=col)
        np.clip(row, 0, hp - 1, out=row)
        np.copyto(ci, col, casting="unsafe")
        np.copyto(pix, row, casting="unsafe")
    pix *= wp
    pix += ci
    # Invalid source depth (<= 0, NaN, inf, absurdly far) or points behind the destination camera: pad pixel 0.
    np.greater(depth, 0, out=ok)
    np.less(depth, _FAR, out=ws.okf)
    ok &= ws.okf
    np.greater(zd, _NEAR, out=ws.okf)
    ok &= ws.okf
    pix *= ok

    # key = float32 depth bits (high word) | source index (low word); the template already holds the index.
    keys = ws.keys
    np.copyto(keys, proj.key_template)
    keys.view(np.int32).reshape(-1, 2)[:, _HIGH] = zd.view(np.int32).ravel()
    zbuf = ws.zbuf
    zbuf.fill(_EMPTY)
    np.minimum.at(zbuf.reshape(-1), pix.reshape(-1), keys)
    # The outermost ring collected the invalid points and everything clamped from far outside the view: empty
    # it. The rest of the pad keeps true points just outside the view, so cracks at the image border close too.
    zbuf[0] = _EMPTY
    zbuf[-1] = _EMPTY
    zbuf[:, 0] = _EMPTY
    zbuf[:, -1] = _EMPTY

    # _EMPTY's words are +inf (depth) and -1 (source index), so no masking is needed to decode.
    words = zbuf.view(np.int32).reshape(hp, wp, 2)
    np.copyto(ws.z.view(np.int32), words[..., _HIGH])
    np.copyto(ws.src, words[..., 1 - _HIGH])


def _close_cracks(ws: _Workspace, pad: int, max_gap: int, tol: float) -> np.ndarray:
    """Depth-tested crack closing, in place on ``ws.z`` / ``ws.src`` (padded by ``pad > max_gap``).

    A crack is a gap between the projections of two *nearby source pixels* of one surface. For each direction
    (rows, then columns) and each pair of offsets (i, j) with i + j - 1 <= max_gap, a pixel takes the surface
    of the pixels i before and j after it when
      - their source pixels are closer (Chebyshev distance) than their i + j destination pixels: the view
        magnifies there, so the gap is a crack, not a disocclusion nor a thin gap that the source saw too;
      - their depths agree within ``tol`` (relative): one surface;
      - that surface is nearer than what the pixel holds by more than ``tol`` (holes hold +inf), which also
        hides farther points that fell into the crack.
    The new depth is the farther of the pair (the conservative choice); the source pixel (hence the colour)
    is the neighbour nearer in position, the first one on a tie. Returns a bool mask over the unpadded image:
    True where a pixel was rewritten. OpenCV does the element-wise work (its masked copies are several times
    faster than ``np.copyto(where=)``, and ``inRange`` tests both int16 lanes of the source pixel at once).
    """
    z, src = ws.z, ws.src
    # Work on the image plus one ring of the pad (which holds real points just outside the view), so that
    # cracks along the image border have partners on both sides. ``g`` = offset of that region in the buffer.
    g = pad - 1
    hd, wd = ws.far.shape
    zc = z[g : g + hd, g : g + wd]
    sc = src[g : g + hd, g : g + wd]
    lanes = src.view(np.int16).reshape(*src.shape, 2)
    far, near, upd, tmp, dist = ws.far, ws.near, ws.upd, ws.tmp, ws.dist
    filled = np.zeros((hd, wd), np.uint8)
    pairs = [(i, j) for i in range(1, max_gap + 1) for j in range(1, max_gap + 1) if i + j - 1 <= max_gap]
    grow = np.float32(1.0 + tol)
    for dy, dx in ((0, 1), (1, 0)):
        for i, j in pairs:
            sa = np.s_[g - i * dy : g - i * dy + hd, g - i * dx : g - i * dx + wd]
            sb = np.s_[g + j * dy : g + j * dy + hd, g + j * dx : g + j * dx + wd]
            za, zb = z[sa], z[sb]
            cv2.max(za, zb, dst=far)
            cv2.min(za, zb, dst=near)
            near *= grow
            cv2.compare(far, near, cv2.CMP_LE, dst=upd)  # one surface: the pair agrees within tol (inf, inf: no)
            np.multiply(far, grow, out=near)
            cv2.compare(near, zc, cv2.CMP_LT, dst=tmp)  # and it lies in front of what the pixel holds
            cv2.bitwise_and(upd, tmp, dst=upd)
            cv2.absdiff(lanes[sa], lanes[sb], dst=dist)
            reach = i + j - 1
            cv2.inRange(dist, (0, 0), (reach, reach), dst=tmp)  # magnified: source distance < i + j
            cv2.bitwise_and(upd, tmp, dst=upd)
            cv2.copyTo(far, upd, zc)
            cv2.copyTo(src[sa] if i <= j else src[sb], upd, sc)
            cv2.bitwise_or(filled, upd, dst=filled)
    return filled[1:-1, 1:-1] > 0


def _colour(rgb: np.ndarray, ws: _Workspace, pad: int) -> np.ndarray:
    """uint8 (H', W', 3) image: the colour of each pixel's source pixel, black where there is none."""
    hd, wd = ws.colour.shape
    w = rgb.shape[1]
    # Table of RGBA words with W + 1 black entries first, so that (row + 1) * W + (column + 1) indexes it and
    # the empty marker (row, column) = (-1, -1) reads black.
    rgba = ws.rgba
    cv2.cvtColor(rgb, cv2.COLOR_RGB2RGBA, dst=rgba[w + 1 :].view(np.uint8).reshape(*rgb.shape[:2], 4))
    lanes = ws.src[pad : pad + hd, pad : pad + wd].view(np.int16).reshape(hd, wd, 2)
    index = ws.index
    np.copyto(index, lanes[..., 1])  # widen before multiplying: row * W overflows int16
    index *= w
    index += lanes[..., 0]
    index += w + 1
    np.take(rgba, index, out=ws.colour)
    return cv2.cvtColor(ws.colour.view(np.uint8).reshape(hd, wd, 4), cv2.COLOR_RGBA2RGB)


# ----------------------------------------------------------------------------------------------- public


def reproject(
    rgb: np.ndarray,
    depth: np.ndarray,
    K_src: np.ndarray,
    K_dst: np.ndarray,
    T_dst_src: np.ndarray,
    dst_size: tuple[int, int],
    *,
    max_gap: int = 2,
    depth_tolerance: float = 0.03,
    visibility_check: bool = False,
    interpolation: str = "nearest",
    parallel: bool = False,
) -> Reprojection:
    """Re-render an RGB-D image from the source camera into the destination camera (paper eq. 1).

    Args:
        rgb: uint8 (H, W, 3) RGB image of the source (shifted) camera.
        depth: float (H, W) or (H, W, 1) z-depth in metres aligned with ``rgb``; values <= 0, NaN or inf are
            invalid and ignored. Converted to float32.
        K_src: 3x3 pinhole intrinsics of the source camera (OpenCV convention, pixel centres at integers).
        K_dst: 3x3 pinhole intrinsics of the destination (training) camera.
        T_dst_src: 4x4 rigid transform taking source-camera points to destination-camera points (metres).
        dst_size: ``(height, width)`` of the destination image in pixels (numpy order, like ``image.shape[:2]``).
        max_gap: widest crack, in destination pixels, that crack closing bridges (0 disables it; the output is
            then the plain one-pixel z-buffered splat).
        depth_tolerance: relative depth agreement that makes two pixels one surface (0.03 = 3 %), and the margin
            by which a surface must be nearer to cover a pixel during crack closing.
        visibility_check: also drop to holes the pixels the destination camera may not really see: its line of
            sight passes behind a surface the source camera observed, where an unseen occluder may be
            (:func:`r2c.runtime.visibility.unseen_occlusion`; 1-2.5 ms at 224x224). Off = the plain z-buffer, which
            shows the background through surfaces the source camera never saw.
        interpolation: ``"nearest"``: each pixel shows its splatted (or crack-closing) source pixel's colour.
            ``"bilinear"``: its surface point is projected back into the source and the colour read there at
            sub-pixel precision where the four source pixels around it are that one surface
            (:func:`r2c.runtime.resample.resample_colours`; texture edges stay in place; ~1 ms at 224x224).
            Validity and depth are the same either way.
        parallel: with both the visibility check and ``"bilinear"``, run the check on a worker thread beside the
            sub-pixel colour (:mod:`r2c.runtime.beside`; ~1.3 ms less at 224x224 when a second core is free, a
            little more when it is not). The output is the same either way.

    Returns:
        :class:`Reprojection` with ``image`` uint8 (H', W', 3), ``valid`` bool (H', W'), ``depth`` float32
        (H', W') in metres (0 where invalid) and ``filled`` bool (H', W').

    Raises:
        R2CError: on an empty image, a wrong shape, dtype or non-finite/non-rigid calibration.

    Warns:
        DepthUnitWarning: when the median valid depth is beyond 20 m (millimetres passed as metres?).
    """
    rgb, depth = _check_images(rgb, depth)
    warn_if_not_metres(depth, stacklevel=2)
    k_src = _check_intrinsics("K_src", K_src)
    k_dst = _check_intrinsics("K_dst", K_dst)
    pose = _check_pose(T_dst_src)
    dst_hw = _check_size(dst_size)
    if not isinstance(max_gap, int) or max_gap < 0:
        raise R2CError(f"max_gap must be a non-negative integer, got {max_gap!r}.")
    if not 0 < depth_tolerance < 1:
        raise R2CError(f"depth_tolerance must be in (0, 1), got {depth_tolerance!r}.")
    if interpolation not in INTERPOLATIONS:
        raise R2CError(f"interpolation takes one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}.")

    pad = max_gap + 1
    proj = _projector(k_src, k_dst, pose, rgb.shape[:2], pad)
    ws = _workspace(rgb.shape[:2], dst_hw, pad)
    _splat(depth, proj, ws)
    no_fill = np.zeros(dst_hw, bool)
    filled = _close_cracks(ws, pad, max_gap, depth_tolerance) if max_gap else no_fill
    inner = np.s_[pad : pad + dst_hw[0], pad : pad + dst_hw[1]]
    z = ws.z[inner]
    valid = z < np.inf
    # THRESH_TOZERO_INV keeps values <= the threshold and zeroes the rest: +inf (empty) -> 0.
    _, depth_out = cv2.threshold(z, float(np.finfo(np.float32).max), 0.0, cv2.THRESH_TOZERO_INV)
    image = _colour(rgb, ws, pad)
    bilinear = interpolation == "bilinear"
    # The check only reads depth and validity, the sub-pixel colour only writes colours, pixel by pixel: colouring
    # first and then dropping the hidden pixels gives what dropping first would, and lets the two overlap.
    check, hidden = None, None
    if visibility_check and parallel and bilinear:
        check = run_beside(unseen_occlusion, depth, k_src, depth_out, valid, k_dst, pose, tolerance=depth_tolerance)
    elif visibility_check:
        hidden = unseen_occlusion(depth, k_src, depth_out, valid, k_dst, pose, tolerance=depth_tolerance)
    if bilinear:
        resample_colours(image, valid, depth_out, rgb, depth, k_src, k_dst, pose, depth_tolerance)
    if check is not None:
        hidden = check.result()
    if hidden is not None:
        valid &= ~hidden
        image[hidden] = 0
        depth_out[hidden] = 0.0
        filled = filled & ~hidden
    return Reprojection(image=image, valid=valid, depth=depth_out, filled=filled)
