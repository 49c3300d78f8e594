"""`r2c bench reproject`: r2c.runtime.reproject against a straightforward vectorised numpy implementation.

Both implement the same thing (equation 1, packed-key z-buffer, the same crack closing), so the figures compare
implementations, and the run also reports how many pixels the two outputs agree on. Scenes are synthetic RGB-D
(a table plane and boxes 0.5-1.2 m away, as in FACTS.md) at 256x256 and 640x480, seen from two shifted poses:
a small rotation + translation, and one 0.3 m closer to the scene (magnified: where crack closing matters).

    r2c bench reproject [--sizes 256x256 640x480] [--repeats 30] [--json FILE]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from r2c.atomic import atomic_write_json, check_output_file
from r2c.errors import R2CError
from r2c.runtime.reproject import Reprojection, reproject

# ----------------------------------------------------------------------------------------------- scenes


def rotation(deg: tuple[float, float, float]) -> np.ndarray:
    """Rotation matrix R = Rx Ry Rz for angles in degrees."""
    rx, ry, rz = np.deg2rad(deg)
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    return (
        np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        @ np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    )


def rigid(deg: tuple[float, float, float], t: tuple[float, float, float]) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation(deg), t
    return out


def synthetic_scene(h: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb uint8 (h, w, 3), depth float32 (h, w) metres, K 3x3): a tilted table plane with six boxes.

    Focal length 525 px at 640x480 (a Kinect-like camera), scaled with the width; textured so that colour
    errors show. About 2 % of the depth is missing (0), as a real sensor's is.
    """
    rng = np.random.default_rng(seed)
    f = 525.0 * w / 640.0
    k = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    # Table: depth grows towards the top of the image (a plane seen from above and in front).
    depth = 1.2 + 0.5 * (h - 1 - v) / max(h - 1, 1)
    rgb = np.empty((h, w, 3), np.uint8)
    checker = ((u // (w / 16)).astype(int) + (v // (h / 12)).astype(int)) % 2
    rgb[..., 0] = 90 + 60 * checker
    rgb[..., 1] = 70 + 40 * checker
    rgb[..., 2] = (40 + 30 * np.sin(u / 7.0) ** 2).astype(np.uint8)
    for _ in range(6):
        bw, bh = rng.uniform(0.08, 0.2) * w, rng.uniform(0.08, 0.2) * h
        x0, y0 = rng.uniform(0, w - bw), rng.uniform(0.2 * h, h - bh)
        inside = (u >= x0) & (u < x0 + bw) & (v >= y0) & (v < y0 + bh)
        z = rng.uniform(0.5, 1.2)
        depth[inside] = np.minimum(depth[inside], z)
        rgb[inside] = rng.integers(30, 255, 3)
    depth = depth.astype(np.float32)
    depth[rng.random((h, w)) < 0.02] = 0.0
    return rgb, depth, k


POSES: dict[str, np.ndarray] = {
    "shift": rigid((3, -5, 2), (0.05, -0.02, 0.03)),  # FACTS.md's pose: 3/-5/2 deg, 5/-2/3 cm
    "closer": rigid((2, 3, 0), (0.02, 0.0, -0.3)),  # 0.3 m towards the scene: magnified, cracks
}


# ----------------------------------------------------------------------------------------------- baseline


def reproject_numpy(
    rgb: np.ndarray,
    depth: np.ndarray,
    K_src: np.ndarray,
    K_dst: np.ndarray,
    T_dst_src: np.ndarray,
    dst_size: tuple[int, int],
    max_gap: int = 2,
    depth_tolerance: float = 0.03,
) -> Reprojection:
    """The reference: a straightforward vectorised numpy version of :func:`r2c.runtime.reproject`.

    Written the obvious way (float64 points through K^-1, R, t and K; compaction by boolean indexing; the packed
    int64 key reduced with ``np.minimum.at``; crack closing with ``np.where`` on shifted copies), with the
    same semantics, so it is both the speed baseline and a cross-check of the optimised version.
    """
    h, w = depth.shape
    hd, wd = dst_size
    v, u = np.mgrid[0:h, 0:w]
    z = depth.astype(np.float64).ravel()
    ok = np.isfinite(z) & (z > 0) & (z < 1e6)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)])[:, ok]
    points = np.linalg.inv(K_src) @ pix * z[ok]
    points = T_dst_src[:3, :3] @ points + T_dst_src[:3, 3:4]
    proj = K_dst @ points
    zd = proj[2]
    front = zd > 1e-4
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.floor(proj[0] / zd + 0.5)
        row = np.floor(proj[1] / zd + 0.5)
    src_index = np.flatnonzero(ok)
    pad = max_gap + 1
    inside = front & (col >= -pad) & (col < wd + pad) & (row >= -pad) & (row < hd + pad)
    col, row, zd, src_index = col[inside] + pad, row[inside] + pad, zd[inside], src_index[inside]
    hp, wp = hd + 2 * pad, wd + 2 * pad
    target = (row * wp + col).astype(np.int64)
    key = (zd.astype(np.float32).view(np.int32).astype(np.int64) << 32) | src_index
    empty = np.iinfo(np.int64).max
    buf = np.full(hp * wp, empty, np.int64)
    np.minimum.at(buf, target, key)
    buf = buf.reshape(hp, wp)
    zbuf = np.where(buf == empty, np.inf, (buf >> 32).astype(np.int32).view(np.float32)).astype(np.float32)
    src = np.where(buf == empty, -1, buf & 0xFFFFFFFF)
    zbuf[[0, -1]], zbuf[:, [0, -1]] = np.inf, np.inf
    src[[0, -1]], src[:, [0, -1]] = -1, -1
    filled = np.zeros((hp, wp), bool)
    src_row, src_col = np.where(src >= 0, src // w, -1), np.where(src >= 0, src % w, -1)
    g = pad - 1
    for dy, dx in ((0, 1), (1, 0)):
        for i in range(1, max_gap + 1):
            for j in range(1, max_gap + 1):
                if i + j - 1 > max_gap:
                    continue
                za, zb = np.roll(zbuf, (i * dy, i * dx), (0, 1)), np.roll(zbuf, (-j * dy, -j * dx), (0, 1))
                ra, rb = np.roll(src_row, (i * dy, i * dx), (0, 1)), np.roll(src_row, (-j * dy, -j * dx), (0, 1))
                ca, cb = np.roll(src_col, (i * dy, i * dx), (0, 1)), np.roll(src_col, (-j * dy, -j * dx), (0, 1))
                far, near = np.maximum(za, zb), np.minimum(za, zb)
                grow = np.float32(1 + depth_tolerance)
                same = far <= near * grow
                nearer = far * grow < zbuf
                close = (np.abs(ra - rb) <= i + j - 1) & (np.abs(ca - cb) <= i + j - 1)
                upd = same & nearer & close
                region = np.zeros_like(upd)
                region[g : hp - g, g : wp - g] = True
                upd &= region
                zbuf = np.where(upd, far, zbuf)
                src_row = np.where(upd, ra if i <= j else rb, src_row)
                src_col = np.where(upd, ca if i <= j else cb, src_col)
                filled |= upd
    inner = np.s_[pad : pad + hd, pad : pad + wd]
    zbuf, src_row, src_col, filled = zbuf[inner], src_row[inner], src_col[inner], filled[inner]
    valid = np.isfinite(zbuf)
    image = np.zeros((hd, wd, 3), np.uint8)
    image[valid] = rgb[src_row[valid], src_col[valid]]
    return Reprojection(image=image, valid=valid, depth=np.where(valid, zbuf, 0).astype(np.float32), filled=filled)


# ----------------------------------------------------------------------------------------------- timing


def time_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> dict[str, float]:
    """Median, p10 and p90 wall-clock milliseconds of ``fn()`` over ``repeats`` calls (after ``warmup``)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return {
        "median_ms": float(np.median(times)),
        "p10_ms": float(np.percentile(times, 10)),
        "p90_ms": float(np.percentile(times, 90)),
    }


MAX_SIDE = 8192  # pixels: a larger synthetic scene would only run out of memory


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"size must look like 640x480 (width x height), got {text!r}") from err
    return h, w


def run(sizes: Sequence[tuple[int, int]], repeats: int, max_gap: int = 2) -> dict[str, Any]:
    """Time baseline / splat-only / default at every size and pose; returns the JSON-able results."""
    results: dict[str, Any] = {"max_gap": max_gap, "cases": []}
    for h, w in sizes:
        rgb, depth, k = synthetic_scene(h, w)
        for pose_name, pose in POSES.items():
            args = (rgb, depth, k, k, pose, (h, w))
            few = max(3, repeats // 5)  # the baseline is slow; fewer calls
            base = reproject_numpy(*args, max_gap=max_gap)
            fast = reproject(*args, max_gap=max_gap)
            agree = float(np.mean(np.all(base.image == fast.image, axis=-1) & (base.valid == fast.valid)))
            case = {
                "size": f"{w}x{h}",
                "pose": pose_name,
                "holes_splat_only": reproject(*args, max_gap=0).hole_fraction,
                "holes": fast.hole_fraction,
                "agreement_with_baseline": agree,
                "numpy_baseline_splat_only": time_ms(lambda a=args: reproject_numpy(*a, max_gap=0), few),
                "numpy_baseline": time_ms(lambda a=args: reproject_numpy(*a, max_gap=max_gap), few),
                "r2c_splat_only": time_ms(lambda a=args: reproject(*a, max_gap=0), repeats),
                "r2c": time_ms(lambda a=args: reproject(*a, max_gap=max_gap), repeats),
            }
            case["speedup"] = case["numpy_baseline"]["median_ms"] / case["r2c"]["median_ms"]
            base_splat = case["numpy_baseline_splat_only"]["median_ms"]
            case["speedup_splat_only"] = base_splat / case["r2c_splat_only"]["median_ms"]
            results["cases"].append(case)
    return results


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="r2c bench reproject", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", type=_size, default=[(256, 256), (480, 640)],
                        help="W x H sizes (default: 256x256 640x480)")
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per case (default %(default)s)")
    parser.add_argument("--max-gap", type=int, default=2, help="crack closing reach (default %(default)s)")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args(list(argv))
    bad = [f"{w}x{h}" for h, w in args.sizes if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE)]
    if bad:
        raise R2CError(f"--sizes {bad[0]}: width and height must be 1 to {MAX_SIDE} pixels.")
    if args.repeats < 1 or args.max_gap < 0:
        raise R2CError(f"--repeats must be at least 1 and --max-gap at least 0, got {args.repeats} and "
                       f"{args.max_gap}.")
    check_output_file(args.json, "--json")  # before the run: a read-only or full disk is found now
    results = run(args.sizes, args.repeats, args.max_gap)
    print(f"{'size':>8} {'pose':>7} | {'splat only: numpy':>17} {'r2c':>7} {'x':>5} | {'crack closing: numpy':>20} "
          f"{'r2c':>7} {'x':>5} | {'holes 1px':>9} {'holes':>6} {'agree':>7}")
    for c in results["cases"]:
        med = {k: c[k]["median_ms"] for k in ("numpy_baseline_splat_only", "r2c_splat_only", "numpy_baseline", "r2c")}
        print(
            f"{c['size']:>8} {c['pose']:>7} | {med['numpy_baseline_splat_only']:17.2f} {med['r2c_splat_only']:7.2f} "
            f"{c['speedup_splat_only']:5.1f} | {med['numpy_baseline']:20.2f} {med['r2c']:7.2f} {c['speedup']:5.1f} | "
            f"{c['holes_splat_only']:9.1%} {c['holes']:6.1%} {c['agreement_with_baseline']:7.2%}"
        )
    print("(median milliseconds; numpy = the same algorithm written straightforwardly; agree = pixels identical "
          "to the numpy reference)")
    if args.json:
        atomic_write_json(args.json, results)
    return 0
