"""Articulated MJCF -> catalog entry: `radar-mjx objects import drawer.xml --joint J --handle S`.

The file holds one object: a single body tree in <worldbody>, fixed to the world (no free joint:
the scene places it), with exactly one hinge or slide joint (`--joint`, limited) and a site on the
moving part (`--handle`). Checks, in order, each refusing with the file / flag and the problem:
  XML parses, root <mujoco>, no <include>; no actuator / equality / tendon / contact / keyframe
  (a passive object); MuJoCo compiles it; one body tree and nothing else in <worldbody>; the
  joint and the site as above; every colliding geom MJX-collidable (no cylinder / ellipsoid /
  sdf; mesh hulls capped at MAX_PART_VERTICES with maxhullvert).
The entry folder gets `<name>.xml`: the file's <compiler> (angle units kept, asset dirs dropped),
<default>, <asset> (file paths flattened to the entry folder, where the files are copied) and
<worldbody>, the root body shifted so the tree's bounding box at the closed set point has its
bottom-face centre at the origin (the catalog's body frame); also `visual.obj` (every visible
geom as one mesh at the closed pose), samples and descriptor from it. <option>, <size>,
<visual>, <statistic>, <sensor> and <custom> are dropped (the scene sets physics and sensors).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import trimesh

from radar_mjx.envs import catalog, mjx_checks, shape_descriptor
from radar_mjx.envs.mesh_decompose import MAX_PART_VERTICES, surface_samples
from radar_mjx.envs.mesh_import import export_obj, file_sha256
from radar_mjx.envs.mesh_repair import MeshImportError

REFUSED_SECTIONS = ("actuator", "equality", "tendon", "contact", "keyframe", "extension")
DROPPED_SECTIONS = ("option", "size", "visual", "statistic", "sensor", "custom")
KEPT_SECTIONS = ("compiler", "default", "asset", "worldbody")
FILE_TAGS = ("mesh", "texture", "hfield", "skin")
DEFAULT_TOLERANCE = {"hinge": 0.1, "slide": 0.01}     # rad, m


@dataclasses.dataclass(frozen=True)
class MjcfOptions:
    name: str
    joint: str
    handle: str
    closed: float | None = None
    open: float | None = None
    tolerance: float | None = None
    tags: tuple[str, ...] = ()
    shape: str = ""
    label: str = ""
    num_samples: int = 2048
    seed: int = 0


@dataclasses.dataclass
class MjcfResult:
    """entry; xml: the rewritten MJCF text; copies: entry file name -> source path; visual mesh,
    samples [N, 6] and the report."""

    entry: catalog.CatalogObject
    xml: str
    copies: dict
    visual: trimesh.Trimesh
    samples: np.ndarray
    report: dict


def _vec(text: str | None, n: int = 3, default=0.0) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.full(n, default, float)


def _geom_mesh(m: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """Geom g as a trimesh in its own frame (None for planes and hfields)."""
    t, s = int(m.geom_type[g]), m.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * s)
    if t == G.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(2, radius=s[0])
    if t == G.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[16, 16])
    if t == G.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=24)
    if t == G.mjGEOM_ELLIPSOID:
        e = trimesh.creation.icosphere(2, radius=1.0)
        e.apply_scale(s)
        return e
    if t == G.mjGEOM_MESH:
        i = int(m.geom_dataid[g])
        va, vn, fa, fn = m.mesh_vertadr[i], m.mesh_vertnum[i], m.mesh_faceadr[i], m.mesh_facenum[i]
        return trimesh.Trimesh(m.mesh_vert[va:va + vn].copy(), m.mesh_face[fa:fa + fn].copy(), process=False)
    return None


def model_mesh(m: mujoco.MjModel, d: mujoco.MjData) -> trimesh.Trimesh:
    """Every visible geom (alpha > 0) of the model at d's pose, as one mesh in the world frame."""
    parts = []
    for g in range(m.ngeom):
        if m.geom_rgba[g, 3] <= 0:
            continue
        mesh = _geom_mesh(m, g)
        if mesh is None:
            continue
        T = np.eye(4)
        T[:3, :3] = d.geom_xmat[g].reshape(3, 3)
        T[:3, 3] = d.geom_xpos[g]
        mesh.apply_transform(T)
        parts.append(mesh)
    if not parts:
        raise ValueError("no visible geoms")
    return trimesh.util.concatenate(parts)


def _composite_inertia(m: mujoco.MjModel, d: mujoco.MjData):
    """Total mass, COM [3] and inertia [3, 3] about the COM (world axes) of every body but the world."""
    mass = m.body_mass[1:]
    total = float(mass.sum())
    com = (mass[:, None] * d.xipos[1:]).sum(0) / total
    inertia = np.zeros((3, 3))
    for b in range(1, m.nbody):
        R = d.ximat[b].reshape(3, 3)
        r = d.xipos[b] - com
        inertia += R @ np.diag(m.body_inertia[b]) @ R.T + m.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    return total, com, inertia


def _asset_dirs(root: ET.Element, xml_dir: str) -> dict[str, str]:
    comp = root.find("compiler")
    get = (lambda k: comp.get(k)) if comp is not None else (lambda k: None)
    base = os.path.join(xml_dir, get("assetdir") or "")
    return {"mesh": os.path.join(xml_dir, get("meshdir")) if get("meshdir") else base,
            "skin": os.path.join(xml_dir, get("meshdir")) if get("meshdir") else base,
            "texture": os.path.join(xml_dir, get("texturedir")) if get("texturedir") else base,
            "hfield": base}


def import_mjcf(path: str, opt: MjcfOptions) -> MjcfResult:
    """Check and rewrite an articulated MJCF; nothing is written (see `fill_entry`, `check_entry`)."""
    if not os.path.isfile(path):
        raise MeshImportError(path, "no such file")
    try:
        tree = ET.parse(path)
    except ET.ParseError as e:
        raise MeshImportError(path, f"not valid XML: {e}") from None
    root = tree.getroot()
    if root.tag != "mujoco":
        raise MeshImportError(path, f"root element is <{root.tag}>, not <mujoco>")
    if any(True for _ in root.iter("include")):
        raise MeshImportError(path, "uses <include>: inline the included file (the entry folder holds one MJCF)")
    for sec in REFUSED_SECTIONS:
        if root.find(sec) is not None and len(root.find(sec)):
            raise MeshImportError(path, f"has an <{sec}> section: an articulated catalog object is passive, one body "
                                        "tree with one joint; remove it")
    try:
        m0 = mujoco.MjModel.from_xml_path(path)
    except ValueError as e:
        raise MeshImportError(path, f"MuJoCo cannot compile it: {str(e).strip().splitlines()[0]}") from None

    world = root.find("worldbody")
    bodies = [] if world is None else [c for c in world if c.tag == "body"]
    others = [] if world is None else [c.tag for c in world if c.tag not in ("body", "light", "camera")]
    if len(bodies) != 1 or others:
        raise MeshImportError(path, f"<worldbody> must hold exactly one body (the object) and nothing else; found "
                                    f"{len(bodies)} bodies{' and ' + ', '.join(sorted(set(others))) if others else ''}")
    top = bodies[0]
    if top.find("freejoint") is not None or any(j.get("type") == "free" for j in top.findall("joint")):
        raise MeshImportError(path, f"body {top.get('name')!r} has a free joint: the scene places the object; remove it")

    joints = [m0.joint(j).name for j in range(m0.njnt)]
    if opt.joint not in joints:
        raise MeshImportError("--joint", f"no joint {opt.joint!r} in {path} (joints: {', '.join(joints) or 'none'})")
    if len(joints) != 1:
        raise MeshImportError(path, f"has {len(joints)} joints ({', '.join(joints)}); an articulated object has exactly "
                                    f"one hinge or slide joint (--joint {opt.joint})")
    j = m0.joint(opt.joint)
    jtype = int(m0.jnt_type[j.id])
    kind = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}.get(jtype)
    if kind is None:
        raise MeshImportError("--joint", f"{opt.joint!r} is a {mujoco.mjtJoint(jtype).name[6:].lower()} joint; it must "
                                         "be a hinge or a slide")
    if not m0.jnt_limited[j.id]:
        raise MeshImportError("--joint", f"{opt.joint!r} has no range: give it range=\"lo hi\" (the closed and open ends)")
    lo, hi = (float(v) for v in m0.jnt_range[j.id])
    sites = [m0.site(s).name for s in range(m0.nsite)]
    if opt.handle not in sites:
        raise MeshImportError("--handle", f"no site {opt.handle!r} in {path} (sites: {', '.join(sites) or 'none'})")
    moving = int(m0.jnt_bodyid[j.id])
    b = int(m0.site_bodyid[m0.site(opt.handle).id])
    while b not in (0, moving):
        b = int(m0.body_parentid[b])
    if b != moving:
        raise MeshImportError("--handle", f"site {opt.handle!r} is not on the part that {opt.joint!r} moves")

    closed = opt.closed if opt.closed is not None else (lo if abs(lo) <= abs(hi) else hi)
    open_ = opt.open if opt.open is not None else (hi if closed == lo else lo)
    tol = opt.tolerance if opt.tolerance is not None else DEFAULT_TOLERANCE[kind]
    for flag, v in (("--closed", closed), ("--open", open_)):
        if not lo - 1e-9 <= v <= hi + 1e-9:
            raise MeshImportError(flag, f"{v:g} is outside {opt.joint!r}'s range [{lo:g}, {hi:g}] "
                                        f"({'rad' if kind == 'hinge' else 'm'})")
    if not 0 < tol < abs(open_ - closed) / 2:
        raise MeshImportError("--tolerance", f"{tol:g} must be > 0 and under half the closed-open distance "
                                             f"{abs(open_ - closed):g}")

    # MJX compatibility of what collides (names the geom); hulls capped by maxhullvert.
    report: dict = {"dropped": [], "maxhullvert_set": []}
    all_bodies = set(range(1, m0.nbody))
    for g in mjx_checks.collision_geoms(m0, all_bodies):
        bad = mjx_checks.MJX_BAD_TYPES.get(int(m0.geom_type[g]))
        if bad:
            raise MeshImportError(path, f"geom {m0.geom(g).name or '#' + str(g)!r} is a {bad}: MJX-JAX cannot collide "
                                        "it with boxes, meshes or the table; make it a box, capsule, sphere or convex "
                                        "mesh, or turn its collision off (contype=\"0\" conaffinity=\"0\")")
    big_meshes = set()
    for g in mjx_checks.collision_geoms(m0, all_bodies):
        if int(m0.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH):
            i = int(m0.geom_dataid[g])
            va, vn = m0.mesh_vertadr[i], m0.mesh_vertnum[i]
            try:
                nh = len(trimesh.convex.convex_hull(m0.mesh_vert[va:va + vn]).vertices)
            except Exception:
                nh = int(vn)
            if nh > MAX_PART_VERTICES:
                big_meshes.add(m0.mesh(i).name)

    # Rewrite: keep compiler/default/asset/worldbody, flatten asset files into the entry folder.
    xml_dir = os.path.dirname(os.path.abspath(path))
    dirs = _asset_dirs(root, xml_dir)
    out = ET.Element("mujoco", {"model": opt.name})
    copies: dict[str, str] = {}
    for child in root:
        if child.tag in KEPT_SECTIONS:
            out.append(child)
        elif child.tag in DROPPED_SECTIONS:
            report["dropped"].append(child.tag)
    comp = out.find("compiler")
    if comp is not None:
        for k in ("meshdir", "texturedir", "assetdir"):
            comp.attrib.pop(k, None)
    asset = out.find("asset")
    for el in (asset.iter() if asset is not None else ()):
        if el.tag in FILE_TAGS and el.get("file"):
            src = os.path.normpath(os.path.join(dirs[el.tag], el.get("file")))
            if not os.path.isfile(src):
                raise MeshImportError(path, f"<{el.tag} file={el.get('file')!r}> not found at {src}")
            dst = os.path.basename(src)
            if dst in copies and copies[dst] != src or dst in (catalog.ENTRY_FILE, "visual.obj", f"{opt.name}.xml"):
                dst = f"asset{len(copies)}_{dst}"
            copies[dst] = src
            el.set("file", dst)
        if el.tag == "mesh" and el.get("name") in big_meshes and not el.get("maxhullvert"):
            el.set("maxhullvert", str(MAX_PART_VERTICES))
            report["maxhullvert_set"].append(el.get("name"))
    missing = big_meshes - set(report["maxhullvert_set"])
    if missing:
        raise MeshImportError(path, f"collision mesh {sorted(missing)[0]!r} has a hull of more than {MAX_PART_VERTICES} "
                                    f"vertices (MJX's convex limit) and no name to cap it by; name its <mesh> asset")

    # Pose at the closed set point, bounding box, re-centre the root body.
    d0 = mujoco.MjData(m0)
    d0.qpos[m0.jnt_qposadr[j.id]] = closed
    mujoco.mj_forward(m0, d0)
    vis = model_mesh(m0, d0)
    blo, bhi = vis.bounds
    shift = -np.array([(blo[0] + bhi[0]) / 2, (blo[1] + bhi[1]) / 2, blo[2]])
    top_out = out.find("worldbody").find("body")
    if np.abs(shift).max() > 1e-6:
        top_out.set("pos", " ".join(f"{v:.9g}" for v in _vec(top_out.get("pos")) + shift))
    vis.apply_translation(shift)
    size = tuple(float(v) for v in (vis.extents[0], vis.extents[1], vis.bounds[1, 2]))
    if max(size[:2]) > 0.6 or size[2] > 0.6 or min(size) < 0.01:
        raise MeshImportError(path, f"size {' x '.join(f'{v * 100:.3g}' for v in size)} cm is outside 1-60 cm: check the "
                                    "file's units (MJCF lengths are metres)")
    mass, com, inertia = _composite_inertia(m0, d0)
    com = com + shift
    diag = np.diag(inertia)
    samples = surface_samples(vis, opt.num_samples, opt.seed)
    desc = shape_descriptor.descriptor(samples[:, :3], samples[:, 3:])

    axis = d0.xaxis[j.id]                                  # joint axis, world frame
    if opt.shape:
        shape, why = opt.shape, "given"
    elif kind == "slide":
        shape, why = "drawer", "slide joint"
    elif abs(axis[2]) > 0.7:
        shape, why = "door", "hinge about a vertical axis"
    else:
        shape, why = "hinged_lid", "hinge about a horizontal axis"
    for t in opt.tags:
        if t in ("graspable", "pushable", "container"):
            raise MeshImportError("--tags", f"{t!r} does not apply to an articulated object (a placed fixture whose part "
                                            f"moves on {opt.joint!r}); use lid or surface, or none")
    entry = catalog.CatalogObject(
        name=opt.name, label=opt.label or opt.name.replace("_", " "), shape=shape, role="articulated", tags=opt.tags,
        size_m=tuple(round(v, 6) for v in size), mass_kg=round(mass, 6), com_m=tuple(round(float(v), 6) for v in com),
        inertia_kgm2=tuple(float(f"{v:.6g}") for v in diag), friction=float(m0.geom_friction[:, 0].max(initial=1.0)),
        descriptor=tuple(float(f"{v:.6g}") for v in desc),
        articulation=catalog.Articulation(mjcf=f"{opt.name}.xml", joint=opt.joint, kind=kind,
                                          range=(lo, hi), closed=float(closed), open=float(open_), tolerance=float(tol),
                                          handle_site=opt.handle),
        source={"file": os.path.basename(path), "sha256": file_sha256(path), "unit": "m", "scale": 1.0,
                "shift_m": [round(float(v), 6) for v in shift], "guessed": [] if opt.shape else ["shape"],
                "importer_version": 1})
    ET.indent(out)
    report.update({"size_cm": [round(v * 100, 2) for v in size], "shift_m": [round(float(v), 5) for v in shift],
                   "mass_kg": round(mass, 4), "joint": {"kind": kind, "range": [lo, hi], "closed": closed, "open": open_,
                                                         "tolerance": tol},
                   "copied_files": sorted(copies), "shape": {"value": shape, "guessed": not opt.shape, "why": why}})
    return MjcfResult(entry, ET.tostring(out, encoding="unicode"), copies, vis, samples, report)


def fill_entry(result: MjcfResult):
    """A `mesh_import.write_entry` filler: the MJCF, its copied files, visual.obj, samples."""
    def fill(folder: str) -> None:
        with open(os.path.join(folder, result.entry.articulation.mjcf), "w") as f:
            f.write(result.xml)
        for dst, src in result.copies.items():
            shutil.copyfile(src, os.path.join(folder, dst))
        export_obj(result.visual, os.path.join(folder, result.entry.visual_mesh))
        np.save(os.path.join(folder, result.entry.samples), result.samples)
    return fill


def scene_mjcf(entry_xml: str) -> str:
    """The entry's MJCF with the factory's physics options and the table added (preview / checks)."""
    root = ET.fromstring(entry_xml)
    base, _, world = mjx_checks._root("check")
    for tag in ("custom", "option"):
        root.insert(1 if root.find("compiler") is not None else 0, base.find(tag))
    if root.find("asset") is None:
        root.insert(2, ET.Element("asset"))
    wb = root.find("worldbody")
    for el in reversed(list(world)):
        wb.insert(0, el)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def check_entry(result: MjcfResult, folder: str) -> dict:
    """Compile the written entry MJCF from its folder (stand-alone), put it on MJX with probes, and
    step it 1 s on MuJoCo C from the closed set point: the joint must come to rest."""
    a = result.entry.articulation
    with open(os.path.join(folder, a.mjcf)) as f:
        xml = scene_mjcf(f.read())
    with open(os.path.join(folder, "preview.xml"), "w") as f:
        f.write(xml)
    m = mjx_checks.compile_in(folder, xml)
    moving = m.body(int(m.jnt_bodyid[m.joint(a.joint).id])).name
    top = m.body(1).name if m.body(1).name != "" else moving
    warnings = mjx_checks.mjx_compatibility(xml, folder, tuple(sorted({top, moving})))
    m.qpos0[m.jnt_qposadr[m.joint(a.joint).id]] = a.closed
    rest = mjx_checks.rest_check(m, moving, a.joint)
    d = rest.as_dict()
    if not rest.finite or rest.joint_speed > mjx_checks.REST_MAX_JOINT_SPEED:
        raise mjx_checks.CheckError(rest.problem())
    return {"mjx_put_model": "ok", "mjx_warnings": warnings, "rest": d}
