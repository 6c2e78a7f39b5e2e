"""Mesh -> catalog entry: the pipeline behind `radar-mjx objects import FILE.obj|.stl|.glb|.ply`.

Each step is a function with a typed result; `import_mesh` runs them in this order and
`write_entry` publishes the folder (layout and body frame: envs/catalog.py):

  load_mesh      trimesh, forced to one mesh (a .glb/.gltf scene is concatenated with its node transforms)
  choose_unit    file units -> metres: --unit, or guessed from the bounding box; times --scale
  orient         --up y turns a y-up file z-up (auto: y for glTF, z otherwise); --yaw-align turns the
                 footprint's narrowest width onto y and its length onto x
  repair         merge vertices, drop degenerate and duplicate faces, fill holes, fix winding and
                 normals; refuses what stays open or non-manifold, naming the count
  check_size     refuses what the Panda cannot handle (any extent < 1 cm, footprint or height > 40 cm,
                 a graspable object wider than the 8 cm gripper across its narrow side)
  to_body_frame  origin at the bottom-face centre of the bounding box, z up, metres
  mass_props     mass, centre of mass, inertia (diagonal in the body frame) from density or --mass-kg
  analyse        top-down / bottom-up heightmaps: cavity (container), flat top (surface), bottom patch
  plan_foot      the resting foot (the cup lesson: a convex mesh resting on a plane chattered on MJX,
                 a box does not): a box 2 mm thick, bottom at z = 0, centred at (0, 0) in xy, inside
                 the bottom contact patch; the mesh and its parts are lifted FOOT_GAP_M = 0.5 mm so
                 only the foot touches the table. foot_half_m = its half-sizes; its centre is
                 (0, 0, foot_half_m[2]).
  decompose      coacd convex parts (<= --max-parts), each cut to MJX's vertex limit MAX_PART_VERTICES
  surface_samples  [N, 6] float32: points (m) and outward normals, seeded
  guess          affordance tags and shape class when not given (reported as guesses)

Errors are MeshImportError: one line naming the file (or the flag) and the problem.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import math
import os
import shutil
import warnings

import numpy as np
import trimesh
from scipy import ndimage, spatial

from radar_mjx.envs import catalog, shape_descriptor

IMPORTER_VERSION = 1
MESH_SUFFIXES = (".obj", ".stl", ".glb", ".gltf", ".ply", ".off")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}

# What the Panda (8 cm gripper, tabletop reach) can handle.
MIN_EXTENT_M = 0.01
MAX_FOOTPRINT_M = 0.40
MAX_HEIGHT_M = 0.40
GRIPPER_OPENING_M = 0.08
GRASP_GUESS_MAX_M = 0.07          # guessed graspable only with 1 cm of opening to spare
MAX_MOVABLE_MASS_KG = 3.0         # the Panda's payload
PLAUSIBLE_EXTENT_M = (0.02, 0.40)  # largest extent of a tabletop object, for --unit auto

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

FOOT_GAP_M = 0.0005
FOOT_HALF_Z_M = 0.001
FOOT_MIN_HALF_M = 0.004
CONTACT_BAND_M = 0.0015           # bottom patch: surface within this height of the lowest point
SMALL_HOLE_FRACTION = 0.25        # --fill-holes small: holes of <= 4 edges or spanning < this x the diagonal


class MeshImportError(ValueError):
    """A mesh that cannot become a catalog entry: `where` is the file or flag, `problem` one line."""

    def __init__(self, where: str, problem: str):
        self.where, self.problem = where, problem
        super().__init__(f"{where}: {problem}")


@dataclasses.dataclass(frozen=True)
class ImportOptions:
    """What the user chose (None / "" / "auto" = guess). Units: metres, kg, kg/m^3."""

    name: str
    unit: str = "auto"
    scale: float = 1.0
    up: str = "auto"                # auto (glTF: y, its spec; other formats: z) | z | y
    yaw_align: bool = True
    density: float | None = None
    mass_kg: float | None = None
    tags: tuple[str, ...] | None = None
    shape: str = ""
    label: str = ""
    role: str = "movable"
    friction: float = 1.0
    fill_holes: str = "small"       # small | all | none
    foot: str = "auto"              # auto | off
    coacd_threshold: float = 0.05
    max_parts: int = MAX_PARTS
    effort: str = "full"            # full (CoACD's defaults) | fast (lighter tree search, ~4x quicker)
    num_samples: int = 2048
    seed: int = 0


DEFAULT_DENSITY = 700.0   # kg/m^3, between wood and plastic; used when neither density nor mass is given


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


@dataclasses.dataclass(frozen=True)
class MassProps:
    """volume m^3, density kg/m^3, mass kg, com [3] m and inertia diag [3] kg m^2 (body frame,
    about the COM); offdiag_ratio: largest off-diagonal term over the largest diagonal one."""

    volume_m3: float
    density: float
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kgm2: tuple[float, float, float]
    offdiag_ratio: float


@dataclasses.dataclass(frozen=True)
class Heightmaps:
    """Vertical ray casts on a grid over the footprint (body frame): top[i, j] = highest surface,
    bottom[i, j] = lowest, NaN where the column misses; cell centres x[i], y[j] (m)."""

    x: np.ndarray
    y: np.ndarray
    top: np.ndarray
    bottom: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.top)


@dataclasses.dataclass(frozen=True)
class Analysis:
    """Geometry read from the heightmaps and the hull, all in the (unlifted) body frame."""

    solidity: float                            # mesh volume / convex hull volume
    container: catalog.Container | None        # cavity open at the top, if any
    cavity_offset_m: float                     # cavity centre's distance from the body origin (xy), 0 if none
    flat_top_fraction: float                   # footprint fraction within 2 mm of the top
    bottom_patch: np.ndarray                   # bool [nx, ny]: cells resting on the table
    foot_fit_half_m: tuple[float, float]       # largest centred rectangle inside the patch's hull


@dataclasses.dataclass(frozen=True)
class Parts:
    meshes: tuple[trimesh.Trimesh, ...]
    vertex_counts: tuple[int, ...]
    simplified: int                            # parts cut down to MAX_PART_VERTICES / MAX_FACET_VERTICES
    volume_ratio: float                        # sum of part volumes / mesh volume (overlaps count twice)


@dataclasses.dataclass
class ImportResult:
    """An entry ready to write: the CatalogObject, the meshes and samples for its folder, and the
    report (checks done, guesses made) printed by the CLI."""

    entry: catalog.CatalogObject
    visual: trimesh.Trimesh
    parts: tuple[trimesh.Trimesh, ...]
    samples: np.ndarray
    report: dict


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


def choose_unit(path: str, extents: np.ndarray, unit: str, scale: float) -> UnitChoice:
    """File units -> metres. unit "auto": the units (m, cm, mm) under which the largest extent is a
    plausible tabletop size (2-40 cm): metres for glTF (its spec), else the one nearest 10 cm."""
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
    return UnitChoice(pick, UNITS[pick] * scale, True, tuple(u for u in ok if u != pick))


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


def _cm(v) -> str:
    return " x ".join(f"{x * 100:.3g}" for x in v) + " cm"


def check_size(path: str, extents_m: np.ndarray, unit: UnitChoice, tags: tuple[str, ...] | None) -> None:
    """Refuse sizes the Panda cannot handle; the message names the size and the flags to fix it."""
    how = f"(read as {unit.unit}{', guessed' if unit.guessed else ''}, scale {unit.factor / UNITS[unit.unit]:g})"
    fix = "check --unit / --scale"
    if extents_m.min() < MIN_EXTENT_M:
        raise MeshImportError(path, f"too small: {_cm(extents_m)} {how}; every extent must be >= "
                                    f"{MIN_EXTENT_M * 100:g} cm: {fix}")
    if extents_m[:2].max() > MAX_FOOTPRINT_M or extents_m[2] > MAX_HEIGHT_M:
        raise MeshImportError(path, f"too large: {_cm(extents_m)} {how}; the footprint and height must be <= "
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


def mass_props(mesh: trimesh.Trimesh, density: float | None, mass_kg: float | None) -> MassProps:
    """Mass properties of the solid: from `mass_kg` (uniform density = mass / volume) or `density`."""
    vol = float(mesh.volume)
    rho = mass_kg / vol if mass_kg else (density or DEFAULT_DENSITY)
    m = mesh.copy()
    m.density = rho
    inertia = np.asarray(m.moment_inertia)
    diag = np.diag(inertia)
    off = np.abs(inertia - np.diag(diag)).max()
    return MassProps(vol, rho, float(m.mass), tuple(float(x) for x in m.center_mass),
                     tuple(float(x) for x in diag), float(off / max(diag.max(), 1e-30)))


# ------------------------------------------------------------------------------------- analysis


def heightmaps(mesh: trimesh.Trimesh, cells: int = 48) -> Heightmaps:
    """Cast vertical rays through `cells` cell centres along the longer footprint side (square cells)."""
    lo, hi = mesh.bounds
    cell = max(hi[0] - lo[0], hi[1] - lo[1]) / cells
    nx = max(int(math.ceil((hi[0] - lo[0]) / cell - 1e-9)), 1)
    ny = max(int(math.ceil((hi[1] - lo[1]) / cell - 1e-9)), 1)
    x = lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
    y = lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
    tri = mesh.triangles                                            # [T, 3, 3]
    # Grid cells each triangle's xy box covers, enumerated as (triangle, cell) pairs.
    i0 = np.clip(np.searchsorted(x, tri[:, :, 0].min(1)), 0, nx)
    i1 = np.clip(np.searchsorted(x, tri[:, :, 0].max(1), side="right"), 0, nx)
    j0 = np.clip(np.searchsorted(y, tri[:, :, 1].min(1)), 0, ny)
    j1 = np.clip(np.searchsorted(y, tri[:, :, 1].max(1), side="right"), 0, ny)
    ni, nj = np.maximum(i1 - i0, 0), np.maximum(j1 - j0, 0)
    cnt = ni * nj
    t = np.repeat(np.arange(len(tri)), cnt)
    k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    nj_t = np.maximum(nj[t], 1)
    ci, cj = i0[t] + k // nj_t, j0[t] + k % nj_t
    a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
    px, py = x[ci], y[cj]
    det = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(det) > 1e-18
    det = np.where(ok, det, 1.0)
    w0 = ((b[:, 1] - c[:, 1]) * (px - c[:, 0]) + (c[:, 0] - b[:, 0]) * (py - c[:, 1])) / det
    w1 = ((c[:, 1] - a[:, 1]) * (px - c[:, 0]) + (a[:, 0] - c[:, 0]) * (py - c[:, 1])) / det
    w2 = 1 - w0 - w1
    eps = -1e-9
    inside = ok & (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
    z = w0 * a[:, 2] + w1 * b[:, 2] + w2 * c[:, 2]
    flat = ci * ny + cj
    top = np.full(nx * ny, -np.inf)
    bot = np.full(nx * ny, np.inf)
    np.maximum.at(top, flat[inside], z[inside])
    np.minimum.at(bot, flat[inside], z[inside])
    top[~np.isfinite(top)] = np.nan
    bot[~np.isfinite(bot)] = np.nan
    return Heightmaps(x, y, top.reshape(nx, ny), bot.reshape(nx, ny))


def _centred_rect(mask: np.ndarray, x: np.ndarray, y: np.ndarray, aspect: float) -> tuple[float, float]:
    """Largest rectangle centred on the origin with half-sizes (s, s * aspect) whose cells all lie in
    `mask`, minus half a cell (m). (0, 0) if the origin's cell is not in the mask."""
    cell = min(x[1] - x[0] if len(x) > 1 else 1.0, y[1] - y[0] if len(y) > 1 else 1.0)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    lo, hi = 0.0, max(np.abs(x).max(), np.abs(y).max() / max(aspect, 1e-9)) + cell
    for _ in range(40):
        s = (lo + hi) / 2
        sel = (np.abs(gx) <= s) & (np.abs(gy) <= s * aspect)
        if sel.any() and mask[sel].all():
            lo = s
        else:
            hi = s
    if lo <= 0:
        return 0.0, 0.0
    return max(lo - cell / 2, 0.0), max(lo * aspect - cell / 2, 0.0)


def _hull_mask(cells: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Cells whose centres lie in the convex hull of the cells set in `cells` (grown by half a cell)."""
    gx, gy = np.meshgrid(x, y, indexing="ij")
    pts = np.stack([gx[cells], gy[cells]], 1)
    if len(pts) < 3:
        return cells.copy()
    half = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * 0.5 * np.array([x[1] - x[0] if len(x) > 1 else 0,
                                                                            y[1] - y[0] if len(y) > 1 else 0])
    corners = (pts[:, None, :] + half[None]).reshape(-1, 2)
    try:
        hull = spatial.ConvexHull(corners)
    except spatial.QhullError:
        return cells.copy()
    q = np.stack([gx.ravel(), gy.ravel()], 1)
    inside = (q @ hull.equations[:, :2].T + hull.equations[:, 2] <= 1e-12).all(1)
    return inside.reshape(cells.shape)


def _spill_height(top: np.ndarray, hit: np.ndarray, x: np.ndarray, y: np.ndarray, cx: float, cy: float,
                  directions: int = 32) -> float:
    """Lowest rim height around (cx, cy): along each of `directions` rays out of the footprint, the
    highest surface crossed; the minimum over rays (where poured water would spill over)."""
    cell = min(x[1] - x[0] if len(x) > 1 else 1.0, y[1] - y[0] if len(y) > 1 else 1.0)
    reach = math.hypot(np.ptp(x), np.ptp(y)) + cell
    t = np.arange(0.0, reach, cell / 2)
    highs = []
    for a in 2 * np.pi * np.arange(directions) / directions:
        i = np.rint((cx + t * np.cos(a) - x[0]) / (x[1] - x[0] if len(x) > 1 else 1.0)).astype(int)
        j = np.rint((cy + t * np.sin(a) - y[0]) / (y[1] - y[0] if len(y) > 1 else 1.0)).astype(int)
        ok = (i >= 0) & (i < len(x)) & (j >= 0) & (j < len(y))
        i, j = i[ok], j[ok]
        h = top[i, j][hit[i, j]]
        if len(h):
            highs.append(float(h.max()))
    return min(highs) if highs else float(np.nanmax(top))


def analyse(mesh: trimesh.Trimesh) -> Analysis:
    """Cavity, flat top and bottom patch of a body-frame (unlifted) mesh."""
    hm = heightmaps(mesh)
    lo, hi = mesh.bounds
    height = hi[2] - lo[2]
    hull_vol = float(mesh.convex_hull.volume)
    solidity = float(mesh.volume / hull_vol) if hull_vol > 0 else 1.0
    hit = hm.hit
    top = np.where(hit, hm.top, -np.inf)

    # Cavity: a connected region seen from above well below the rim, walled in on every side.
    container, offset = None, 0.0
    depth_min = max(0.01, 0.25 * height)
    low = hit & (top <= hi[2] - depth_min)
    labels, n = ndimage.label(low)
    if n:
        sizes = ndimage.sum(low, labels, range(1, n + 1))
        comp = labels == (1 + int(np.argmax(sizes)))
        ring = ndimage.binary_dilation(comp) & ~comp
        touches_edge = comp[0].any() or comp[-1].any() or comp[:, 0].any() or comp[:, -1].any()
        if not touches_edge and ring.any() and hit[ring].all():
            gx, gy = np.meshgrid(hm.x, hm.y, indexing="ij")
            cx, cy = float(gx[comp].mean()), float(gy[comp].mean())
            floor_z = float(np.percentile(top[comp], 2))          # the lowest inner surface (a bowl's bottom)
            rim_z = _spill_height(top, hit, hm.x, hm.y, cx, cy)
            offset = math.hypot(cx, cy)
            ext = (np.ptp(gx[comp]), np.ptp(gy[comp]))
            hx, hy = _centred_rect(comp, hm.x, hm.y, ext[1] / max(ext[0], 1e-9))
            if rim_z - floor_z >= depth_min * 0.8 and min(hx, hy) >= 0.01:
                container = catalog.Container((round(float(hx), 5), round(float(hy), 5)), round(floor_z, 5), round(rim_z, 5))

    flat_top = float(np.mean(top[hit] >= hi[2] - 0.002)) if hit.any() else 0.0

    bottom = np.where(hit, hm.bottom, np.inf)
    patch = hit & (bottom <= lo[2] + CONTACT_BAND_M)
    fit = (0.0, 0.0)
    if patch.sum() >= 3:
        filled = _hull_mask(patch, hm.x, hm.y)
        gx, gy = np.meshgrid(hm.x, hm.y, indexing="ij")
        ext = (np.ptp(gx[filled]), np.ptp(gy[filled]))
        fit = _centred_rect(filled, hm.x, hm.y, ext[1] / max(ext[0], 1e-9))
    return Analysis(solidity, container, offset, flat_top, patch, fit)


def plan_foot(analysis: Analysis, com_m, role: str, mode: str) -> tuple[tuple[float, float, float] | None, str]:
    """The foot's half-sizes (or None) and why: 90 % of the largest centred rectangle inside the
    bottom patch's hull, at least FOOT_MIN_HALF_M, and the COM above it."""
    if mode == "off":
        return None, "off (--foot off): the mesh parts rest on the table (may chatter on MJX)"
    if role != "movable":
        return None, "none: fixtures are mocap bodies and do not rest on contacts"
    hx, hy = (0.9 * v for v in analysis.foot_fit_half_m)
    if min(hx, hy) < FOOT_MIN_HALF_M:
        return None, (f"none: no flat bottom patch under the origin wide enough ({hx * 100:.2g} x {hy * 100:.2g} cm "
                      "half-size); the mesh parts rest on the table and may chatter on MJX")
    if abs(com_m[0]) > 0.9 * hx or abs(com_m[1]) > 0.9 * hy:
        return None, (f"none: the centre of mass ({com_m[0] * 100:.2g}, {com_m[1] * 100:.2g}) cm is not above the "
                      "largest foot that fits; the mesh parts rest on the table")
    return (round(float(hx), 5), round(float(hy), 5), FOOT_HALF_Z_M), f"box {_cm((2 * hx, 2 * hy, 2 * FOOT_HALF_Z_M))} under the bottom"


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


# --------------------------------------------------------------------------------------- guesses


def guess_tags(size_m, analysis: Analysis, mass_kg: float, role: str, has_foot: bool) -> tuple[tuple[str, ...], dict]:
    """Affordances from geometry, with the reason for each."""
    tags, why = [], {}
    narrow, wide, height = min(size_m[:2]), max(size_m[:2]), size_m[2]
    if analysis.container is not None:
        tags.append("container")
        why["container"] = (f"cavity open at the top, {analysis.container.rim_z_m - analysis.container.floor_z_m:.3f} m "
                            f"deep, solidity {analysis.solidity:.2f}")
    if role == "movable":
        if narrow <= GRASP_GUESS_MAX_M and height >= 0.02 and mass_kg <= 1.0:
            tags.append("graspable")
            why["graspable"] = f"narrow side {narrow * 100:.3g} cm <= {GRASP_GUESS_MAX_M * 100:g} cm, {mass_kg:.3g} kg"
        if has_foot and wide <= 0.25 and mass_kg <= 1.0:
            tags.append("pushable")
            why["pushable"] = f"flat bottom, footprint {wide * 100:.3g} cm <= 25 cm, {mass_kg:.3g} kg"
    if analysis.container is None and analysis.flat_top_fraction >= 0.5 and narrow >= 0.04:
        tags.append("surface")
        why["surface"] = f"flat top over {analysis.flat_top_fraction:.0%} of the footprint, >= 4 cm across"
    return tuple(tags), why


def guess_shape(size_m, analysis: Analysis, samples: np.ndarray) -> tuple[str, str]:
    """A shape class name from geometry, and why."""
    narrow, wide, h = min(size_m[:2]), max(size_m[:2]), size_m[2]
    d = shape_descriptor.descriptor(samples[:, :3], samples[:, 3:])
    box_fill, foot_fill = d[shape_descriptor.BLOCKS["fill"]]
    prof = d[shape_descriptor.BLOCKS["profile"]]
    if analysis.container is not None:
        if h < 0.25 * narrow:
            return "tray", "container with a rim lower than a quarter of its width"
        if analysis.cavity_offset_m > 0.1 * wide:
            return "mug", f"container whose cavity sits {analysis.cavity_offset_m * 100:.2g} cm off centre (a handle)"
        if foot_fill > 0.9:
            return "bin", "container with a rectangular footprint"
        if h < 0.7 * narrow:
            return "bowl", "container wider than tall"
        return "cup", "container taller than wide"
    if h < 0.4 * narrow:
        return "slab", "height under 40 % of the narrow side"
    if box_fill > 0.9:
        return "cuboid", f"fills {box_fill:.0%} of its bounding box"
    round_foot = 0.72 <= foot_fill <= 0.84
    if round_foot and h > 1.5 * wide and prof[-1] < 0.6 and prof[:3].min() > 0.85:
        return "bottle", "round, tall, with a neck (top radius < 60 % of the body's)"
    if round_foot and prof.min() > 0.8:
        return "cylinder", "round footprint, near-constant radius"
    if round_foot:
        return "cone" if prof[0] < prof[-1] * 0.8 or prof[-1] < prof[0] * 0.8 else "round", "round footprint, tapered"
    return "object", "no simple class fits"


# ----------------------------------------------------------------------------------------- main


def file_sha256(path: str) -> str:
    """Hex sha256 of a (small) source file, for the entry's provenance."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def import_mesh(path: str, opt: ImportOptions) -> ImportResult:
    """Run the pipeline on one mesh file; nothing is written (see `write_entry`)."""
    raw = load_mesh(path)
    unit = choose_unit(path, raw.extents, opt.unit, opt.scale)
    scaled = raw.copy()
    scaled.apply_scale(unit.factor)
    repaired, rep = repair(scaled, path, opt.fill_holes)
    up = resolve_up(path, opt.up)
    oriented, yaw_deg = orient(repaired, up, opt.yaw_align)
    check_size(path, oriented.extents, unit, opt.tags)
    body, _ = to_body_frame(oriented)
    mp = mass_props(body, opt.density, opt.mass_kg)
    if opt.role == "movable" and mp.mass_kg > MAX_MOVABLE_MASS_KG:
        flag = "--mass-kg" if opt.mass_kg else "--density"
        raise MeshImportError(flag, f"{os.path.basename(path)} would weigh {mp.mass_kg:.3g} kg (volume "
                                    f"{mp.volume_m3 * 1e6:.4g} cm^3 at {mp.density:.4g} kg/m^3), over the Panda's "
                                    f"{MAX_MOVABLE_MASS_KG:g} kg payload; lower {flag} or import it as --role fixture")
    an = analyse(body)
    foot, foot_why = plan_foot(an, mp.com_m, opt.role, opt.foot)
    lift = FOOT_GAP_M if foot else 0.0
    if lift:
        body.apply_translation([0, 0, lift])
        mp = dataclasses.replace(mp, com_m=(mp.com_m[0], mp.com_m[1], mp.com_m[2] + lift))
        if an.container is not None:
            c = an.container
            an = dataclasses.replace(an, container=catalog.Container(c.inner_half_m, round(c.floor_z_m + lift, 5),
                                                                     round(c.rim_z_m + lift, 5)))
    parts = decompose(body, path, opt.coacd_threshold, opt.max_parts, opt.seed, opt.effort)
    samples = surface_samples(body, opt.num_samples, opt.seed)
    size = tuple(float(v) for v in (body.extents[0], body.extents[1], body.bounds[1, 2]))

    guessed = []
    if opt.tags is None:
        tags, tag_why = guess_tags(size, an, mp.mass_kg, opt.role, foot is not None)
        guessed.append("tags")
    else:
        tags, tag_why = opt.tags, {}
    if "container" in tags and an.container is None:
        raise MeshImportError("--tags container", f"{os.path.basename(path)} has no cavity open at the top that the "
                                                  "importer can measure (inner floor and rim); drop the tag")
    if opt.shape:
        shape, shape_why = opt.shape, "given"
    else:
        shape, shape_why = guess_shape(size, an, samples)
        guessed.append("shape")
    label = opt.label or opt.name.replace("_", " ")
    grasp = float(min(size[:2])) if "graspable" in tags else 0.0
    desc = shape_descriptor.descriptor(samples[:, :3], samples[:, 3:])
    entry = catalog.CatalogObject(
        name=opt.name, label=label, shape=shape, role=opt.role, tags=tuple(tags),
        size_m=tuple(round(v, 6) for v in size), mass_kg=round(mp.mass_kg, 6),
        com_m=tuple(round(v, 6) for v in mp.com_m), inertia_kgm2=tuple(float(f"{v:.6g}") for v in mp.inertia_kgm2),
        friction=opt.friction, grasp_width_m=round(grasp, 6), foot_half_m=foot,
        collision_meshes=tuple(f"collision_{i}.obj" for i in range(len(parts.meshes))),
        descriptor=tuple(float(f"{v:.6g}") for v in desc),
        container=an.container if "container" in tags else None,
        source={"file": os.path.basename(path), "sha256": file_sha256(path), "unit": unit.unit,
                "scale": float(opt.scale), "up": up, "yaw_deg": round(yaw_deg, 4), "density_kg_m3": round(mp.density, 4),
                "coacd_threshold": float(opt.coacd_threshold), "coacd_effort": opt.effort, "guessed": guessed, "importer_version": IMPORTER_VERSION})
    entry.check(f"{opt.name}/{catalog.ENTRY_FILE}")
    report = {
        "unit": {"unit": unit.unit, "guessed": unit.guessed, "also_plausible": list(unit.alternatives),
                 "factor_to_m": unit.factor},
        "size_cm": [round(v * 100, 2) for v in size], "up": up, "yaw_deg": round(yaw_deg, 2),
        "repair": dataclasses.asdict(rep),
        "mass": {"kg": round(mp.mass_kg, 5), "volume_cm3": round(mp.volume_m3 * 1e6, 3), "density_kg_m3": round(mp.density, 2),
                 "inertia_offdiag_ratio": round(mp.offdiag_ratio, 4)},
        "foot": foot_why,
        "parts": {"count": len(parts.meshes), "vertices": list(parts.vertex_counts), "simplified": parts.simplified,
                  "limit": MAX_PART_VERTICES, "volume_ratio": round(parts.volume_ratio, 3)},
        "solidity": round(an.solidity, 3),
        "tags": {"value": list(tags), "guessed": "tags" in guessed, "why": tag_why},
        "shape": {"value": shape, "guessed": "shape" in guessed, "why": shape_why},
    }
    if an.container is not None:
        report["container"] = dataclasses.asdict(an.container)
    if mp.offdiag_ratio > 0.1:
        report.setdefault("warnings", []).append(
            f"inertia has off-diagonal terms {mp.offdiag_ratio:.0%} of the largest diagonal one: the stored principal "
            "diagonal is an approximation")
    if foot is None and opt.role == "movable":
        report.setdefault("warnings", []).append(f"no resting foot: {foot_why}")
    return ImportResult(entry, body, parts.meshes, samples, report)


def _export_obj(mesh: trimesh.Trimesh, path: str) -> None:
    with open(path, "w") as f:
        f.write(trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_color=False, include_texture=False,
                                                header=None))


def write_entry(entry: catalog.CatalogObject, catalog_dir: str, overwrite: bool, fill, check=None) -> str:
    """Publish an entry folder atomically: `fill(tmp)` writes the files into a temporary folder,
    `catalog.save` + `catalog.load` check it, `check(tmp)` (optional) may raise to abort, then the
    folder is renamed to `<catalog_dir>/<name>` (an existing one is replaced only with `overwrite`).
    Returns the final folder. On any error the temporary folder is removed and nothing changes."""
    final = os.path.join(catalog_dir, entry.name)
    if os.path.exists(final) and not overwrite:
        raise MeshImportError("--name", f"{entry.name!r} already exists in {catalog_dir} (pass --overwrite to replace it)")
    os.makedirs(catalog_dir, exist_ok=True)
    tmp = os.path.join(catalog_dir, f".{entry.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    try:
        fill(tmp)
        try:
            catalog.save(entry, tmp)
            catalog.load(tmp)
        except catalog.CatalogError as e:
            raise MeshImportError(entry.name, f"the entry does not pass the catalog's checks: {e.field}: {e.problem}") from None
        if check is not None:
            check(tmp)
        for name in os.listdir(tmp):
            with open(os.path.join(tmp, name), "rb") as f:
                os.fsync(f.fileno())
        old = None
        if os.path.exists(final):
            old = os.path.join(catalog_dir, f".{entry.name}.old-{os.getpid()}")
            os.replace(final, old)
        os.replace(tmp, final)
        if old:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def fill_mesh_entry(result: ImportResult):
    """A `write_entry` filler that writes the visual mesh, the parts and the samples."""
    def fill(folder: str) -> None:
        _export_obj(result.visual, os.path.join(folder, result.entry.visual_mesh))
        for name, part in zip(result.entry.collision_meshes, result.parts):
            _export_obj(part, os.path.join(folder, name))
        np.save(os.path.join(folder, result.entry.samples), result.samples)
    return fill
