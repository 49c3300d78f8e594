"""A severity-controlled model of real RGB-D depth errors (numpy + OpenCV only: no torch).

Simulator depth is perfect; a structured-light or active-stereo camera (RealSense D4xx, Azure Kinect in its
wide modes, ZED) is not. This module corrupts a clean z-depth map the way such a sensor does, so that shift sets
(`r2c libero shifts --depth-noise S`) and training pairs (``GeometricConfig.depth_noise``) can show it. One
``severity`` in [0, 1] scales every effect linearly from none (0: the depth is returned unchanged) to a poor
sensor in poor conditions (1); the per-effect strengths below are the values at severity 1.

The effects, in the order they are applied:

1. **Axial noise growing with distance.** A stereo camera measures disparity ``d = f b / z`` (focal length f in
   pixels, baseline b) with a roughly constant sub-pixel error; propagated to depth that is
   ``sigma_z = z^2 sigma_d / (f b)``, so the error grows with the square of the distance. We write it as
   ``sigma_z(z) = sigma_1m z^2`` with ``sigma_1m`` the error at 1 m. Published characterisations put good
   sensors at roughly 1-2 mm at 1 m (0.1-0.2 %; e.g. Kinect v1 fits and the D435's subpixel spec); the default
   at severity 1, 6 mm, is a poor one (a typical sensor is severity 0.2-0.3). A share of the noise is spatially
   correlated (blurred over a few pixels), as block matching makes it, the rest is per pixel.
2. **Disparity quantisation.** Disparity comes in sub-pixel steps, so depth takes discrete values whose spacing
   also grows as z^2: inverse depth is rounded to steps of ``quant_1m`` (the depth step at 1 m, metres).
3. **Flying pixels.** At a depth discontinuity a pixel mixes the foreground and the background (edge-preserving
   filters and mixed pixels do this), landing between the two surfaces: such edge pixels get a depth drawn
   uniformly between the local nearest and farthest depth (3x3).
4. **Holes.** (a) The stereo shadow: background just outside a foreground silhouette is seen by one imager only
   and comes back empty (a band ``edge_band`` of the image size wide); (b) dark surfaces (luma under
   ``dark_level``) absorb the projected pattern; (c) shiny or saturated surfaces (any channel at or above
   ``bright_level``) reflect it away; (d) a small random dropout everywhere. Holes come in clumps, not single
   pixels: each kind is a blurred random field thresholded to the wanted share.
5. **Colour/depth misregistration.** The depth image is registered to the colour camera with an imperfect
   extrinsic calibration: the whole depth map is displaced by a sub-pixel to few-pixel offset in a random
   direction (``misregistration`` of the image's larger side) against the RGB, nearest-neighbour resampled
   (exposed borders are invalid).

Effects that depend on image structure use the RGB (holes on dark and bright pixels) and relative depth jumps
(``edge_jump``), so the model works at any resolution and scale; band widths and shifts are fractions of the
image size, so a 128x128 render and a 640x480 one look alike. The output is float32 metres with 0 = invalid.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from r2c.errors import R2CError


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Strength of each effect at severity 1 (all scale linearly with ``severity``; 0 turns the model off).

    severity: in [0, 1], the one knob; 0 returns the input unchanged.
    sigma_1m: axial noise standard deviation at 1 m (metres); it grows as z^2.
    correlated_share: share of the axial noise variance that is spatially correlated.
    correlation: blur width of the correlated part, as a share of the image's larger side.
    quant_1m: disparity step expressed as the depth step at 1 m (metres); it also grows as z^2.
    edge_jump: relative depth jump (max/min - 1 over 3x3) that makes a depth discontinuity.
    flying: share of discontinuity pixels turned into flying pixels.
    edge_band: width of the stereo-shadow band on the background side, as a share of the larger side.
    edge_holes: share of that band that comes back empty.
    dark_level, dark_holes: luma (0-255) under which a surface is dark, and the share of dark pixels lost.
    bright_level, bright_holes: channel value at or above which a pixel is saturated/specular, share lost.
    dropout: share of all pixels lost at random (in clumps).
    clump: size of the hole clumps, as a share of the larger side.
    misregistration: largest depth-to-RGB offset, as a share of the larger side (0.006: 0.8 px at 128, 3.8 at
        640).
    """

    severity: float = 0.0
    sigma_1m: float = 0.006
    correlated_share: float = 0.5
    correlation: float = 0.02
    quant_1m: float = 0.004
    edge_jump: float = 0.05
    flying: float = 0.6
    edge_band: float = 0.012
    edge_holes: float = 0.8
    dark_level: float = 25.0
    dark_holes: float = 0.8
    bright_level: float = 250.0
    bright_holes: float = 0.8
    dropout: float = 0.01
    clump: float = 0.01
    misregistration: float = 0.006

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.severity) <= 1.0:
            raise R2CError(f"depth noise severity must be in [0, 1], got {self.severity!r}.")
        for name in ("flying", "edge_holes", "dark_holes", "bright_holes", "dropout", "correlated_share"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise R2CError(f"depth noise {name} is a share and must be in [0, 1], got {getattr(self, name)!r}.")


def config_record(config: DepthNoiseConfig) -> dict[str, Any]:
    """The configuration as a JSON-serialisable dict."""
    return asdict(config)


def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def _clumps(rng: np.random.Generator, shape: tuple[int, int], share: float, width: float) -> np.ndarray:
    """bool (H, W): about ``share`` of the pixels True, in blobs about ``width`` pixels across."""
    if share <= 0:
        return np.zeros(shape, bool)
    field = rng.standard_normal(shape).astype(np.float32)
    if width > 0.5:
        field = cv2.GaussianBlur(field, (0, 0), sigmaX=width / 2, borderType=cv2.BORDER_REFLECT)
    # Threshold at the (1 - share) quantile: exactly the wanted share, whatever the blur did to the spread.
    return field > np.quantile(field, 1.0 - min(share, 1.0))


def _local_min_max(depth: np.ndarray, valid: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest valid depth in the (2r+1)^2 window of each pixel (inf / 0 where none is valid)."""
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    lo = cv2.erode(np.where(valid, depth, np.inf).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    hi = cv2.dilate(np.where(valid, depth, 0).astype(np.float32), kernel, borderType=cv2.BORDER_REPLICATE)
    return lo, hi


def add_depth_noise(
    depth: np.ndarray,
    rgb: np.ndarray | None,
    rng: np.random.Generator,
    config: DepthNoiseConfig,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Corrupt a clean z-depth map like a real RGB-D sensor (see the module docstring).

    Args:
        depth: float (H, W) or (H, W, 1) z-depth in metres; <= 0, NaN, inf are invalid.
        rgb: uint8 (H, W, 3) RGB aligned with ``depth`` (dark and saturated pixels lose depth), or None (no
            appearance-driven holes).
        rng: the random generator (the caller seeds it; the result is a function of it and the inputs).
        config: the model; ``config.severity`` scales every effect.

    Returns:
        (noisy float32 (H, W) metres with 0 = invalid, drawn parameters: JSON-serialisable dict with the
        severity, the effective strengths, the misregistration offset in pixels and the share of pixels each
        effect touched). At severity 0 the depth is returned unchanged (a float32 copy) and ``rng`` is not used.
    """
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2 or depth.dtype.kind != "f":
        raise R2CError(f"depth must be a float (H, W) array in metres, got {depth.dtype} of shape {depth.shape}.")
    h, w = depth.shape
    if rgb is not None and (rgb.dtype != np.uint8 or rgb.shape != (h, w, 3)):
        raise R2CError(f"rgb must be uint8 ({h}, {w}, 3) aligned with the depth, got {rgb.dtype} {rgb.shape}.")
    s = float(config.severity)
    if s == 0.0:
        return depth.astype(np.float32, copy=True), {"severity": 0.0}
    side = max(h, w)
    valid = _valid(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    params: dict[str, Any] = {"severity": s}

    # 1. Axial noise, sigma = s * sigma_1m * z^2, part of it smooth.
    sigma_1m = s * config.sigma_1m
    white = rng.standard_normal((h, w)).astype(np.float32)
    smooth = rng.standard_normal((h, w)).astype(np.float32)
    width = max(config.correlation * side, 0.5)
    smooth = cv2.GaussianBlur(smooth, (0, 0), sigmaX=width, borderType=cv2.BORDER_REFLECT)
    smooth /= max(float(smooth.std()), 1e-12)  # unit variance again after the blur
    c = config.correlated_share
    unit = np.sqrt(1.0 - c) * white + np.sqrt(c) * smooth
    z = z + unit * (sigma_1m * z * z)
    params["sigma_1m_m"] = round(sigma_1m, 9)

    # 2. Disparity quantisation: inverse depth rounded to steps of q (1/m), the depth step at 1 m being q.
    q = s * config.quant_1m
    if q > 0:
        with np.errstate(divide="ignore"):
            inv = np.where(valid, 1.0 / np.maximum(z, 1e-6), 0)
        steps = np.maximum(np.rint(inv / q), 1.0)  # never round a surface to infinity
        z = np.where(valid, 1.0 / (steps * q), 0).astype(np.float32)
    params["quant_1m_m"] = round(q, 9)
    z = np.where(valid & (z > 1e-4), z, 0).astype(np.float32)
    valid = z > 0

    # 3. Flying pixels on discontinuities of the clean depth (the noise must not create edges of its own).
    clean = np.where(_valid(depth), depth, 0).astype(np.float32)
    lo, hi = _local_min_max(clean, _valid(depth), 1)
    edge = valid & np.isfinite(lo) & (hi > lo * (1.0 + config.edge_jump))
    flying = edge & (rng.random((h, w)) < s * config.flying)
    t = rng.random((h, w)).astype(np.float32)
    z = np.where(flying, lo + t * (hi - lo), z).astype(np.float32)
    params["flying_fraction"] = round(float(flying.mean()), 6)

    # 4. Holes: stereo shadow (background beside a nearer surface), dark, bright, random dropout.
    clump = max(config.clump * side, 1.0)
    band = max(1, round(s * config.edge_band * side))
    near, _ = _local_min_max(clean, _valid(depth), band)
    shadow = _valid(depth) & (clean > near * (1.0 + config.edge_jump))
    holes = shadow & _clumps(rng, (h, w), s * config.edge_holes, clump)
    params["edge_band_px"] = band
    if rgb is not None:
        luma = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        dark = luma < config.dark_level
        bright = rgb.max(axis=2) >= config.bright_level
        holes |= dark & _clumps(rng, (h, w), s * config.dark_holes, clump)
        holes |= bright & _clumps(rng, (h, w), s * config.bright_holes, clump)
        params["dark_fraction"] = round(float(dark.mean()), 6)
        params["bright_fraction"] = round(float(bright.mean()), 6)
    holes |= _clumps(rng, (h, w), s * config.dropout, clump)
    z[holes] = 0
    params["hole_fraction"] = round(float((holes & valid).mean()), 6)

    # 5. Misregistration: the depth map slides against the RGB by a small offset (nearest neighbour).
    angle = rng.uniform(0, 2 * np.pi)
    reach = s * config.misregistration * side * np.sqrt(rng.uniform(0, 1))  # uniform over the disc
    dx, dy = float(reach * np.cos(angle)), float(reach * np.sin(angle))
    if abs(dx) >= 0.5 or abs(dy) >= 0.5:
        shift = np.float32([[1, 0, dx], [0, 1, dy]])
        z = cv2.warpAffine(z, shift, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    params["misregistration_px"] = [round(dx, 4), round(dy, 4)]
    params["invalid_fraction"] = round(float((z <= 0).mean()), 6)
    return z, params


def noisy_depth(
    depth: np.ndarray, rgb: np.ndarray | None, severity: float, seed: int | list[int], **overrides: float
) -> tuple[np.ndarray, dict[str, Any]]:
    """:func:`add_depth_noise` with the default model at ``severity``, seeded by ``seed`` (an int or a list of
    ints for :func:`numpy.random.default_rng`); ``overrides`` replace :class:`DepthNoiseConfig` fields."""
    config = DepthNoiseConfig(severity=float(severity), **overrides)
    return add_depth_noise(depth, rgb, np.random.default_rng(seed), config)
