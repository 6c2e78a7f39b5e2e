"""Mass properties, heightmap analysis, the resting foot and the tag / shape guesses of a repaired
mesh in the body frame (envs/catalog.py: origin at the bottom-face centre, z up, metres, kg).

  mass_props     mass, centre of mass, inertia (diagonal in the body frame) from density or --mass-kg
  analyse        top-down / bottom-up heightmaps: cavity (container), flat top (surface), bottom patch
  plan_foot      the resting foot (the cup lesson: a convex mesh resting on a plane chattered on MJX,
                 a box does not): a box 2 mm thick, bottom at z = 0, centred at (0, 0) in xy, inside
                 the bottom contact patch. foot_half_m = its half-sizes; its centre is (0, 0, foot_half_m[2]).
                 (`mesh_import.import_mesh` lifts the mesh FOOT_GAP_M so only the foot touches the table.)
  guess_tags     affordance tags from geometry, with the reason for each
  guess_shape    a shape class name from geometry, and why
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import trimesh
from scipy import ndimage, spatial

from radar_mjx.envs import catalog, shape_descriptor
from radar_mjx.envs.mesh_repair import format_cm

GRASP_GUESS_MAX_M = 0.07          # guessed graspable only with 1 cm of opening to spare
DEFAULT_DENSITY = 700.0   # kg/m^3, between wood and plastic; used when neither density nor mass is given
FOOT_HALF_Z_M = 0.001
FOOT_MIN_HALF_M = 0.004
CONTACT_BAND_M = 0.0015           # bottom patch: surface within this height of the lowest point
CAVITY_LEVELS = 8                 # horizontal slices through a cavity that measure its inner wall
TRAY_DEPTH_RATIO = 0.3            # a container whose cavity is at most this deep per narrow width is a tray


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


# ----------------------------------------------------------------------------------------- mass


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


def _axis_clearance(a: np.ndarray, b: np.ndarray) -> tuple[float, float, int]:
    """Of the slice segments a -> b [S, 2] (m, body frame): the distance from the origin to the nearest
    segment along x (either way), along y, and how many segments the +x ray crosses (odd: the origin
    is inside material)."""
    out, crossings = [], 0
    for ax in (0, 1):
        u, v = a[:, ax], a[:, 1 - ax]                      # along the ray, across it
        du, dv = b[:, ax] - u, b[:, 1 - ax] - v
        cross = (v > 0) != (b[:, 1 - ax] > 0)
        hit = u[cross] - v[cross] * du[cross] / dv[cross]   # where the segment meets the ray's line
        if ax == 0:
            crossings = int((hit > 0).sum())
        out.append(float(np.abs(hit).min()) if len(hit) else math.inf)
    return out[0], out[1], crossings


def _chebyshev_reach(a: np.ndarray, b: np.ndarray, aspect: float) -> float:
    """Largest s such that the rectangle |x| < s, |y| < aspect * s meets none of the segments a -> b
    [S, 2]: min over segments of min_t max(|x(t)|, |y(t)| / aspect), exact (the function is the max of
    four linear ones, so its minimum lies at an end or where two of them cross)."""
    a = a / np.array([1.0, aspect])
    d = b / np.array([1.0, aspect]) - a
    ts = [np.zeros(len(a)), np.ones(len(a))]
    for num, den in ((a[:, 0], d[:, 0]), (a[:, 1], d[:, 1]), (a[:, 0] - a[:, 1], d[:, 0] - d[:, 1]),
                     (a[:, 0] + a[:, 1], d[:, 0] + d[:, 1])):
        ok = np.abs(den) > 1e-15
        ts.append(np.clip(np.where(ok, -num / np.where(ok, den, 1.0), 0.0), 0.0, 1.0))
    t = np.stack(ts, 1)                                      # [S, 6] candidate parameters
    p = a[:, None, :] + t[..., None] * d[:, None, :]
    return float(np.abs(p).max(-1).min()) if len(a) else math.inf


def inner_half(mesh: trimesh.Trimesh, floor_z: float, rim_z: float) -> tuple[float, float]:
    """Half-sizes (m) of the cavity's clear inner region: the largest rectangle centred on the body
    origin that no horizontal slice of the mesh crosses, at CAVITY_LEVELS heights from
    catalog.IN_ABOVE_FLOOR_M above the floor (an object resting that high on a curved floor still
    counts as in; at most half the depth) to 5 % under the rim; of the aspects tried (0.2-5, and the
    clearance along y over that along x) the one of largest area. Exact to the mesh's triangles
    (slices are line segments); (0, 0) when the origin is inside the material at some height."""
    depth = rim_z - floor_z
    low = min(catalog.IN_ABOVE_FLOOR_M, 0.5 * depth)
    levels = []
    for z in np.linspace(floor_z + low, rim_z - 0.05 * depth, CAVITY_LEVELS):
        seg = trimesh.intersections.mesh_plane(mesh, (0.0, 0.0, 1.0), (0.0, 0.0, float(z)))
        if not len(seg):
            return 0.0, 0.0
        a, b = seg[:, 0, :2], seg[:, 1, :2]
        wx, wy, crossings = _axis_clearance(a, b)
        if crossings % 2:
            return 0.0, 0.0
        levels.append((a, b, wx, wy))
    wx, wy = min(lv[2] for lv in levels), min(lv[3] for lv in levels)
    best = (0.0, 0.0)
    for aspect in np.append(np.geomspace(0.2, 5.0, 41), wy / max(wx, 1e-9)):
        s = min(_chebyshev_reach(a, b, aspect) for a, b, _, _ in levels)
        if s * s * aspect > best[0] * best[1]:
            best = (s, aspect * s)
    return round(float(best[0]), 5), round(float(best[1]), 5)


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
            hx, hy = inner_half(mesh, floor_z, rim_z)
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
    return (round(float(hx), 5), round(float(hy), 5), FOOT_HALF_Z_M), f"box {format_cm((2 * hx, 2 * hy, 2 * FOOT_HALF_Z_M))} under the bottom"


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
        depth = analysis.container.rim_z_m - analysis.container.floor_z_m
        if depth <= TRAY_DEPTH_RATIO * narrow:
            return "tray", (f"container {depth * 100:.3g} cm deep, at most {TRAY_DEPTH_RATIO:g} x its "
                            f"{narrow * 100:.3g} cm narrow width")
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
