"""Geometric shape descriptor for demo retrieval: a fixed-length vector from a point set.

`descriptor(points, normals)` -> float64 [DIM]; `distance(a, b)` -> float (0 for equal shapes).
Both sides of retrieval must compute it the same way: catalog entries store it from their
surface samples (`samples.npy`), the scene side computes it for built-in objects and for
library demo objects from the same kind of point set (full surface samples in the object's
body frame: origin on the bottom face, z up, metres). A partial depth-camera cloud gives a
different vector than the full surface of the same object; compare like with like.

Blocks (in order; `BLOCKS` names their slices):
  size     [3]  log(extent / 0.1 m): footprint length, footprint narrowest width, height:
                scale-aware (a 5 cm and a 20 cm cube differ), yaw-invariant
  d2       [16] D2 shape distribution: histogram of distances between point pairs over the
                bounding diagonal (shape only, scale removed)
  fill     [2]  convex-hull volume / box volume, footprint hull area / footprint box area
                (cube 1 / 1, cylinder ~0.79 / 0.79, cone and bowl lower)
  concave  [1]  fraction of points deeper than 1 % of the diagonal inside the convex hull
                (0 for convex solids, ~0.4-0.5 for open cups and bowls: the inner walls)
  normals  [4]  histogram of |n_z| (sign-free, so estimated normals work too)
  profile  [8]  radius (90th percentile distance from the vertical axis) per height slice,
                over the largest slice radius: tapers, necks, bowls

Points are sub-sampled deterministically to at most `MAX_POINTS`; normals, when None, are
estimated from the 12 nearest neighbours (their sign is not needed).
"""

from __future__ import annotations

import numpy as np
from scipy import spatial

MAX_POINTS = 1024
SIZE_REF_M = 0.1
D2_BINS, NZ_BINS, PROFILE_SLICES = 16, 4, 8
BLOCKS = {"size": slice(0, 3), "d2": slice(3, 19), "fill": slice(19, 21), "concave": slice(21, 22),
          "normals": slice(22, 26), "profile": slice(26, 34)}
DIM = 34
# Distance weights per block (each block's term is a mean absolute difference, so ~0..1 apart
# from `size`, whose unit is a factor of e in extent).
WEIGHTS = {"size": 1.0, "d2": 4.0, "fill": 1.5, "concave": 1.5, "normals": 1.0, "profile": 1.0}


def _subsample(points: np.ndarray, normals: np.ndarray | None):
    n = len(points)
    if n <= MAX_POINTS:
        return points, normals
    idx = np.sort(np.random.default_rng(0).choice(n, MAX_POINTS, replace=False))
    return points[idx], (None if normals is None else normals[idx])


def _estimate_nz(points: np.ndarray, k: int = 12) -> np.ndarray:
    """|n_z| [N] from the smallest principal axis of each point's k nearest neighbours."""
    k = min(k, len(points))
    _, nbr = spatial.cKDTree(points).query(points, k)
    local = points[nbr] - points[nbr].mean(axis=1, keepdims=True)          # [N, k, 3]
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))      # ascending eigenvalues
    return np.abs(vecs[:, 2, 0])


def _hull(points: np.ndarray):
    try:
        return spatial.ConvexHull(points)
    except spatial.QhullError:
        return spatial.ConvexHull(points, qhull_options="QJ")


def footprint_yaw(xy: np.ndarray) -> float:
    """Yaw (rad) that, applied to the points xy [N, 2], puts the footprint's narrowest width on y
    and its long side on x (candidates: the convex hull's edge directions and a 0.5 deg grid; among
    widths within 1 % of the narrowest: no turn if that is one, else the clearly longest; deterministic)."""
    try:
        hv = xy[_hull(xy).vertices]
    except (spatial.QhullError, ValueError):
        hv = xy
    edges = np.roll(hv, -1, axis=0) - hv
    yaws = -np.arctan2(edges[:, 1], edges[:, 0])               # each hull edge onto x (exact minima) ...
    yaws = np.concatenate([yaws, np.linspace(-np.pi / 2, np.pi / 2, 360, endpoint=False)])   # ... and a 0.5 deg grid
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    u, v = hv[:, 0] * c - hv[:, 1] * s, hv[:, 0] * s + hv[:, 1] * c      # R(yaw) @ p: [E, V]
    width, length = np.ptp(v, axis=1), np.ptp(u, axis=1)
    # The narrowest width; but among near-ties (within 1 %: a round body with a handle) the file's own
    # orientation if it is one, else the clearly longest (> 2 % longer: the handle on x).
    exact = int(np.argmin(width))
    near = np.flatnonzero(width <= width[exact] * 1.01 + 1e-12)
    zero = near[np.abs(np.sin(yaws[near])) < 1e-9]
    longest = near[np.argmax(length[near])]
    if len(zero):
        best_yaw = 0.0
    elif length[longest] > length[exact] * 1.02:
        best_yaw = float(yaws[longest])
    else:
        best_yaw = float(yaws[exact])
    c, s = np.cos(best_yaw), np.sin(best_yaw)
    r = hv @ np.array([[c, s], [-s, c]])
    if np.ptp(r[:, 1]) > np.ptp(r[:, 0]) * (1 + 1e-9):        # a footprint wider than long: turn it
        best_yaw += np.pi / 2
    return float((best_yaw + np.pi / 2) % np.pi - np.pi / 2)


def _footprint_frame(xy: np.ndarray) -> np.ndarray:
    """xy [N, 2] turned by `footprint_yaw` and centred on its bounding rectangle: yaw-invariant and
    stable for square footprints, unlike PCA."""
    yaw = footprint_yaw(xy)
    c, s = np.cos(yaw), np.sin(yaw)
    uv = xy @ np.array([[c, s], [-s, c]])
    return uv - (uv.max(0) + uv.min(0)) / 2


def descriptor(points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Shape descriptor [DIM] of a point set: points [N, 3] m (z up), normals [N, 3] or None."""
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 8 or not np.isfinite(pts).all():
        raise ValueError(f"descriptor needs >= 8 finite points [N, 3], got shape {pts.shape}")
    nrm = None if normals is None else np.asarray(normals, np.float64)
    if nrm is not None and nrm.shape != pts.shape:
        raise ValueError(f"normals {nrm.shape} do not match points {pts.shape}")
    pts, nrm = _subsample(pts, nrm)

    uv = _footprint_frame(pts[:, :2])                         # major axis first, box centre at 0
    ext = np.array([np.ptp(uv[:, 0]), np.ptp(uv[:, 1]), np.ptp(pts[:, 2])])
    ext = np.maximum(ext, 1e-3)
    size = np.log(ext / SIZE_REF_M)

    diag = float(np.linalg.norm(ext))
    d = spatial.distance.pdist(pts) / diag
    d2, _ = np.histogram(np.clip(d, 0.0, 1.0 - 1e-9), bins=D2_BINS, range=(0.0, 1.0))
    d2 = d2 / max(d2.sum(), 1)

    hull = _hull(pts)
    box_vol = float(np.prod(ext))
    flat = _hull(uv) if np.ptp(uv[:, 1]) > 1e-6 else None
    fill = np.array([min(hull.volume / box_vol, 1.0),
                     min((flat.volume if flat is not None else 0.0) / (ext[0] * ext[1]), 1.0)])

    depth = (-(pts @ hull.equations[:, :3].T + hull.equations[:, 3])).min(axis=1)   # distance inside the hull
    concave = np.array([np.mean(depth > 0.01 * diag)])

    nz = _estimate_nz(pts) if nrm is None else np.abs(nrm[:, 2]) / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)
    nzh, _ = np.histogram(np.clip(nz, 0.0, 1.0), bins=NZ_BINS, range=(0.0, 1.0))
    nzh = nzh / max(nzh.sum(), 1)

    r = np.linalg.norm(uv, axis=1)
    z0, zr = pts[:, 2].min(), max(np.ptp(pts[:, 2]), 1e-9)
    sl = np.minimum(((pts[:, 2] - z0) / zr * PROFILE_SLICES).astype(int), PROFILE_SLICES - 1)
    prof = np.array([np.percentile(r[sl == i], 90) if np.any(sl == i) else 0.0 for i in range(PROFILE_SLICES)])
    prof = prof / max(prof.max(), 1e-9)

    out = np.concatenate([size, d2, fill, concave, nzh, prof])
    assert out.shape == (DIM,)
    return out


def distance(a, b) -> float:
    """Weighted sum over blocks of the mean absolute difference; a, b: descriptors [DIM]."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != (DIM,) or b.shape != (DIM,):
        raise ValueError(f"descriptors must have shape ({DIM},), got {a.shape} and {b.shape}")
    return float(sum(WEIGHTS[k] * np.mean(np.abs(a[s] - b[s])) for k, s in BLOCKS.items()))
