"""Imported catalog entries in a scene: their MJCF bodies, assets and point-cloud surfaces.

An `ObjectSpec` of kind `catalog` carries its `CatalogObject` (envs/catalog.py) and entry folder;
this module turns it into MJCF by role:

* movable:     a free body; every convex collision part is a mesh geom (collision bits of a movable
               object), plus the entry's thin box foot (resting contact that does not chatter on MJX);
               the visual mesh is a non-colliding geom; mass, centre of mass and inertia from the entry.
* fixture:     a mocap body (pose per world, like the built-in container); collision parts as fixture
               geoms. A `container` table says where "in" holds.
* articulated: the entry's MJCF body tree, every name prefixed with `<object name>_`, its base welded
               to a mocap anchor as the built-in box is (MJX places children of a mocap body from the
               model, not the mocap pose). The articulation's joint and handle site get the scene's
               standard sensors `<name>_hinge_q`, `<name>_hinge_qd`, `<name>_knob_pos`. Its <default>
               classes are written out into the elements they apply to and its angles converted to
               the scene's radians first (`resolve_defaults`, `to_radians`): the scene has neither
               the entry's classes nor its compiler settings.

Meshes are written inline (vertex/face attributes), so the scene MJCF that episodes carry is
self-contained and replays without the catalog folder. Frames and units: the entry's body frame
(origin on the bottom-face centre, z up, metres), as envs/catalog.py defines it.
"""

from __future__ import annotations

import copy
import functools
import os
import xml.etree.ElementTree as ET

import numpy as np
import trimesh

from radar_mjx.envs import objects as objs

MAX_HULL_VERTICES = 64     # refuse collision parts above this: MJX's convex collider wants small hulls
NAMED_REFS = ("mesh", "joint", "site", "body", "body1", "body2", "tendon")


@functools.lru_cache(maxsize=64)
def _mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [V, 3] (m) and faces [F, 3] of a mesh file, as stored (no processing)."""
    m = trimesh.load(path, force="mesh", process=False)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def _mesh_el(name: str, path: str) -> ET.Element:
    v, f = _mesh(path)
    return ET.Element("mesh", {"name": name, "vertex": objs._fmt(v), "face": " ".join(map(str, f.ravel()))})


def _part_names(o: objs.ObjectSpec) -> list[str]:
    return [f"{o.type_name}_c{i}" for i in range(len(o.entry.collision_meshes))]


def assets_xml(objects: tuple[objs.ObjectSpec, ...]) -> list[ET.Element]:
    """Mesh assets of the imported objects (once per entry; articulated: once per object)."""
    out, seen = [], set()
    for o in objects:
        if not o.imported:
            continue
        if o.articulated:
            out += _articulated(o)[1]
            continue
        if o.type_name in seen:
            continue
        seen.add(o.type_name)
        for name, file in zip(_part_names(o), o.entry.collision_meshes):
            path = os.path.join(o.entry_dir, file)
            nv = len(_mesh(path)[0])
            if nv > MAX_HULL_VERTICES:
                raise ValueError(f"{path}: collision part has {nv} vertices; MJX needs small convex parts "
                                 f"(<= {MAX_HULL_VERTICES}); re-import the object")
            out.append(_mesh_el(name, path))
        out.append(_mesh_el(f"{o.type_name}_visual", os.path.join(o.entry_dir, o.entry.visual_mesh)))
    return out


def _friction(o: objs.ObjectSpec) -> str:
    return f"{o.entry.friction:.6g} 0.005 0.0001"


def body_xml(o: objs.ObjectSpec) -> ET.Element:
    """MJCF body of an imported object (see the module docstring)."""
    if o.articulated:
        return _articulated(o)[0]
    e = o.entry
    rgba = objs.COLORS[o.color]
    if o.movable:
        body = ET.Element("body", {"name": o.name, "pos": "0 0 0"})
        ET.SubElement(body, "freejoint", {"name": f"{o.name}_joint"})
        ET.SubElement(body, "inertial", {"pos": objs._fmt(e.com_m), "mass": f"{e.mass_kg:.6g}",
                                         "diaginertia": objs._fmt(e.inertia_kgm2)})
        col = objs.COL_OBJECT
    else:
        body = ET.Element("body", {"name": o.name, "mocap": "true", "pos": "0 0 0"})
        col = objs.COL_FIXTURE
    for i, part in enumerate(_part_names(o)):
        objs._geom(body, f"{o.name}_part{i}", "mesh", [0, 0, 0], rgba=rgba, col=col, mesh=part,
                   friction=_friction(o), group="3")
    if e.foot_half_m is not None and o.movable:
        objs._geom(body, f"{o.name}_foot", "box", e.foot_half_m, (0, 0, e.foot_half_m[2] / 2), rgba, col,
                   friction=_friction(o), group="3")
    objs._geom(body, f"{o.name}_visual", "mesh", [0, 0, 0], rgba=rgba, col=objs.COL_NONE, mesh=f"{o.type_name}_visual",
               group="2")
    if o.movable:
        ET.SubElement(body, "site", {"name": f"{o.name}_site", "pos": objs._fmt((0, 0, o.height / 2)),
                                     "size": "0.005", "group": "4"})
    else:
        ET.SubElement(body, "site", {"name": f"{o.name}_site", "pos": "0 0 0", "size": "0.005", "group": "4"})
    return body


def _articulated(o: objs.ObjectSpec) -> tuple[ET.Element, list[ET.Element], tuple[str, ...]]:
    """(base body, mesh assets, moving body names) of an articulated entry's MJCF, names prefixed
    (fresh element copies: a scene tree may be edited)."""
    body, assets, moving = _articulated_cached(o)
    return copy.deepcopy(body), [copy.deepcopy(a) for a in assets], moving


@functools.lru_cache(maxsize=32)
def _articulated_cached(o: objs.ObjectSpec) -> tuple[ET.Element, list[ET.Element], tuple[str, ...]]:
    art = o.entry.articulation
    path = os.path.join(o.entry_dir, art.mjcf)
    root = ET.parse(path).getroot()
    if root.tag == "mujoco":
        resolve_defaults(root)
        to_radians(root, path)
        wb = root.find("worldbody")
        base = wb.find("body") if wb is not None else None
    else:
        base = root if root.tag == "body" else None
    if base is None:
        raise ValueError(f"{path}: no <body> under <worldbody> (the articulated object's base)")
    if base.find("joint") is not None or base.find("freejoint") is not None:
        raise ValueError(f"{path}: the base body {base.get('name')!r} must not have a joint (it is welded in place)")
    pre = lambda n: f"{o.name}_{n}"  # noqa: E731
    assets = []
    asset_el = root.find("asset") if root.tag == "mujoco" else None
    for m in (asset_el.findall("mesh") if asset_el is not None else []):
        if not m.get("file"):
            raise ValueError(f"{path}: mesh {m.get('name')!r} needs a file= (inline meshes are not supported)")
        name = m.get("name") or os.path.splitext(os.path.basename(m.get("file")))[0]
        assets.append(_mesh_el(pre(name), os.path.join(o.entry_dir, m.get("file"))))
    body = ET.Element("body", {"name": o.name, "pos": "0 0 0", "gravcomp": "1"})
    ET.SubElement(body, "freejoint", {"name": f"{o.name}_joint"})
    for child in list(base):
        body.append(_prefixed(child, pre))
    moving = tuple(b.get("name") for b in body.iter("body") if b is not body)
    for e in body.iter():
        for k in ("class", "childclass", "material"):
            e.attrib.pop(k, None)
    for g in body.iter("geom"):
        solid = not (g.get("contype") == "0" and g.get("conaffinity") == "0")
        col = objs.COL_FIXTURE if solid else objs.COL_NONE
        g.set("contype", str(col[0]))
        g.set("conaffinity", str(col[1]))
        g.set("condim", "3")
    names = {e.get("name") for e in body.iter()}
    for what, n in (("joint", art.joint), ("site", art.handle_site)):
        if pre(n) not in names:
            raise ValueError(f"{path}: articulation.{'joint' if what == 'joint' else 'handle_site'} {n!r} is not a "
                             f"{what} of the MJCF")
    ET.SubElement(body, "site", {"name": f"{o.name}_site", "pos": "0 0 0", "size": "0.005", "group": "4"})
    return body, assets, moving


def resolve_defaults(root: ET.Element) -> None:
    """Write the <default> classes of an MJCF tree (root <mujoco>) into the elements they apply to,
    in place, as the compiler would: an element takes its `class`, else the nearest enclosing
    body's `childclass`, else the top-level class; a class inherits its parent's attributes; an
    attribute set on the element wins. The <default> sections are removed afterwards."""
    classes: dict[str, dict[str, dict[str, str]]] = {}

    def walk(el: ET.Element, name: str, inherited: dict) -> None:
        mine = {tag: dict(attrs) for tag, attrs in inherited.items()}
        for c in el:
            if c.tag != "default":
                mine.setdefault(c.tag, {}).update(c.attrib)
        classes[name] = mine
        for c in el.findall("default"):
            walk(c, c.get("class", ""), mine)

    tops = root.findall("default")
    for top in tops:
        walk(top, top.get("class", "main"), {})
        root.remove(top)
    if not classes:
        return

    def apply(el: ET.Element, active: str) -> None:
        cls = el.get("class") or active
        if cls not in classes:
            raise ValueError(f"MJCF class {cls!r} (on <{el.tag} name={el.get('name')!r}>) is not defined")
        for k, v in classes[cls].get(el.tag, {}).items():
            el.attrib.setdefault(k, v)
        inner = el.get("childclass") or active
        for c in el:
            apply(c, inner)

    for section in ("asset", "worldbody"):
        for el in root.findall(section):
            for c in el:
                apply(c, "main")


_ANGLE_ATTRS = ("euler",)   # every value an angle; joint range/ref/springref only for hinges, axisangle's 4th


def to_radians(root: ET.Element, path: str = "<mjcf>") -> None:
    """Convert the angles of an MJCF tree written in degrees (its <compiler angle>, MuJoCo's default
    "degree") to radians in place: euler, axisangle's angle, hinge and ball joints' range, ref and
    springref. Raises for settings the scene cannot honour (a non-default eulerseq)."""
    comp = root.find("compiler")
    angle = comp.get("angle", "degree") if comp is not None else "degree"
    if comp is not None and comp.get("eulerseq", "xyz") != "xyz":
        raise ValueError(f"{path}: <compiler eulerseq={comp.get('eulerseq')!r}> is not supported (use xyz)")
    if angle == "radian":
        return
    if angle != "degree":
        raise ValueError(f"{path}: <compiler angle={angle!r}> must be 'degree' or 'radian'")
    rad = lambda text: " ".join(repr(float(v) * np.pi / 180.0) for v in text.split())  # noqa: E731
    for el in root.iter():
        for k in _ANGLE_ATTRS:
            if el.get(k):
                el.set(k, rad(el.get(k)))
        if el.get("axisangle"):
            v = el.get("axisangle").split()
            el.set("axisangle", " ".join(v[:3] + [rad(v[3])]))
        if el.tag == "joint" and el.get("type", "hinge") in ("hinge", "ball"):
            for k in ("range", "ref", "springref"):
                if el.get(k):
                    el.set(k, rad(el.get(k)))
    if comp is not None:
        comp.set("angle", "radian")


def _prefixed(el: ET.Element, pre) -> ET.Element:
    out = ET.Element(el.tag, dict(el.attrib))
    for k in ("name",) + NAMED_REFS:
        if out.get(k):
            out.set(k, pre(out.get(k)))
    for c in el:
        out.append(_prefixed(c, pre))
    return out


def moving_bodies(o: objs.ObjectSpec) -> tuple[str, ...]:
    """Names of an articulated object's moving bodies (MJCF, prefixed); () for other objects."""
    if o.kind == "box":
        return (f"{o.name}_lid",)
    if o.imported and o.articulated:
        return _articulated(o)[2]
    return ()


def joint_name(o: objs.ObjectSpec) -> str:
    """The MJCF joint whose value is the object's open/closed state (the box hinge, or the entry's)."""
    return f"{o.name}_hinge" if o.kind == "box" else f"{o.name}_{o.entry.articulation.joint}"


def handle_site(o: objs.ObjectSpec) -> str:
    """The MJCF site the gripper grasps to open or close the object."""
    return f"{o.name}_knob_site" if o.kind == "box" else f"{o.name}_{o.entry.articulation.handle_site}"


def cloud_surfaces(objects: tuple[objs.ObjectSpec, ...], n: int, seed: int = 0) -> dict[int, tuple]:
    """Surface samples of the rigid imported objects for observation.CloudSpec: {object id (1-based):
    (points [n, 3], normals [n, 3])} in the body frame, drawn from the entry's samples.npy (articulated
    objects are left out: their geoms are sampled, so the moving part's samples follow it)."""
    out = {}
    for k, o in enumerate(objects):
        if not o.imported or o.articulated:
            continue
        s = np.load(os.path.join(o.entry_dir, o.entry.samples)).astype(np.float64)
        if s.ndim != 2 or s.shape[1] != 6 or not len(s):
            raise ValueError(f"{os.path.join(o.entry_dir, o.entry.samples)}: samples must be [N, 6], got {s.shape}")
        rng = np.random.default_rng(seed + k)
        idx = rng.choice(len(s), n, replace=len(s) < n)
        out[k + 1] = (s[idx, :3], s[idx, 3:])
    return out


def contact_points(o: objs.ObjectSpec) -> int:
    """Contact slots an imported object needs at rest (4 per collision part, plus its foot)."""
    if o.articulated:
        return 8
    return 4 * len(o.entry.collision_meshes) + (4 if o.entry.foot_half_m is not None and o.movable else 0)
