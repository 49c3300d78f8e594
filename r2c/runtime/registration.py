"""Geometric registration of the moved camera's depth against the training camera's reference depths
(numpy + OpenCV only: OpenCV's FLANN kd-trees for nearest neighbours, vectorised numpy for the rest).

    moved depth  ──back-project, 2 cm voxels, normals, FPFH──┐
    references' depths ──the same, pooled (one target)───────┴─ feature matches (nearest + mutual)
    ──RANSAC on triplets of matches (edge-length pruning, Kabsch, several seeds)──> a few distinct poses
    ──point-to-plane ICP (Tukey), coarse on the 2 cm clouds, fine by projecting into each reference's depth
      image──> refined poses
    ──agreement: the moved RGB-D re-rendered into the training camera; share of the nominal image whose depth
      and colour agree with a reference, and the colour correlation there──> the pick, and the check

Why geometry beside appearance: a camera moved 0.5-0.9 m sees the same table from so far round that few image
features still match, but the table, the walls and the fixtures keep their shape; the references' depth (a
recording's depth stream, or a real RGB-D camera's at the nominal place) lets their shapes be registered.

Every point is in metres; a cloud lives in the camera frame of the depth it came from (OpenCV axes). Poses are
``T_dst_src`` (4x4 float64): moved (source) camera -> training (destination) camera.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np

from r2c.runtime.reproject import reproject

# ------------------------------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class RegistrationConfig:
    """Settings of the geometric path (chosen on the development shift set, never on held-out views).

    Distances are metres. ``max_depth``: depth beyond it is ignored (far walls carry little and cost time).
    Features: ``feature_voxel`` voxels, normals from ``normal_k`` neighbours, FPFH over ``feature_radius``
    (at most ``feature_k`` neighbours). Global match: ``ransac_iterations`` triplets per seed in ``seeds``,
    match inliers within ``ransac_distance``, triplet edges within ``edge_ratio`` of each other; the best
    ``hypotheses`` distinct poses go on. ICP: ``coarse_iterations`` on the voxel clouds with Tukey scale
    ``coarse_tukey``, then ``fine_iterations`` against each reference depth image with ``fine_tukey`` on
    every ``fine_stride``-th pixel of the moved depth. Agreement: depths within ``depth_tolerance`` +
    ``depth_relative`` x z, grey levels within ``colour_levels``. Acceptance: at least ``min_share`` of the
    nominal image agrees in depth and colour, colour correlation at least ``min_correlation``, the re-refinement
    against each reference alone within ``consistency_deg`` / ``consistency_m`` of the joint pose, and a
    point-to-plane system whose weakest direction keeps at least ``min_constraint`` of its strongest (a plane
    alone leaves three directions free).
    """

    max_depth: float = 3.0
    feature_voxel: float = 0.02
    normal_k: int = 16
    feature_radius: float = 0.1
    feature_k: int = 48
    ransac_iterations: int = 6000
    seeds: tuple[int, ...] = (0, 1, 2)
    ransac_distance: float = 0.03
    edge_ratio: float = 0.9
    hypotheses: int = 4
    coarse_iterations: int = 12
    coarse_points: int = 3000
    coarse_tukey: float = 0.03
    fine_iterations: int = 15
    fine_tukey: float = 0.01
    fine_stride: int = 2
    depth_tolerance: float = 0.01
    depth_relative: float = 0.01
    colour_levels: float = 20.0
    min_share: float = 0.10
    min_correlation: float = 0.7
    # Each reference alone carries what moved between its moment and the view (objects, the arm, fixtures placed a
    # centimetre elsewhere). At 1.5 deg / 30 mm the check refused 9 right poses (within 0.25 deg / 10 mm) of the
    # 320 development views, at 1.0-1.55x those limits, in scenes with many objects placed anew; the wrong
    # minima it had been set against are now refused by the degeneracy test first, and no pose of those views
    # more than 2 deg or 5 cm off passed at 2x. 1.5x of the old limits keeps a margin (on the fresh held-out set it
    # let in 8 right poses and 2 wrong ones: docs/runtime.md).
    consistency_deg: float = 2.25
    consistency_m: float = 0.045
    min_constraint: float = 1e-4
    # A clear match passes with less agreement: from far, the moved camera sees little of the training view (a
    # quarter of it at 0.9 m) and under other light, so a right pose can agree on only 5-9 % of it. Clear means
    # at least ``clear_min_support`` other starts (RANSAC seeds, appearance poses) end within 2 deg / 2 cm of the
    # pick and no pose farther away scores above ``clear_max_rival`` of it. On the development views the three
    # right poses refused for < 10 % had no rival at all; the wrong picks had rivals at 0.70-0.86.
    clear_min_share: float = 0.05
    clear_min_correlation: float = 0.45
    clear_max_rival: float = 0.25
    clear_min_support: int = 2


# ------------------------------------------------------------------------------------------------- geometry


def backproject(depth: np.ndarray, K: np.ndarray, max_depth: float, stride: int = 1) -> np.ndarray:
    """float64 (N, 3) points of every ``stride``-th pixel of ``depth`` (float (H, W) metres) with a valid depth
    below ``max_depth``, in the camera frame of intrinsics ``K`` (3, 3)."""
    d = depth[::stride, ::stride].astype(np.float64)
    vs, us = np.nonzero(np.isfinite(d) & (d > 0) & (d < max_depth))
    z = d[vs, us]
    u, v = us * stride, vs * stride
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=1)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """float64 (M, 3): the mean of ``points`` (N, 3) in each occupied cube of side ``voxel`` metres."""
    if len(points) == 0:
        return points.reshape(0, 3)
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    out = np.zeros((len(counts), 3))
    for axis in range(3):
        out[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(counts))
    return out / counts[:, None]


class _Tree:
    """Exact nearest neighbours of 3D points through OpenCV's FLANN single kd-tree (float32 inside).

    FLANN's randomised kd-trees (``algorithm`` 1) search approximately within a budget of ``checks`` and draw their
    splits from OpenCV's global RNG: the neighbourhoods behind normals and FPFH were then not the nearest points
    (none of the 48-neighbour lists of a 6600-point LIBERO cloud came out exact), and an estimate depended on how
    many trees had been built before it in the process. The single tree is exact, deterministic and faster in 3D.
    """

    def __init__(self, points: np.ndarray) -> None:
        self.data = np.ascontiguousarray(points, np.float32)
        self.index = cv2.flann_Index(self.data, {"algorithm": 4, "leaf_max_size": 10})

    def knn(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices int (N, k), squared distances float (N, k)) of the ``k`` nearest points to ``query``."""
        k = min(k, len(self.data))
        idx, sqd = self.index.knnSearch(np.ascontiguousarray(query, np.float32), k, params={})
        return idx.reshape(len(query), k).astype(np.int64), sqd.reshape(len(query), k).astype(np.float64)


FEATURE_TREE_SEED = 0  # OpenCV RNG seed of the feature kd-trees' random splits (see _FeatureIndex)


class _FeatureIndex:
    """Nearest rows of a feature table float (M, F) (L2): FLANN's four randomised kd-trees, 64 checks, at the nearest
    distance for ~98 % of FPFH queries (many FPFH rows tie) and 2.7x faster than the exact brute-force matcher. The
    trees' splits are drawn from OpenCV's global RNG, which is seeded here so that the index, and every answer,
    depends on the features alone (it resets the calling thread's cv2 RNG)."""

    def __init__(self, features: np.ndarray) -> None:
        cv2.setRNGSeed(FEATURE_TREE_SEED)
        self.index = cv2.flann_Index(np.ascontiguousarray(features, np.float32), {"algorithm": 1, "trees": 4})

    def nearest(self, query: np.ndarray) -> np.ndarray:
        """Index int (N,) of a nearest row to every row of ``query`` (N, F)."""
        idx, _ = self.index.knnSearch(np.ascontiguousarray(query, np.float32), 1, params={"checks": 64})
        return idx.reshape(len(query)).astype(np.int64)


def nearest_features(query: np.ndarray, data: np.ndarray) -> np.ndarray:
    """Index int (N,) of a nearest row of ``data`` (M, F) to every row of ``query`` (N, F) (see _FeatureIndex)."""
    return _FeatureIndex(data).nearest(query)


class _VoxelHash:
    """Nearest neighbours of a voxel-downsampled cloud (one point per cell of side ``cell``) by looking up the
    cells around a query in a dense grid of point indices: exact within ``reach`` cells, one gather for all of
    them (FLANN's kd-tree took most of the ICP's time for single neighbours)."""

    def __init__(self, points: np.ndarray, cell: float, margin: int = 3) -> None:
        self.points, self.cell = points, cell
        cells = np.floor(points / cell).astype(np.int64)
        self.lo = cells.min(axis=0) - margin
        self.shape = tuple(int(x) for x in cells.max(axis=0) + margin + 1 - self.lo)
        self.grid = np.full(self.shape, -1, np.int32)
        c = cells - self.lo
        self.grid[c[:, 0], c[:, 1], c[:, 2]] = np.arange(len(points), dtype=np.int32)

    def nearest(self, query: np.ndarray, reach: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(index int (N,), squared distance (N,)) of the nearest cloud point among the cells within ``reach``
        of each query's cell; index -1 and distance inf where none is, or where those cells leave the grid (a
        query more than ``margin - reach`` cells beyond the cloud's bounding box)."""
        base = np.floor(query / self.cell).astype(np.int64) - self.lo
        inside = np.all((base >= reach) & (base < np.array(self.shape) - reach), axis=1)
        base = np.where(inside[:, None], base, reach)  # outside the grid: look at a corner, then discard
        _, sy, sz = self.shape
        r = np.arange(-reach, reach + 1)
        # The (2 reach + 1)^3 cells around each query as offsets into the flat grid, in (x, y, z) order: on a
        # tie the first cell in that order wins. Gathered at once; distances only where a cell holds a point.
        offsets = ((r[:, None, None] * sy + r[None, :, None]) * sz + r[None, None, :]).ravel()
        flat = (base[:, 0] * sy + base[:, 1]) * sz + base[:, 2]
        cells = self.grid.ravel()[flat[:, None] + offsets[None, :]]  # int32 (N, K), -1 = empty
        cells[~inside] = -1
        rows, cols = np.nonzero(cells >= 0)
        diff = self.points[cells[rows, cols]] - query[rows]
        d = np.full(cells.shape, np.inf)
        d[rows, cols] = np.einsum("ni,ni->n", diff, diff)
        j = np.argmin(d, axis=1)
        n = np.arange(len(query))
        best_d = d[n, j]
        best_i = np.where(best_d < np.inf, cells[n, j].astype(np.int64), -1)
        return best_i, best_d


def estimate_normals(points: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """Unit normals float64 (N, 3) of ``points`` (N, 3) from the plane through each point's ``neighbours``
    (int (N, k) indices), turned towards the camera at the origin (so both clouds agree on a surface's side)."""
    nb = points[neighbours]  # (N, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]  # the direction of least spread
    flip = np.einsum("ni,ni->n", normals, points) > 0
    normals[flip] *= -1
    return normals


def fpfh(points: np.ndarray, normals: np.ndarray, idx: np.ndarray, sqd: np.ndarray, radius: float) -> np.ndarray:
    """Fast point feature histograms float32 (N, 33) of ``points`` with ``normals`` (N, 3).

    ``idx``/``sqd``: each point's nearest neighbours (int (N, k)) and squared distances; those beyond ``radius``
    are left out. Per point pair, a frame fixed by one of the two normals (the one more nearly perpendicular to
    the segment, so the pair's value does not depend on the order) gives three angles, each binned in 11; a
    point's own histogram is then blended with its neighbours' (weighted by inverse distance), which widens
    what a feature describes without a second neighbour search. Each 11-bin block sums to 100.
    """
    n, k = idx.shape
    use = (sqd <= radius * radius) & (idx != np.arange(n)[:, None])
    p_s = np.broadcast_to(points[:, None, :], (n, k, 3))
    n_s = np.broadcast_to(normals[:, None, :], (n, k, 3))
    p_t, n_t = points[idx], normals[idx]
    d = p_t - p_s
    dist = np.sqrt(np.maximum(np.einsum("nki,nki->nk", d, d), 1e-18))
    d = d / dist[..., None]
    c_s = np.einsum("nki,nki->nk", n_s, d)
    c_t = np.einsum("nki,nki->nk", n_t, d)
    swap = np.abs(c_s) < np.abs(c_t)  # the frame's normal: the one making the larger angle with the segment
    u = np.where(swap[..., None], n_t, n_s)
    other = np.where(swap[..., None], n_s, n_t)
    seg = np.where(swap[..., None], -d, d)
    f_phi = np.where(swap, -c_t, c_s)
    v = np.cross(seg, u)
    v /= np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
    w = np.cross(u, v)
    f_alpha = np.einsum("nki,nki->nk", v, other)
    f_theta = np.arctan2(np.einsum("nki,nki->nk", w, other), np.einsum("nki,nki->nk", u, other))
    bins = 11
    hist = np.zeros((n, 3 * bins))
    counts = np.maximum(use.sum(axis=1), 1)
    rows = np.broadcast_to(np.arange(n)[:, None], (n, k))[use]
    for block, (value, lo, hi) in enumerate(((f_theta, -np.pi, np.pi), (f_alpha, -1.0, 1.0), (f_phi, -1.0, 1.0))):
        b = np.clip(((value[use] - lo) / (hi - lo) * bins).astype(np.int64), 0, bins - 1)
        flat = np.bincount(rows * bins + b, minlength=n * bins).reshape(n, bins)
        hist[:, block * bins : (block + 1) * bins] = flat * (100.0 / counts[:, None])
    weight = np.where(use, 1.0 / np.maximum(dist, 1e-6), 0.0)
    total = np.maximum(weight.sum(axis=1, keepdims=True), 1e-12)
    blended = hist + np.einsum("nk,nkj->nj", weight, hist[idx]) / total
    for block in range(3):
        part = blended[:, block * bins : (block + 1) * bins]
        part *= 100.0 / np.maximum(part.sum(axis=1, keepdims=True), 1e-12)
    return blended.astype(np.float32)


@dataclass
class Cloud:
    """A voxel-downsampled cloud with what registration needs: ``points`` and ``normals`` float64 (N, 3),
    ``features`` float32 (N, 33) (FPFH), an index over the features (the references' cloud is built once, so its
    index is too) and a voxel grid over the points."""

    points: np.ndarray
    normals: np.ndarray
    features: np.ndarray
    feature_index: _FeatureIndex
    grid: _VoxelHash


def make_cloud(points: np.ndarray, config: RegistrationConfig) -> Cloud | None:
    """The feature cloud of ``points`` (N, 3) (camera frame, metres); None when too few points remain."""
    pts = voxel_downsample(points, config.feature_voxel)
    if len(pts) < max(30, config.normal_k + 1):
        return None
    idx, sqd = _Tree(pts).knn(pts, max(config.feature_k, config.normal_k))
    normals = estimate_normals(pts, idx[:, : config.normal_k])
    features = fpfh(pts, normals, idx, sqd, config.feature_radius)
    return Cloud(pts, normals, features, _FeatureIndex(features), _VoxelHash(pts, config.feature_voxel))


def _kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rigid transforms float64 (M, 4, 4) taking ``src`` onto ``dst`` (both (M, n, 3)) in least squares."""
    if weights is None:
        weights = np.ones(src.shape[:2])
    wsum = np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)[..., None]
    cs = (weights[..., None] * src).sum(axis=1, keepdims=True) / wsum
    cd = (weights[..., None] * dst).sum(axis=1, keepdims=True) / wsum
    H = np.einsum("mn,mni,mnj->mij", weights, src - cs, dst - cd)
    U, _, Vt = np.linalg.svd(H)
    det = np.sign(np.linalg.det(np.einsum("mij,mjk->mik", U, Vt)))
    D = np.tile(np.eye(3), (len(src), 1, 1))
    D[:, 2, 2] = det
    R = np.einsum("mji,mjk,mlk->mil", Vt, D, U)  # V D U^T
    T = np.tile(np.eye(4), (len(src), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = cd[:, 0] - np.einsum("mij,mj->mi", R, cs[:, 0])
    return T


def pose_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(degrees, metres) between two 4x4 rigid transforms."""
    d = np.linalg.inv(b) @ a
    cos = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos))), float(np.linalg.norm(a[:3, 3] - b[:3, 3]))


def poses_apart(a: np.ndarray, b: np.ndarray, deg: float, m: float) -> bool:
    """Whether two 4x4 rigid transforms differ by more than ``deg`` degrees or ``m`` metres."""
    rot, trans = pose_distance(a, b)
    return rot > deg or trans > m


def match_features(src: Cloud, dst: Cloud) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Feature correspondences: (source index int (C,), target index int (C,), mutual bool (C,)); every source
    point's nearest target feature, marked mutual when that target's nearest source feature is the same point."""
    ab = dst.feature_index.nearest(src.features)
    ba = src.feature_index.nearest(dst.features)
    a = np.arange(len(src.points))
    return a, ab, ba[ab] == a


def ransac(
    src: np.ndarray, dst: np.ndarray, sample_from: np.ndarray, config: RegistrationConfig, seed: int
) -> list[tuple[np.ndarray, int]]:
    """Poses from triplets of correspondences ``src[i] <-> dst[i]`` (both (C, 3)), triplets drawn from the
    indices ``sample_from``; each pose scored by the correspondences it brings within ``ransac_distance``.

    Returns up to ``hypotheses`` distinct (T (4, 4), inlier count), best first, each refitted to its inliers.
    """
    rng = np.random.default_rng(seed)
    cfg = config
    if len(sample_from) < 3 or len(src) < 3:
        return []
    tri = sample_from[rng.integers(0, len(sample_from), size=(cfg.ransac_iterations, 3))]
    s, d = src[tri], dst[tri]  # (M, 3, 3)
    es = np.linalg.norm(s - np.roll(s, 1, axis=1), axis=2)
    ed = np.linalg.norm(d - np.roll(d, 1, axis=1), axis=2)
    # A rigid motion keeps distances: pruning by edge length drops most wrong triplets before any fit.
    ok = np.all((np.minimum(es, ed) >= cfg.edge_ratio * np.maximum(es, ed)) & (es > 3 * cfg.feature_voxel), axis=1)
    if not np.any(ok):
        return []
    T = _kabsch(s[ok], d[ok])
    tau2 = cfg.ransac_distance**2
    # |R s + t - d|^2 = |s|^2 + |d|^2 + |t|^2 + 2 (R^T t).s - 2 t.d - 2 vec(R).vec(d s^T): linear in a per-point
    # and a per-pose vector, so every pose scores against every correspondence in one matrix product (~30x the
    # speed of moving each point by each pose, the same counts on the development views; float64, so only a
    # distance within ~1e-15 m^2 of the threshold could count otherwise).
    ones = np.ones((len(src), 1))
    per_point = np.concatenate([src, dst, (dst[:, :, None] * src[:, None, :]).reshape(-1, 9), ones], axis=1)
    lengths = np.einsum("ci,ci->c", src, src) + np.einsum("ci,ci->c", dst, dst)
    rot, shift = T[:, :3, :3], T[:, :3, 3]
    shift_sq = np.einsum("mi,mi->m", shift, shift)[:, None]
    turned = np.einsum("mji,mj->mi", rot, shift)  # R^T t
    per_pose = np.concatenate([2 * turned, -2 * shift, -2 * rot.reshape(-1, 9), shift_sq], axis=1)
    scores = np.zeros(len(T), np.int64)
    for start in range(0, len(T), 256):  # chunks bound the (C, m) array
        sq = per_point @ per_pose[start : start + 256].T + lengths[:, None]
        scores[start : start + 256] = (sq < tau2).sum(axis=0)
    order = np.argsort(-scores)
    out: list[tuple[np.ndarray, int]] = []
    for i in order[: 40 * cfg.hypotheses]:
        # Refit to the inliers (twice: the set grows as the fit improves).
        Ti = T[i]
        for _ in range(2):
            moved = src @ Ti[:3, :3].T + Ti[:3, 3]
            inl = np.einsum("ci,ci->c", moved - dst, moved - dst) < tau2
            if inl.sum() < 3:
                break
            Ti = _kabsch(src[inl][None], dst[inl][None])[0]
        moved = src @ Ti[:3, :3].T + Ti[:3, 3]
        count = int((np.einsum("ci,ci->c", moved - dst, moved - dst) < tau2).sum())
        if any(not poses_apart(Ti, To, 5.0, 0.05) for To, _ in out):
            continue
        out.append((Ti, count))
        if len(out) >= cfg.hypotheses:
            break
    out.sort(key=lambda h: -h[1])
    return out


def _exp(xi: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(xi[:3].reshape(3, 1))[0]
    T[:3, 3] = xi[3:]
    return T


def _tukey(r: np.ndarray, c: float) -> np.ndarray:
    x = r / c
    return np.where(np.abs(x) < 1, (1 - x * x) ** 2, 0.0)


def _plane_step(p: np.ndarray, q: np.ndarray, n: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """One weighted point-to-plane Gauss-Newton step: the twist (omega, t) (6,) moving points ``p`` (already
    transformed) towards the planes (``q``, ``n``), and the 6x6 normal matrix. None when underdetermined."""
    if np.count_nonzero(w > 0) < 12:
        return None
    r = np.einsum("ni,ni->n", n, p - q)
    J = np.concatenate([np.cross(p, n), n], axis=1)
    Jw = J * w[:, None]
    H = Jw.T @ J
    g = Jw.T @ r
    try:
        xi = -np.linalg.solve(H + 1e-9 * np.trace(H) * np.eye(6), g)
    except np.linalg.LinAlgError:
        return None
    return xi, H


def icp_cloud(src: Cloud, dst: Cloud, T: np.ndarray, config: RegistrationConfig) -> np.ndarray:
    """Coarse point-to-plane ICP of the voxel cloud ``src`` onto ``dst`` from ``T``; nearest neighbours by
    kd-tree (a wide basin: the global match may be a few centimetres off). Tukey scale shrinks from
    ``coarse_tukey`` to a third of it; pairs whose normals disagree by more than 60 degrees do not count."""
    c0 = config.coarse_tukey
    # A fixed subset is enough for a coarse pose and bounds the cost on large clouds.
    take = np.random.default_rng(0).permutation(len(src.points))[: config.coarse_points]
    sp, sn = src.points[take], src.normals[take]
    for it in range(config.coarse_iterations):
        c = c0 * (1.0 - (2.0 / 3.0) * it / max(1, config.coarse_iterations - 1))
        p = sp @ T[:3, :3].T + T[:3, 3]
        idx, sqd = dst.grid.nearest(p, reach=2 if it < config.coarse_iterations // 2 else 1)
        found = idx >= 0
        q, n = dst.points[np.maximum(idx, 0)], dst.normals[np.maximum(idx, 0)]
        ns = sn @ T[:3, :3].T
        w = _tukey(np.einsum("ni,ni->n", n, p - q), c) * (np.einsum("ni,ni->n", ns, n) > 0.5)
        w *= found & (sqd < (3 * c) ** 2)
        step = _plane_step(p, q, n, w)
        if step is None:
            break
        T = _exp(step[0]) @ T
        if np.linalg.norm(step[0]) < 1e-6:
            break
    return T


@dataclass
class DepthTarget:
    """A reference depth image as an ICP target: ``points`` float64 (H, W, 3) in the training camera, ``normals``
    (H, W, 3) unit (zero where unknown), ``valid`` bool (H, W), intrinsics ``K`` (3, 3)."""

    points: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    K: np.ndarray
    static: np.ndarray | None = None  # bool (H, W): where another reference shows the same depth (None: all)

    @classmethod
    def from_depth(cls, depth: np.ndarray, K: np.ndarray, max_depth: float) -> DepthTarget:
        """From ``depth`` float (H, W) metres (invalid <= 0, NaN, inf) and its intrinsics ``K``."""
        h, w = depth.shape
        d = np.where(np.isfinite(depth) & (depth > 0) & (depth < max_depth), depth, 0).astype(np.float64)
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        y = (v - K[1, 2]) / K[1, 1]
        x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
        P = np.stack([x * d, y * d, d], axis=2)
        # Normals from the image's neighbours, two pixels apart (less noise than one): the cross product of the
        # horizontal and vertical differences, where all four neighbours lie on the same surface as the pixel.
        s = 2
        dx = np.zeros_like(P)
        dy = np.zeros_like(P)
        dx[:, s:-s] = P[:, 2 * s :] - P[:, : -2 * s]
        dy[s:-s] = P[2 * s :] - P[: -2 * s]
        n = np.cross(dx, dy)
        norm = np.linalg.norm(n, axis=2, keepdims=True)
        ok = d > 0
        smooth = np.zeros_like(ok)
        dd = d
        same = (np.abs(dd[:, 2 * s :] - dd[:, : -2 * s]) < 0.05 * dd[:, s:-s] + 0.005)[s:-s] & (
            np.abs(dd[2 * s :] - dd[: -2 * s]) < 0.05 * dd[s:-s] + 0.005
        )[:, s:-s]
        nb = ok[:, 2 * s :] & ok[:, : -2 * s]
        nb = nb[s:-s] & ok[2 * s :, s:-s] & ok[: -2 * s, s:-s]
        smooth[s:-s, s:-s] = same & nb
        normals = np.where((smooth & (norm[..., 0] > 1e-12))[..., None], n / np.maximum(norm, 1e-12), 0.0)
        flip = np.einsum("hwi,hwi->hw", normals, P) > 0
        normals[flip] *= -1
        return cls(P, normals, ok & smooth, np.asarray(K, np.float64))

    def mark_static(self, others: list[np.ndarray], config: RegistrationConfig, grow: int = 2) -> None:
        """Mark the pixels whose depth another reference's depth (float (H, W) metres each) repeats within
        the agreement tolerance, shrunk by ``grow`` pixels: the workspace that stayed while objects and the arm
        moved. ICP pairs only with those when there are several references: a moved object pulls the pose by
        millimetres even through Tukey weights."""
        z = self.points[..., 2]
        agree = np.zeros(z.shape, bool)
        for other in others:
            o = np.where(np.isfinite(other) & (other > 0), other, 0)
            agree |= (o > 0) & (np.abs(o - z) < config.depth_tolerance + config.depth_relative * z)
        kernel = np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)
        self.static = cv2.erode(agree.astype(np.uint8), kernel).astype(bool) & self.valid

    def associate(self, p: np.ndarray, static_only: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Projective data association of points ``p`` (N, 3, training-camera frame): (target points (N, 3),
        normals (N, 3), found bool (N,)) at the pixel each point projects to (only static pixels when
        ``static_only`` and the static mask is known)."""
        h, w = self.valid.shape
        z = p[:, 2]
        zs = np.where(z > 1e-3, z, 1.0)
        u = np.rint(self.K[0, 0] * p[:, 0] / zs + self.K[0, 1] * p[:, 1] / zs + self.K[0, 2]).astype(np.int64)
        v = np.rint(self.K[1, 1] * p[:, 1] / zs + self.K[1, 2]).astype(np.int64)
        inside = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        uc, vc = np.clip(u, 0, w - 1), np.clip(v, 0, h - 1)
        mask = self.static if static_only and self.static is not None else self.valid
        found = inside & mask[vc, uc]
        return self.points[vc, uc], self.normals[vc, uc], found


def icp_depth(
    src_points: np.ndarray,
    src_normals: np.ndarray,
    targets: list[DepthTarget],
    T: np.ndarray,
    config: RegistrationConfig,
    static_only: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Fine point-to-plane ICP of moved-camera points ``src_points`` (N, 3) with ``src_normals`` (N, 3) onto
    one or more reference depth images from ``T``; each point pairs with the pixel it projects to in each
    reference (its static pixels only, with ``static_only``) and keeps the closer of them. Tukey scale
    ``fine_tukey``, halved for the second half of the iterations (precision once the pose is close).
    Returns (T (4, 4), the 6x6 normal matrix of the last step)."""
    H = np.zeros((6, 6))
    n_it = config.fine_iterations
    for it in range(n_it):
        # Tukey scale fine_tukey, then half, then a fifth of it: the static workspace of simulator (or good
        # sensor) depth agrees to a millimetre, while a fixture placed a centimetre elsewhere at the references'
        # moments still pulls the pose by that much through a 1 cm scale.
        c = config.fine_tukey * (1.0, 0.5, 0.2)[min(2, 3 * it // max(1, n_it))]
        p = src_points @ T[:3, :3].T + T[:3, 3]
        ns = src_normals @ T[:3, :3].T
        best_r = np.full(len(p), np.inf)
        q = np.zeros_like(p)
        n = np.zeros_like(p)
        for target in targets:
            qt, nt, found = target.associate(p, static_only)
            rt = np.abs(np.einsum("ni,ni->n", nt, p - qt))
            better = found & (rt < best_r) & (np.einsum("ni,ni->n", ns, nt) > 0.5)
            best_r = np.where(better, rt, best_r)
            q[better], n[better] = qt[better], nt[better]
        w = np.where(np.isfinite(best_r), _tukey(np.where(np.isfinite(best_r), best_r, 0.0), c), 0.0)
        w *= np.isfinite(best_r)
        step = _plane_step(p, q, n, w)
        if step is None:
            break
        T = _exp(step[0]) @ T
        H = step[1]
        if np.linalg.norm(step[0]) < 1e-7 and 3 * it >= 2 * n_it:
            break
    return T, H


def constraint(H: np.ndarray, points: np.ndarray) -> float:
    """How well the point-to-plane normal matrix ``H`` (6, 6) pins all six pose directions: the weakest
    eigenvalue over the strongest, rotations scaled by the cloud's radius so both are in metres. About 0 for
    a single plane (three directions free), of order 0.01-0.1 for a furnished scene."""
    if not np.any(H):
        return 0.0
    radius = max(float(np.sqrt(np.mean(np.sum((points - points.mean(axis=0)) ** 2, axis=1)))), 1e-3)
    S = np.diag([1 / radius] * 3 + [1.0] * 3)
    e = np.linalg.eigvalsh(S @ H @ S)
    return float(max(e[0], 0.0) / max(e[-1], 1e-18))


# ------------------------------------------------------------------------------------------------- agreement


@dataclass(frozen=True)
class Agreement:
    """How the moved RGB-D re-rendered at a pose agrees with the best reference: ``share`` of the nominal image
    whose depth and colour agree, ``depth_share`` whose depth agrees, colour ``correlation`` (Pearson, grey)
    over the depth-agreeing pixels, ``reference`` its index."""

    share: float
    depth_share: float
    correlation: float
    reference: int

    @property
    def score(self) -> float:
        """The pick's objective: agreeing area times colour correlation (0 when the correlation is negative)."""
        return self.share * max(self.correlation, 0.0)


def agreement(
    rgb: np.ndarray,
    depth: np.ndarray,
    K_src: np.ndarray,
    T: np.ndarray,
    references: list[np.ndarray],
    reference_depths: list[np.ndarray],
    K_dst: np.ndarray,
    config: RegistrationConfig,
) -> Agreement:
    """Re-render ``rgb`` (uint8 (H, W, 3)) with ``depth`` (float32 (H, W) metres) at ``T`` into the training
    camera and compare with each reference (uint8 (H', W', 3) beside float32 (H', W') depth); the best one."""
    size = references[0].shape[:2]
    r = reproject(rgb, depth, K_src, K_dst, T, size)
    grey = cv2.GaussianBlur(cv2.cvtColor(r.image, cv2.COLOR_RGB2GRAY), (3, 3), 0).astype(np.float64)
    best = Agreement(0.0, 0.0, 0.0, 0)
    total = float(size[0] * size[1])
    for k, (ref, ref_depth) in enumerate(zip(references, reference_depths, strict=True)):
        ok = r.valid & np.isfinite(ref_depth) & (ref_depth > 0)
        tol = config.depth_tolerance + config.depth_relative * np.where(ok, ref_depth, 0)
        dz = np.abs(np.where(ok, r.depth - ref_depth, np.inf))
        agree_d = ok & (dz < tol)
        n = int(np.count_nonzero(agree_d))
        if n < 50:
            continue
        g_ref = cv2.GaussianBlur(cv2.cvtColor(ref, cv2.COLOR_RGB2GRAY), (3, 3), 0).astype(np.float64)
        a, b = grey[agree_d], g_ref[agree_d]
        sa, sb = a.std(), b.std()
        # A flat patch has no colour structure to correlate: it neither confirms nor refutes the pose.
        corr = float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb)) if sa > 2 and sb > 2 else 0.0
        # Colour agreement up to a gain and offset (the moved camera sees the same surfaces lit from elsewhere).
        gain = sb / sa if corr > 0 and sa > 1e-6 else 1.0
        a_fit = (a - a.mean()) * gain + b.mean()
        share = float(np.count_nonzero(np.abs(a_fit - b) < config.colour_levels)) / total
        cand = Agreement(share, n / total, corr, k)
        if cand.score > best.score or (best.score == 0 and cand.share > best.share):
            best = cand
    return best


def summary(details: dict[str, Any]) -> str:
    """A short phrase of the geometric figures in ``details`` for a reason sentence."""
    return (
        f"{details.get('share', 0.0):.0%} of the training view agrees in depth and colour, colour correlation "
        f"{details.get('correlation', 0.0):.2f}"
    )


# ------------------------------------------------------------------------------------------------- the path


@dataclass(frozen=True)
class GeometricResult:
    """What the geometric path found: ``T_dst_src`` (4, 4), ``ok``, ``confidence`` in [0, 1], ``reason`` (one
    sentence), ``degenerate`` (the geometry alone cannot pin the pose: a plane, too few points) and ``details``
    (figures and timings; ``refined`` lists every refined candidate as (T, score)), ``agreement``, the picked
    pose's (None when nothing was refined), and ``anchored``, for each entry of ``refined``, whether it came from
    the global feature match (False: a given candidate, as proposed or refined)."""

    T_dst_src: np.ndarray
    ok: bool
    confidence: float
    reason: str
    degenerate: bool
    details: dict[str, Any]
    agreement: Agreement | None = None
    anchored: tuple[bool, ...] = ()


def agreement_confidence(a: Agreement, consistent: bool, config: RegistrationConfig) -> float:
    """0.5 or more exactly when the agreement passes both thresholds and the check is consistent; rising to 1
    with twice the agreeing area and a correlation halfway from the threshold to 1."""
    g = a.share / config.min_share
    p = a.correlation / config.min_correlation if config.min_correlation > 0 else 1.0
    if g >= 1 and p >= 1 and consistent:
        gp = min(g - 1.0, 1.0)
        pp = min((a.correlation - config.min_correlation) / max(1e-9, (1 - config.min_correlation) / 2), 1.0)
        return float(0.5 + 0.5 * min(gp, pp))
    return float(np.clip(0.5 * min(g, p, 1.0) * (1.0 if consistent else 0.5), 0.0, 0.499))


def clear_match(a: Agreement, rival: float, support: int, config: RegistrationConfig) -> bool:
    """Whether a pick that agrees too little for the main thresholds is still a clear match: at least
    ``config.clear_min_share`` agreeing and ``clear_min_correlation``, with ``support`` other starts ending on it
    and the best pose elsewhere scoring at most ``clear_max_rival`` of it (``rival``, a ratio in [0, 1])."""
    return (
        a.share >= config.clear_min_share
        and a.correlation >= config.clear_min_correlation
        and rival <= config.clear_max_rival
        and support >= config.clear_min_support
    )


class GeometricRegistrar:
    """The geometric path against fixed references: their clouds, features and depth targets are built once.

    Args:
        references: uint8 (H', W', 3) training-camera frames.
        reference_depths: float (H', W') z-depth in metres of each reference (<= 0, NaN, inf = none).
        K_dst: (3, 3) intrinsics of the training camera at H' x W'.
        config: :class:`RegistrationConfig`.
    """

    def __init__(
        self,
        references: list[np.ndarray],
        reference_depths: list[np.ndarray],
        K_dst: np.ndarray,
        config: RegistrationConfig | None = None,
    ) -> None:
        self.config = config or RegistrationConfig()
        self.references = references
        self.depths = [np.ascontiguousarray(d, np.float32) for d in reference_depths]
        self.K_dst = np.asarray(K_dst, np.float64)
        cfg = self.config
        pooled = np.concatenate([backproject(d, self.K_dst, cfg.max_depth) for d in self.depths])
        self.cloud = make_cloud(pooled, cfg)  # one target: what moved between the references shows twice
        self.targets = [DepthTarget.from_depth(d, self.K_dst, cfg.max_depth) for d in self.depths]
        if len(self.depths) > 1:
            for k, target in enumerate(self.targets):
                target.mark_static([d for j, d in enumerate(self.depths) if j != k], cfg)

    def _fine_source(self, depth: np.ndarray, K_src: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.config.fine_stride
        t = DepthTarget.from_depth(depth, K_src, self.config.max_depth)
        valid = t.valid[::s, ::s]
        return t.points[::s, ::s][valid], t.normals[::s, ::s][valid]

    def register(
        self, rgb: np.ndarray, depth: np.ndarray, K_src: np.ndarray, candidates: list[np.ndarray] = ()
    ) -> GeometricResult:
        """The moved camera's pose from ``rgb`` uint8 (H, W, 3) and ``depth`` float32 (H, W) metres with
        intrinsics ``K_src``; ``candidates`` (4x4 each, e.g. the appearance path's) are refined and checked
        beside the global match's own."""
        import time

        cfg = self.config
        t0 = time.perf_counter()
        details: dict[str, Any] = {}
        src = make_cloud(backproject(depth, K_src, cfg.max_depth), cfg)
        if src is None or self.cloud is None:
            which = "the moved view" if src is None else "the references"
            return GeometricResult(
                np.eye(4),
                False,
                0.0,
                f"refused: {which} hold too little valid depth to register.",
                True,
                {"ms": {"total": (time.perf_counter() - t0) * 1e3}},
            )
        a, b, mutual = match_features(src, self.cloud)
        sp, dp = src.points[a], self.cloud.points[b]
        pool = np.nonzero(mutual)[0] if np.count_nonzero(mutual) >= 30 else np.arange(len(a))
        t1 = time.perf_counter()
        hyps: list[tuple[np.ndarray, str]] = []
        found: list[tuple[np.ndarray, int]] = []
        for seed in cfg.seeds:  # several independent draws: a wrong minimum rarely wins all of them
            for T, count in ransac(sp, dp, pool, cfg, seed):
                if all(poses_apart(T, h, 2.0, 0.02) for h, _ in found):
                    found.append((T, count))
        found.sort(key=lambda h: -h[1])
        hyps = [(T, "geometry") for T, _ in found[: cfg.hypotheses]]
        hyps += [(np.asarray(T, np.float64), "appearance") for T in candidates]
        t2 = time.perf_counter()
        fine_p, fine_n = self._fine_source(depth, K_src)
        refined: list[tuple[np.ndarray, float, Agreement, np.ndarray, str]] = []
        landed: list[np.ndarray] = []  # where each start ended after ICP (one per hypothesis)
        for T, origin in hyps:
            if origin == "appearance":
                # As proposed too: where the depth barely constrains a direction (a table seen steeply), ICP can
                # slide a good photometric pose along it; the check then picks whichever agrees better.
                _, H0 = icp_depth(fine_p, fine_n, self.targets, T, replace(cfg, fine_iterations=1), static_only=True)
                ag = agreement(rgb, depth, K_src, T, self.references, self.depths, self.K_dst, cfg)
                refined.append((T, ag.score, ag, H0, origin))
            T = icp_cloud(src, self.cloud, T, cfg)
            T, H = icp_depth(fine_p, fine_n, self.targets, T, cfg, static_only=True)
            ag = agreement(rgb, depth, K_src, T, self.references, self.depths, self.K_dst, cfg)
            refined.append((T, ag.score, ag, H, origin))
            landed.append(T)
        t3 = time.perf_counter()
        details.update(
            source_points=len(src.points),
            target_points=len(self.cloud.points),
            matches=len(a),
            mutual=int(np.count_nonzero(mutual)),
            hypotheses=len(hyps),
            refined=[(T, s) for T, s, *_ in refined],
        )
        if not refined:
            details["ms"] = {"total": (t3 - t0) * 1e3}
            return GeometricResult(
                np.eye(4),
                False,
                0.0,
                "refused: the depth features gave no consistent global match with the references.",
                False,
                details,
            )
        T, best_score, ag, H, origin = max(refined, key=lambda r: r[1])
        # The best other pose (more than 2 deg or 2 cm away) and its score: two far-apart poses explaining the
        # view about equally well (a symmetric workspace) is an ambiguity no threshold on the best resolves.
        rivals = [r[1] for r in refined if poses_apart(r[0], T, 2.0, 0.02)]
        rival = max(rivals) / best_score if rivals and best_score > 0 else 0.0
        # Other starts that ended on the pick (not counting the pick's own, when ICP made it).
        support = sum(not poses_apart(L, T, 2.0, 0.02) for L in landed) - any(L is T for L in landed)
        spread = 0.0
        for target in self.targets:  # each reference alone must agree: a wrong minimum rarely fits both
            if len(self.targets) < 2:
                break
            Tk, _ = icp_depth(fine_p, fine_n, [target], T, cfg)
            rot, trans = pose_distance(Tk, T)
            spread = max(spread, max(rot / cfg.consistency_deg, trans / cfg.consistency_m))
        consistent = spread <= 1.0
        pinned = constraint(H, fine_p)
        t4 = time.perf_counter()
        details.update(share=ag.share, depth_share=ag.depth_share, correlation=ag.correlation,
                       reference=ag.reference, consistency=spread, constraint=pinned, origin=origin, rival=rival,
                       support=support,
                       ms={"features": (t1 - t0) * 1e3, "global": (t2 - t1) * 1e3, "refine": (t3 - t2) * 1e3,
                           "check": (t4 - t3) * 1e3, "total": (t4 - t0) * 1e3})  # fmt: skip
        degenerate = pinned < cfg.min_constraint
        conf = agreement_confidence(ag, consistent, cfg) if not degenerate else 0.0
        ok = conf >= 0.5
        clear = not ok and not degenerate and consistent and clear_match(ag, rival, support, cfg)
        if clear:
            conf, ok = 0.5, True
        text = summary(details)
        if degenerate:
            reason = (f"refused: the depth does not pin the pose (weakest direction {pinned:.4f} of the strongest, "
                      f"needs {cfg.min_constraint:g}: a plane or too little structure).")  # fmt: skip
        elif not consistent:
            allowed = f"{cfg.consistency_deg:g} deg / {cfg.consistency_m * 1e3:g} mm"
            reason = f"refused: {text}, but the references alone pull the pose {spread:.1f}x {allowed} apart."
        elif clear:
            reason = (f"accepted ({origin}, a clear match): {text}; {support} other starts ended on it and no pose "
                      f"elsewhere scores above {rival:.0%} of it, confidence {conf:.2f}.")  # fmt: skip
        elif ok:
            reason = f"accepted ({origin}): {text}, confidence {conf:.2f}."
        else:
            reason = f"refused: {text} (needs {cfg.min_share:.0%} and {cfg.min_correlation:.2f})."
        anchored = tuple(o == "geometry" for *_, o in refined)
        return GeometricResult(T, ok, conf, reason, degenerate, details, ag, anchored)
