"""Convex decomposition of a repaired body-frame mesh (metres) into MJX-collidable parts, and its
surface samples.

  decompose        coacd convex parts (<= --max-parts), each cut to MJX's vertex limit MAX_PART_VERTICES
  limit_vertices   a convex hull cut down to MAX_PART_VERTICES / MAX_FACET_VERTICES
  surface_samples  [N, 6] float32: points (m) and outward normals, seeded
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from radar_mjx.envs.mesh_repair import MeshImportError

# MJX-JAX collides convex meshes with a separating-axis test whose cost grows with the vertex
# count: "for convex-convex collisions, the convex mesh should have roughly fewer than 32
# vertices" (MuJoCo docs, MJX sharp bits; DESIGN.md: <= ~32). Parts collide with other objects'
# parts, so every part is cut to this. MJX also samples down polygons of more than 20 vertices
# (mjx/_src/mesh.py, _MAX_HULL_FACE_VERTICES), so no coplanar facet may exceed that.
MAX_PART_VERTICES = 32
MAX_FACET_VERTICES = 20
MAX_PARTS = 16
# CoACD's tree search: "full" is its defaults; "fast" (~4x quicker; a 12-sided hollow cup: part
# volume / mesh volume 1.036 against 1.008, 16 parts either way) for quick imports and tests.
COACD_EFFORT = {"full": {}, "fast": {"mcts_iterations": 30, "mcts_nodes": 10, "resolution": 500}}


@dataclasses.dataclass(frozen=True)
class Parts:
    meshes: tuple[trimesh.Trimesh, ...]
    vertex_counts: tuple[int, ...]
    simplified: int                            # parts cut down to MAX_PART_VERTICES / MAX_FACET_VERTICES
    volume_ratio: float                        # sum of part volumes / mesh volume (overlaps count twice)


# -------------------------------------------------------------------------------- decomposition


def limit_vertices(hull: trimesh.Trimesh, max_vertices: int, max_facet: int) -> tuple[trimesh.Trimesh, bool]:
    """Convex hull cut down (farthest-point subset of its vertices, extremes first) until it has
    <= max_vertices vertices and no coplanar facet of more than max_facet vertices."""
    v = np.asarray(hull.vertices)

    def facet_max(h):
        return max((len(np.unique(h.faces[f])) for f in h.facets), default=3)

    if len(v) <= max_vertices and facet_max(hull) <= max_facet:
        return hull, False
    keep = min(max_vertices, len(v))
    while True:
        chosen = [int(i) for i in np.unique(np.concatenate([v.argmin(0), v.argmax(0)]))][:keep]
        d = np.min(np.linalg.norm(v[:, None] - v[chosen][None], axis=2), axis=1)
        while len(chosen) < keep:
            i = int(np.argmax(d))
            chosen.append(i)
            d = np.minimum(d, np.linalg.norm(v - v[i], axis=1))
        out = trimesh.convex.convex_hull(v[chosen])
        if facet_max(out) <= max_facet or keep <= 8:
            return out, True
        keep -= 2


def decompose(mesh: trimesh.Trimesh, path: str, threshold: float, max_parts: int, seed: int = 0,
              effort: str = "full") -> Parts:
    """Convex decomposition with CoACD; every part a convex hull within MJX's limits. The mesh is
    already repaired, so CoACD's own remeshing is off (it voxelises a mesh whose closed
    components intersect, e.g. a handle sunk into a wall: minutes instead of seconds)."""
    try:
        import coacd
    except ImportError:
        raise MeshImportError(path, "convex decomposition needs the coacd package: pip install 'radar-mjx[objects]'") from None
    coacd.set_log_level("error")
    try:
        raw = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32)),
                              threshold=threshold, max_convex_hull=max_parts, preprocess_mode="off",
                              decimate=True, max_ch_vertex=MAX_PART_VERTICES, seed=seed, **COACD_EFFORT[effort])
    except Exception as e:   # coacd raises RuntimeError / ValueError from its C++ core
        raise MeshImportError(path, f"convex decomposition (coacd) failed: {type(e).__name__}: {e}") from None
    meshes, simplified = [], 0
    for verts, faces in raw or []:
        if len(verts) < 4:
            continue
        try:
            hull = trimesh.convex.convex_hull(np.asarray(verts, np.float64))
        except Exception:   # qhull: flat or degenerate part
            continue
        if hull.volume < 1e-9:
            continue
        hull, cut = limit_vertices(hull, MAX_PART_VERTICES, MAX_FACET_VERTICES)
        simplified += int(cut)
        meshes.append(hull)
    if not meshes:
        raise MeshImportError(path, "convex decomposition (coacd) failed: it returned no usable convex part")
    if len(meshes) > max_parts:
        raise MeshImportError(path, f"convex decomposition gave {len(meshes)} parts, more than --max-parts {max_parts}")
    vol = sum(float(p.volume) for p in meshes)
    return Parts(tuple(meshes), tuple(len(p.vertices) for p in meshes), simplified, vol / float(mesh.volume))


def surface_samples(mesh: trimesh.Trimesh, count: int, seed: int) -> np.ndarray:
    """[count, 6] float32: area-uniform surface points (m, body frame) and their outward face normals."""
    pts, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.concatenate([pts, mesh.face_normals[face]], 1).astype(np.float32)
