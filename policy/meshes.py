"""Offline bank of procedural meshes for pseudo-demonstrations and encoder pretraining (host, trimesh).

Each bank entry is a small rigid object made of 1-4 convex parts: boxes, cylinders, spheres,
capsules, cones, random convex hulls, and unions (mug = cylinder + capsule handle, lid box = base +
lid + knob, L/T shapes of two boxes, random 2-3 primitive unions), 2-15 cm in size; and the task
scenes' fixtures at their sizes: hollow open-top containers (20-28 cm), trays (28-38 cm), boxes
with a hinge barrel whose lid is a separate `lid` plate (16-24 cm; lids 12-26 cm), the parts the
pseudo-demo lid template opens and closes. Every part is
convex, so occupancy is exact and cheap: a point is inside the object iff it is inside all the
face half-spaces of at least one part (no mesh booleans, no ray casting). Surface samples of a
union are drawn from each part's surface and kept only where no other part contains them, so they
lie on the outer surface.

Object frame: z up, the bottom at z = 0, the bounding box centred on x = y = 0 (placing an object
on a table is then a yaw and an (x, y) translation).

Arrays (a dict, saved with `save` / read with `load`, float16 on disk):
  points  [B, S, 3]  surface samples, m, object frame       normals [B, S, 3] outward unit normals
  queries [B, Q, 3]  occupancy queries (half within ~1 cm of the surface, half uniform in the
                     bounding box grown by 1.5 cm)           occ     [B, Q] bool, True = inside
  extents [B, 3]     bounding box sizes, m                    kind    [B] int8, index into KINDS
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

KINDS = ("box", "cylinder", "sphere", "capsule", "cone", "hull", "mug", "lidbox", "twobox", "union",
         "container", "tray", "hingebox", "lid")
# Kinds sized like the task scenes' fixtures rather than 6-15 cm parts: (min, max) largest extent, m.
SIZES = {"container": (0.20, 0.28), "tray": (0.28, 0.38), "hingebox": (0.16, 0.24), "lid": (0.12, 0.26)}
DEFAULT_PATH = Path(__file__).parent / "assets" / "mesh_bank.npz"


def _rot(rng, upright_prob=1.0) -> np.ndarray:
    """4x4 rotation: a random yaw, and with prob 1 - upright_prob a 90 degree tip onto the side."""
    T = trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1])
    if rng.uniform() > upright_prob:
        T = T @ trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    return T


def _primitive(rng, kind: str) -> trimesh.Trimesh:
    u = rng.uniform
    if kind == "box":
        return trimesh.creation.box(extents=[u(0.02, 0.10), u(0.02, 0.10), u(0.02, 0.12)])
    if kind == "cylinder":
        m = trimesh.creation.cylinder(radius=u(0.015, 0.05), height=u(0.02, 0.14), sections=24)
        return m.apply_transform(_rot(rng, 0.7))
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=u(0.015, 0.05))
    if kind == "capsule":
        m = trimesh.creation.capsule(height=u(0.02, 0.10), radius=u(0.01, 0.035), count=[16, 16])
        return m.apply_transform(_rot(rng, 0.5))
    if kind == "cone":
        return trimesh.creation.cone(radius=u(0.02, 0.05), height=u(0.03, 0.12), sections=24)
    if kind == "hull":
        n = rng.integers(8, 21)
        axes = rng.uniform(0.015, 0.06, size=3)
        v = rng.normal(size=(n, 3))
        v = v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0.5, 1.0, size=(n, 1)) * axes
        return trimesh.convex.convex_hull(v)
    raise ValueError(kind)


def _parts(rng, kind: str) -> list[trimesh.Trimesh]:
    """Convex parts of one object of the given kind (any frame; `_normalise` fixes it)."""
    u = rng.uniform
    if kind in ("box", "cylinder", "sphere", "capsule", "cone", "hull"):
        return [_primitive(rng, kind)]
    if kind == "mug":
        r, h = u(0.025, 0.045), u(0.05, 0.11)
        body = trimesh.creation.cylinder(radius=r, height=h, sections=24)
        hr, reach, span = u(0.004, 0.008), u(0.015, 0.03), u(0.5, 0.8) * h
        z0, z1 = -span / 2, span / 2
        a, b = np.array([r * 0.8, 0, z0]), np.array([r * 0.8, 0, z1])
        a2, b2 = a + [reach, 0, 0], b + [reach, 0, 0]
        return [body] + [_segment(p, q, hr) for p, q in ((a, a2), (a2, b2), (b2, b))]
    if kind == "lidbox":
        ex, ey, ez = u(0.04, 0.10), u(0.04, 0.10), u(0.03, 0.08)
        base = trimesh.creation.box(extents=[ex, ey, ez])
        lt = u(0.006, 0.015)
        lid = trimesh.creation.box(extents=[ex + 0.006, ey + 0.006, lt])
        lid.apply_translation([0, 0, ez / 2 + lt / 2])
        knob = trimesh.creation.cylinder(radius=u(0.006, 0.012), height=u(0.01, 0.025), sections=16)
        knob.apply_translation([u(-0.3, 0.3) * ex, u(-0.3, 0.3) * ey, ez / 2 + lt + knob.extents[2] / 2])
        return [base, lid, knob]
    if kind in ("container", "tray", "hingebox"):
        # Hollow and open-topped: a floor and four walls (five convex boxes), so the cloud shows
        # the inside as the task scenes' container (24 cm), tray (35 cm) and box (20 cm) do.
        ex, ey = u(0.8, 1.0), u(0.6, 1.0)
        ez = {"container": u(0.35, 0.6), "tray": u(0.08, 0.18), "hingebox": u(0.4, 0.7)}[kind]
        t = u(0.02, 0.04)                       # wall thickness, relative (scaled with the object)
        parts = [trimesh.creation.box(extents=[ex, ey, t]).apply_translation([0, 0, t / 2])]
        for sx in (-1, 1):
            parts.append(trimesh.creation.box(extents=[t, ey, ez]).apply_translation([sx * (ex - t) / 2, 0, ez / 2]))
        for sy in (-1, 1):
            parts.append(trimesh.creation.box(extents=[ex - 2 * t, t, ez]).apply_translation([0, sy * (ey - t) / 2, ez / 2]))
        if kind == "hingebox":                  # the hinge barrel along one top edge
            barrel = trimesh.creation.cylinder(radius=t, height=ex * 0.9, sections=12)
            barrel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
            parts.append(barrel.apply_translation([0, -(ey - t) / 2, ez]))
        return parts
    if kind == "lid":
        # A flat plate with a rim-side handle bar (relative sizes; scaled by SIZES).
        ex, ey, t = u(0.8, 1.0), u(0.6, 1.0), u(0.03, 0.06)
        plate = trimesh.creation.box(extents=[ex, ey, t]).apply_translation([0, 0, t / 2])
        bar = trimesh.creation.box(extents=[ex * u(0.2, 0.5), 0.05, 0.05]).apply_translation([0, ey * 0.35, t + 0.025])
        return [plate, bar]
    if kind == "twobox":
        a = trimesh.creation.box(extents=[u(0.02, 0.12), u(0.02, 0.05), u(0.02, 0.06)])
        b = trimesh.creation.box(extents=[u(0.02, 0.05), u(0.02, 0.12), u(0.02, 0.06)])
        b.apply_translation([u(-0.5, 0.5) * a.extents[0], u(0, 0.5) * b.extents[1], 0])
        return [a, b]
    if kind == "union":
        parts = []
        for _ in range(rng.integers(2, 4)):
            m = _primitive(rng, rng.choice(["box", "cylinder", "sphere", "capsule"]))
            m.apply_transform(_rot(rng, 0.6))
            m.apply_translation(rng.uniform(-0.025, 0.025, size=3))
            parts.append(m)
        return parts
    raise ValueError(kind)


def _segment(p, q, r) -> trimesh.Trimesh:
    """Capsule of radius r from p to q."""
    d = np.asarray(q, float) - np.asarray(p, float)
    L = max(np.linalg.norm(d), 1e-4)
    m = trimesh.creation.capsule(height=L, radius=r, count=[12, 12])
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d / L)
    ang = np.arccos(np.clip(np.dot(z, d / L), -1, 1))
    if np.linalg.norm(axis) > 1e-8:
        m.apply_transform(trimesh.transformations.rotation_matrix(ang, axis))
    elif d[2] < 0:
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))
    m.apply_translation((np.asarray(p) + np.asarray(q)) / 2)
    return m


def _normalise(parts: list[trimesh.Trimesh], max_size: float, exact: bool = False) -> list[trimesh.Trimesh]:
    """Scale down to max_size if larger (exact: to max_size), then move to the object frame
    (bottom z = 0, xy centred)."""
    lo = np.min([m.bounds[0] for m in parts], 0)
    hi = np.max([m.bounds[1] for m in parts], 0)
    s = max_size / np.max(hi - lo) if exact else min(1.0, max_size / np.max(hi - lo))
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    out = []
    for m in parts:
        m = m.copy()
        m.apply_translation(shift * 1.0)
        m.apply_scale(s)
        out.append(m)
    return out


def _inside(parts: list[trimesh.Trimesh], x: np.ndarray, margin: float = 0.0, skip: int = -1) -> np.ndarray:
    """[N] bool: x [N, 3] inside (by more than margin) at least one convex part (except `skip`)."""
    hit = np.zeros(len(x), bool)
    for i, m in enumerate(parts):
        if i == skip:
            continue
        d = np.einsum("nfk,fk->nf", x[:, None, :] - m.triangles_center[None], m.face_normals)
        hit |= np.all(d <= -margin, axis=1)
    return hit


def _sample_object(parts, n_surface, n_queries, rng):
    areas = np.array([m.area for m in parts])
    counts = np.maximum(1, np.round(2 * n_surface * areas / areas.sum()).astype(int))
    pts, nrm = [], []
    for i, (m, c) in enumerate(zip(parts, counts)):
        p, f = trimesh.sample.sample_surface(m, int(c), seed=rng)
        keep = ~_inside(parts, p, margin=1e-4, skip=i)
        pts.append(p[keep])
        nrm.append(m.face_normals[f][keep])
    pts, nrm = np.concatenate(pts), np.concatenate(nrm)
    sel = rng.choice(len(pts), n_surface, replace=len(pts) < n_surface)
    pts, nrm = pts[sel], nrm[sel]
    lo = np.min([m.bounds[0] for m in parts], 0) - 0.015
    hi = np.max([m.bounds[1] for m in parts], 0) + 0.015
    nq = n_queries // 2
    near = pts[rng.integers(0, n_surface, nq)] + rng.normal(0, 0.01, size=(nq, 3))
    unif = rng.uniform(lo, hi, size=(n_queries - nq, 3))
    q = np.concatenate([near, unif])
    return pts, nrm, q, _inside(parts, q)


def build(n_meshes: int = 512, n_surface: int = 1024, n_queries: int = 1024, seed: int = 0) -> dict:
    """Build a bank of n_meshes objects (kinds cycled in order, sizes random); deterministic in seed."""
    rng = np.random.default_rng(seed)
    out = {k: [] for k in ("points", "normals", "queries", "occ", "extents", "kind")}
    for i in range(n_meshes):
        kind = KINDS[i % len(KINDS)]
        lo, hi = SIZES.get(kind, (0.06, 0.15))
        parts = _normalise(_parts(rng, kind), max_size=rng.uniform(lo, hi), exact=kind in SIZES)
        p, n, q, o = _sample_object(parts, n_surface, n_queries, rng)
        lo = np.min([m.bounds[0] for m in parts], 0)
        hi = np.max([m.bounds[1] for m in parts], 0)
        out["points"].append(p)
        out["normals"].append(n)
        out["queries"].append(q)
        out["occ"].append(o)
        out["extents"].append(hi - lo)
        out["kind"].append(KINDS.index(kind))
    bank = {k: np.stack(v) for k, v in out.items()}
    for k in ("points", "normals", "queries", "extents"):
        bank[k] = bank[k].astype(np.float32)
    bank["occ"] = bank["occ"].astype(bool)
    bank["kind"] = bank["kind"].astype(np.int8)
    return bank


def save(path: str | os.PathLike, bank: dict) -> None:
    """Write the bank as a compressed npz (float16 geometry), atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrs = {k: (v.astype(np.float16) if v.dtype == np.float32 else v) for k, v in bank.items()}
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrs)
    os.replace(tmp, path)


def load(path: str | os.PathLike) -> dict:
    """Read a bank written by `save` (geometry back to float32)."""
    with np.load(path) as z:
        return {k: (z[k].astype(np.float32) if z[k].dtype == np.float16 else z[k]) for k in z.files}


def get(path: str | os.PathLike | None = None, **build_kw) -> dict:
    """Load the bank at path (default `assets/mesh_bank.npz`), building and saving it if missing."""
    path = Path(path) if path else DEFAULT_PATH
    if path.exists():
        return load(path)
    bank = build(**build_kw)
    save(path, bank)
    return bank
