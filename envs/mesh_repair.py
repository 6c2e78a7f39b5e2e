"""Mesh loading, units, orientation, repair, size check and body frame: the first steps of
`mesh_import.import_mesh`, and `MeshImportError`, the importer's one error type.

  load_mesh      trimesh, forced to one mesh (a .glb/.gltf scene is concatenated with its node transforms)
  choose_unit    file units -> metres: --unit, or guessed from the bounding box (refused when another
                 unit fits too); times --scale
  orient         --up y turns a y-up file z-up (auto: y for glTF, z otherwise); --yaw-align turns the
                 footprint's narrowest width onto y and its length onto x
  repair         merge vertices, drop degenerate and duplicate faces, fill holes, fix winding and
                 normals; refuses what stays open or non-manifold, naming the count
  check_size     refuses what the Panda cannot handle (any extent < 1 cm, footprint or height > 40 cm,
                 a graspable object wider than the 8 cm gripper across its narrow side)
  to_body_frame  origin at the bottom-face centre of the bounding box, z up, metres

Units: `load_mesh` returns file units; everything after `choose_unit`'s factor is in metres. Frames:
the file's frame, then z up (and yaw-aligned) after `orient`, then the body frame (envs/catalog.py).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import warnings

import numpy as np
import trimesh

from radar_mjx.envs import shape_descriptor

MESH_SUFFIXES = (".obj", ".stl", ".glb", ".gltf", ".ply", ".off")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}

# What the Panda (8 cm gripper, tabletop reach) can handle.
MIN_EXTENT_M = 0.01
MAX_FOOTPRINT_M = 0.40
MAX_HEIGHT_M = 0.40
GRIPPER_OPENING_M = 0.08
PLAUSIBLE_EXTENT_M = (0.02, 0.40)  # largest extent of a tabletop object, for --unit auto
OBJECT_EXTENT_M = (0.01, 3.0)     # largest extent of anything modelled as one object (a bead to a wardrobe)
SMALL_HOLE_FRACTION = 0.25        # --fill-holes small: holes of <= 4 edges or spanning < this x the diagonal


class MeshImportError(ValueError):
    """A mesh that cannot become a catalog entry: `where` is the file or flag, `problem` one line."""

    def __init__(self, where: str, problem: str):
        self.where, self.problem = where, problem
        super().__init__(f"{where}: {problem}")


@dataclasses.dataclass(frozen=True)
class UnitChoice:
    unit: str
    factor: float              # file units -> metres, --scale included
    guessed: bool
    alternatives: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class RepairReport:
    merged_vertices: int
    removed_faces: int
    filled_holes: int
    filled_edges: int
    components: int
    watertight: bool


# ----------------------------------------------------------------------------------------- load


def load_mesh(path: str) -> trimesh.Trimesh:
    """The file as one triangle mesh in file units (no processing yet)."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in MESH_SUFFIXES:
        raise MeshImportError(path, f"unsupported file type {ext or '(none)'!r}; give one of {', '.join(MESH_SUFFIXES)} "
                                    "(or an MJCF .xml for an articulated object)")
    if not os.path.isfile(path):
        raise MeshImportError(path, "no such file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:   # trimesh raises many types for bad files (an ImportError when it guesses a text encoding)
        detail = str(e).splitlines()[0] if str(e) and not isinstance(e, ImportError) else "unrecognised content"
        raise MeshImportError(path, f"cannot be read as a {ext} mesh ({detail}); is it a valid, uncorrupted {ext} file?") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshImportError(path, "holds no triangles (empty mesh, or only points/lines)")
    if not np.isfinite(mesh.vertices).all():
        raise MeshImportError(path, "has non-finite vertex coordinates")
    return mesh


def _size_text(extents_m: np.ndarray) -> str:
    return (" x ".join(f"{x:.3g}" for x in extents_m) + " m") if extents_m.max() >= 1.0 else format_cm(extents_m)


def choose_unit(path: str, extents: np.ndarray, unit: str, scale: float) -> UnitChoice:
    """File units -> metres. unit "auto": the units (m, cm, mm) under which the largest extent is a
    plausible tabletop size (2-40 cm): metres for glTF (its spec), else the one nearest 10 cm.
    A guess that scales the file's numbers by 10x or more (cm, mm) is refused when another unit
    would make the mesh a plausible object too (largest extent in OBJECT_EXTENT_M, 1 cm - 3 m):
    a box of 2 x 2 x 2 could be 2 cm or 2 m, and only the user knows which (--unit)."""
    extents = np.asarray(extents, np.float64)
    largest = float(np.max(extents))
    if unit != "auto":
        return UnitChoice(unit, UNITS[unit] * scale, False, ())
    ok = [u for u in UNITS if PLAUSIBLE_EXTENT_M[0] <= largest * UNITS[u] * scale <= PLAUSIBLE_EXTENT_M[1]]
    if not ok:
        raise MeshImportError(path, f"largest extent is {largest:.6g} file units (x --scale {scale:g}): no plausible "
                                    f"tabletop size in m, cm or mm (2-40 cm); pass --unit and/or --scale")
    if os.path.splitext(path)[1].lower() in (".glb", ".gltf") and "m" in ok:
        pick = "m"
    else:
        pick = min(ok, key=lambda u: abs(math.log(largest * UNITS[u] * scale / 0.1)))
    others = tuple(u for u in UNITS if u != pick
                   and OBJECT_EXTENT_M[0] <= largest * UNITS[u] * scale <= OBJECT_EXTENT_M[1])
    if UNITS[pick] <= 0.1 and others:
        alts = " or ".join(f"in {u} {_size_text(extents * UNITS[u] * scale)}" for u in others)
        raise MeshImportError(path, f"UNIT UNCLEAR: --unit auto would read it in {pick} as "
                                    f"{_size_text(extents * UNITS[pick] * scale)}, but {alts} is a plausible object "
                                    f"too; say which: --unit {pick} or " + " or ".join(f"--unit {u}" for u in others))
    return UnitChoice(pick, UNITS[pick] * scale, True, others)


def resolve_up(path: str, up: str) -> str:
    """The file's up axis: `up` unless "auto", then y for glTF (+Y is up by its spec), else z."""
    if up != "auto":
        return up
    return "y" if os.path.splitext(path)[1].lower() in (".glb", ".gltf") else "z"


def orient(mesh: trimesh.Trimesh, up: str, yaw_align: bool) -> tuple[trimesh.Trimesh, float]:
    """Rotate so z is up (--up y: +90 deg about x) and, with yaw_align, turn the footprint's
    narrowest width onto y (the grasp side) and its length onto x. Returns the mesh and the yaw (deg)."""
    m = mesh.copy()
    if up == "y":
        m.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    yaw = 0.0
    if yaw_align:
        yaw = shape_descriptor.footprint_yaw(m.vertices[:, :2])
        if abs(yaw) > 1e-9:
            m.apply_transform(trimesh.transformations.rotation_matrix(yaw, [0, 0, 1]))
    return m, math.degrees(yaw)


# --------------------------------------------------------------------------------------- repair


def _edge_counts(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges [E, 2] and how many faces share each."""
    return np.unique(mesh.edges_sorted, axis=0, return_counts=True)


def _boundary_loops(mesh: trimesh.Trimesh) -> list[list[int]] | None:
    """Vertex loops of the open boundary, in the direction the adjacent faces traverse them;
    None when the boundary is not a set of simple loops (a vertex with two open edges out)."""
    edges, counts = _edge_counts(mesh)
    open_set = {tuple(e) for e in edges[counts == 1]}
    nxt: dict[int, int] = {}
    for a, b in mesh.edges:                       # directed, in face order
        if (min(a, b), max(a, b)) in open_set:
            if a in nxt:
                return None
            nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v not in nxt:
                return None
            v = nxt[v]
        if v != start:
            return None
        loops.append(loop)
    return loops


def repair(mesh: trimesh.Trimesh, path: str, fill_holes: str = "small") -> tuple[trimesh.Trimesh, RepairReport]:
    """A watertight, consistently wound, outward-facing copy of `mesh`, or MeshImportError naming
    what stays broken. fill_holes: "small" fills holes of <= 4 edges (a missing triangle or quad)
    or spanning < 25 % of the object's diagonal (a fan from the hole's centroid), "all" fills every
    hole, "none" fills nothing. A large many-edged hole is usually an open shell (a cup made of one
    sheet): capping it would turn a container into a solid, so "small" refuses it."""
    if importlib.util.find_spec("networkx") is None:      # trimesh's winding repair needs it
        raise MeshImportError(path, "mesh repair needs the networkx package: pip install 'radar-mjx[objects]'")
    m = mesh.copy()
    nv, nf = len(m.vertices), len(m.faces)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    merged = nv - len(m.vertices)
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    removed = nf - len(m.faces)
    if len(m.faces) == 0:
        raise MeshImportError(path, "holds only degenerate triangles")
    _, counts = _edge_counts(m)
    if (counts > 2).any():
        raise MeshImportError(path, f"non-manifold: {int((counts > 2).sum())} edges are shared by more than two "
                                    "triangles; separate or merge the touching parts in a modeller")
    filled_holes = filled_edges = 0
    if (counts == 1).any():
        loops = _boundary_loops(m)
        if loops is None:
            raise MeshImportError(path, f"not watertight: {int((counts == 1).sum())} open edges whose holes are not "
                                        "simple loops (cannot be repaired); close the mesh in a modeller")
        diag = float(np.linalg.norm(m.extents))
        verts, faces = [m.vertices], [m.faces]
        n = len(m.vertices)
        for loop in loops:
            span = float(np.linalg.norm(np.ptp(m.vertices[loop], axis=0)))
            small = len(loop) <= 4 or span <= SMALL_HOLE_FRACTION * diag      # a missing triangle or quad, or a pinhole
            if fill_holes == "none" or (fill_holes == "small" and not small):
                continue
            ring = np.asarray(loop)
            if len(ring) == 3:
                faces.append(ring[::-1][None, :])
            else:
                verts.append(m.vertices[ring].mean(0, keepdims=True))
                faces.append(np.stack([np.roll(ring, -1), ring, np.full(len(ring), n)], 1))
                n += 1
            filled_holes += 1
            filled_edges += len(loop)
        m = trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)
        _, counts = _edge_counts(m)
        if (counts == 1).any():
            open_edges = int((counts == 1).sum())
            spans = [float(np.linalg.norm(np.ptp(m.vertices[lp], axis=0))) for lp in (_boundary_loops(m) or [])]
            largest = f" (the largest spans {max(spans) * 100:.3g} cm)" if spans else ""
            hint = ("a large hole: a surface without thickness (e.g. an open cup made of one sheet)? give it walls "
                    "(Blender: Solidify) or pass --fill-holes all to cap it" if fill_holes == "small" else
                    "pass --fill-holes small or all, or close it in a modeller")
            raise MeshImportError(path, f"not watertight: {open_edges} open edges in {len(spans) or '?'} holes remain "
                                        f"after repair{largest}; {hint}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trimesh.repair.fix_normals(m, multibody=True)
    if not (m.is_watertight and m.is_winding_consistent) or not m.volume > 0:
        raise MeshImportError(path, "could not be made a closed, consistently oriented solid (self-intersecting "
                                    "or inside-out pieces?)")
    return m, RepairReport(merged, removed, filled_holes, filled_edges, int(m.body_count), bool(m.is_watertight))


# ----------------------------------------------------------------------------------- size, frame


def format_cm(v) -> str:
    """Lengths in metres as "a x b x c cm" for messages (also the foot's, in mesh_analysis)."""
    return " x ".join(f"{x * 100:.3g}" for x in v) + " cm"


def check_size(path: str, extents_m: np.ndarray, unit: UnitChoice, tags: tuple[str, ...] | None) -> None:
    """Refuse sizes the Panda cannot handle; the message names the size and the flags to fix it."""
    how = f"(read as {unit.unit}{', guessed' if unit.guessed else ''}, scale {unit.factor / UNITS[unit.unit]:g})"
    fix = "check --unit / --scale"
    if extents_m.min() < MIN_EXTENT_M:
        raise MeshImportError(path, f"too small: {format_cm(extents_m)} {how}; every extent must be >= "
                                    f"{MIN_EXTENT_M * 100:g} cm: {fix}")
    if extents_m[:2].max() > MAX_FOOTPRINT_M or extents_m[2] > MAX_HEIGHT_M:
        raise MeshImportError(path, f"too large: {format_cm(extents_m)} {how}; the footprint and height must be <= "
                                    f"{MAX_FOOTPRINT_M * 100:g} cm for the Panda's table: {fix}")
    if tags is not None and "graspable" in tags and extents_m[:2].min() > GRIPPER_OPENING_M:
        raise MeshImportError("--tags graspable", f"{os.path.basename(path)} is {extents_m[:2].min() * 100:.3g} cm "
                                                  f"across its narrow side, wider than the {GRIPPER_OPENING_M * 100:g} cm "
                                                  "gripper opening; drop the tag or shrink it with --scale")


def to_body_frame(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Translate so the bounding box's bottom-face centre is the origin; returns the shift (m)."""
    lo, hi = mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    m = mesh.copy()
    m.apply_translation(shift)
    return m, shift
