"""Object catalog: the movable objects and fixtures that task scenes are built from.

Every object is described by an `ObjectSpec` (static, hashable) and turned into MJCF by
`body_xml` (built-in kinds) or envs/imported.py (kind `catalog`: an imported catalog entry, whose
geometry, affordance tags and shape class come from its envs.catalog.CatalogObject). Everything
keyed on the object type (footprint, height, grasp height/axis/width, container region, flat top,
tags, labels) is an ObjectSpec property, so scenes, predicates, spawn and experts treat both alike. Sizes are this project's design (see `CATALOG_SIZES` and envs/README.md); they
are chosen for the Panda's 8 cm gripper and for MJX's collision table:

* only boxes, spheres and one small convex mesh (the cup, 24 vertices) collide; no cylinders;
* collision bits: 1 = static fixtures and the table, 2 = movable objects, 4 = robot.
  Movable objects collide with everything (conaffinity 7), fixtures with objects and the
  robot (contype 1, conaffinity 6), the robot with fixtures and objects (contype 4,
  conaffinity 3) and never with itself; fixtures never collide with each other or the table.
* fixtures (container, tray, target pad) are mocap bodies, so their pose is part of the
  per-world state and can be randomised without a batched model. The box is the exception: its
  lid is a hinged child of the box body, and MJX places the children of a mocap body from the
  model's body_pos rather than the mocap pose (mjx/_src/smooth.py overwrites mocap poses after
  the kinematic tree pass), which put every MJX lid at the world origin. So the box body has a
  free joint, gravity compensation and a stiff weld to an invisible mocap anchor
  (`<name>_anchor`, see `anchor_xml` / `weld_xml`): the anchor carries the per-world pose and
  the lid's kinematics are an ordinary tree on both engines.

Frames: every object's body origin is on its bottom face centre (z = 0 on the table), except
the box lid whose frame is on its hinge axis.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np

from radar_mjx.envs.catalog import CatalogObject

# Collision classes (contype, conaffinity).
COL_FIXTURE = (1, 6)
COL_OBJECT = (2, 7)
COL_NONE = (0, 0)

COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.15, 0.12, 1.0),
    "green": (0.15, 0.7, 0.25, 1.0),
    "blue": (0.15, 0.3, 0.85, 1.0),
    "yellow": (0.95, 0.85, 0.15, 1.0),
    "purple": (0.55, 0.25, 0.75, 1.0),
    "orange": (0.95, 0.55, 0.1, 1.0),
    "grey": (0.35, 0.35, 0.38, 1.0),
    "white": (0.9, 0.9, 0.88, 1.0),
    "brown": (0.55, 0.38, 0.22, 1.0),
}

# Sizes in metres (half-sizes where MuJoCo uses them). Documented in envs/README.md.
CUBE_HALF = 0.025                       # 5 cm cube
CUBE_MASS = 0.1
CUP_R_BOTTOM, CUP_R_TOP, CUP_HEIGHT, CUP_SIDES = 0.024, 0.032, 0.085, 12
CUP_MASS = 0.08
CUP_FOOT_HALF = 0.016                   # box foot half-width (m), inside the 2.4 cm bottom ring
LAPTOP_HALF = (0.075, 0.0325, 0.015)    # closed toy laptop: 15 x 6.5 x 3 cm
LAPTOP_MASS = 0.25
CONTAINER_INNER_HALF, CONTAINER_WALL_H, CONTAINER_T = 0.11, 0.06, 0.01
TRAY_INNER_HALF, TRAY_RIM_H, TRAY_T = (0.17, 0.12), 0.025, 0.008
TRAY_SLOT_X = {"laptop": -0.075, "other": 0.095}   # where the expert puts a laptop / anything else, along the tray's x
PAD_HALF = 0.05                         # 10 x 10 cm push target
BOX_OUTER_HALF, BOX_H, BOX_T = (0.10, 0.08), 0.08, 0.01
BOX_MASS = 4.0                          # kg, the welded box body (floor geom)
LID_HALF = (0.10, 0.085, 0.005)         # lid 20 x 17 x 1 cm, hinge on the box's -y top edge
LID_RANGE = (0.0, 2.0)                  # closed .. 115 deg (rests on the limit when open)
KNOB_RADIUS, KNOB_STALK, KNOB_AT = 0.012, 0.06, 0.15   # sphere knob 6 cm above the lid, 15 cm from hinge

CATALOG_SIZES = {
    "cube": {"edge_m": 2 * CUBE_HALF, "mass_kg": CUBE_MASS},
    "cup": {"bottom_radius_m": CUP_R_BOTTOM, "top_radius_m": CUP_R_TOP, "height_m": CUP_HEIGHT,
            "vertices": 2 * CUP_SIDES, "mass_kg": CUP_MASS},
    "laptop": {"size_m": [2 * h for h in LAPTOP_HALF], "mass_kg": LAPTOP_MASS},
    "container": {"inner_m": [2 * CONTAINER_INNER_HALF] * 2, "wall_height_m": CONTAINER_WALL_H},
    "tray": {"inner_m": [2 * h for h in TRAY_INNER_HALF], "rim_height_m": TRAY_RIM_H},
    "target_pad": {"size_m": [2 * PAD_HALF] * 2},
    "box": {"outer_m": [2 * BOX_OUTER_HALF[0], 2 * BOX_OUTER_HALF[1], BOX_H],
            "lid_m": [2 * h for h in LID_HALF], "lid_range_rad": list(LID_RANGE),
            "knob_radius_m": KNOB_RADIUS, "knob_height_m": KNOB_STALK},
}

KINDS = ("cube", "cup", "laptop", "container", "tray", "target_pad", "box")
MOVABLE_KINDS = ("cube", "cup", "laptop")
SHAPES = {  # grounding vocabulary: the shape attribute a VLM would name
    "cube": "cuboid", "cup": "cylinder", "laptop": "slab", "container": "container",
    "tray": "tray", "target_pad": "flat square", "box": "box",
}


CATALOG_KIND = "catalog"    # ObjectSpec.kind of an imported catalog entry (see `ObjectSpec.entry`)
# Affordance tags of the built-in kinds (the imported entries carry their own, envs/catalog.py).
# "target" is a flat push target; the others are envs.catalog.AFFORDANCES.
BUILTIN_TAGS = {
    "cube": ("graspable", "pushable", "surface"), "cup": ("graspable",), "laptop": ("graspable", "surface"),
    "container": ("container",), "tray": ("container",), "target_pad": ("target",), "box": ("lid",),
}
GRASP_HEIGHT = {"cube": 0.022, "laptop": 0.018, "cup": 0.05}   # TCP above the origin when grasped (m)
IMPORTED_GRASP_Z = (0.015, 0.06)   # imported objects: grasp at half height, clipped to this range (m)
ROUND_XY = 0.1                      # imported objects: |sx - sy| / max below this = round or square (no long axis)


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One object instance in a scene.

    name: unique MJCF body name, also the object's id string (e.g. "red_cube").
    kind: one of KINDS, or CATALOG_KIND for an imported catalog entry.  color: key of COLORS.
    distractor: not part of the task.  entry / entry_dir: the catalog entry (envs.catalog.CatalogObject)
    and its folder, for kind CATALOG_KIND only (the meshes, samples and MJCF are read from the folder).
    """

    name: str
    kind: str
    color: str = "red"
    distractor: bool = False
    entry: CatalogObject | None = None
    entry_dir: str = ""

    def __post_init__(self):
        if self.kind == CATALOG_KIND:
            if self.entry is None or not self.entry_dir:
                raise ValueError(f"object {self.name!r}: kind {CATALOG_KIND!r} needs a catalog entry and its folder")
        elif self.kind not in KINDS:
            raise ValueError(f"unknown object kind {self.kind!r}; known: {', '.join(KINDS)}")
        elif self.entry is not None:
            raise ValueError(f"object {self.name!r}: a built-in {self.kind} takes no catalog entry")
        if self.color not in COLORS:
            raise ValueError(f"unknown colour {self.color!r}; known: {', '.join(COLORS)}")

    @property
    def imported(self) -> bool:
        """True for an imported catalog entry (kind CATALOG_KIND)."""
        return self.entry is not None

    @property
    def type_name(self) -> str:
        """The object type: the built-in kind, or the catalog entry's name."""
        return self.entry.name if self.imported else self.kind

    @property
    def movable(self) -> bool:
        if self.imported:
            return self.entry.role == "movable"
        return self.kind in MOVABLE_KINDS

    @property
    def articulated(self) -> bool:
        """Has a moving part on a joint (the box lid, an imported hinge or drawer)."""
        return self.kind == "box" or (self.imported and self.entry.role == "articulated")

    @property
    def tags(self) -> tuple[str, ...]:
        """Affordance tags (BUILTIN_TAGS, or the entry's)."""
        return tuple(self.entry.tags) if self.imported else BUILTIN_TAGS[self.kind]

    @property
    def shape(self) -> str:
        return self.entry.shape if self.imported else SHAPES[self.kind]

    @property
    def label(self) -> str:
        """Human name for prompts, e.g. 'red cube'."""
        if self.imported:
            return f"{self.color} {self.entry.label}" if self.movable else self.entry.label
        noun = {"target_pad": "target", "cube": "block"}.get(self.kind, self.kind)
        if self.kind in ("container", "tray", "box"):
            return {"container": "large container", "tray": "tray", "box": "box"}[self.kind]
        return f"{self.color} {noun}"

    @property
    def footprint_radius(self) -> float:
        """Radius (m) of a disc covering the object's footprint, for spawn spacing."""
        if self.imported:
            return math.hypot(self.entry.size_m[0] / 2, self.entry.size_m[1] / 2)
        return {
            "cube": CUBE_HALF * math.sqrt(2),
            "cup": CUP_R_TOP,
            "laptop": math.hypot(*LAPTOP_HALF[:2]),
            "container": (CONTAINER_INNER_HALF + CONTAINER_T) * math.sqrt(2),
            "tray": math.hypot(TRAY_INNER_HALF[0] + TRAY_T, TRAY_INNER_HALF[1] + TRAY_T),
            "target_pad": PAD_HALF * math.sqrt(2),
            "box": math.hypot(*BOX_OUTER_HALF),
        }[self.kind]

    @property
    def rest_height(self) -> float:
        """z (m) of the body origin when the object rests on the table (origin at bottom)."""
        return 0.0

    @property
    def height(self) -> float:
        """Object height (m) above its origin."""
        if self.imported:
            return float(self.entry.size_m[2])
        return {"cube": 2 * CUBE_HALF, "cup": CUP_HEIGHT, "laptop": 2 * LAPTOP_HALF[2],
                "container": CONTAINER_WALL_H, "tray": TRAY_RIM_H, "target_pad": 0.001,
                "box": BOX_H}[self.kind]

    @property
    def grasp_width(self) -> float:
        """Finger opening (m) across the grasp axis."""
        if self.imported:
            return float(self.entry.grasp_width_m)
        return {"cube": 2 * CUBE_HALF, "cup": 2 * CUP_R_BOTTOM + (CUP_R_TOP - CUP_R_BOTTOM),
                "laptop": 2 * LAPTOP_HALF[1]}.get(self.kind, 0.0)

    @property
    def grasp_height(self) -> float:
        """TCP height (m) above the object origin for a top-down grasp (GRASP_HEIGHT; imported
        objects: half their height, clipped to IMPORTED_GRASP_Z)."""
        if self.imported:
            return float(min(max(0.5 * self.height, IMPORTED_GRASP_Z[0]), IMPORTED_GRASP_Z[1]))
        if self.kind not in GRASP_HEIGHT:
            raise ValueError(f"cannot grasp a {self.kind}")
        return GRASP_HEIGHT[self.kind]

    @property
    def grasp_axis(self) -> str:
        """How the fingers close: 'round' (any yaw), 'square' (every quarter turn, the cube),
        'x' or 'y' (across that body axis, the narrow one)."""
        if self.imported:
            sx, sy = self.entry.size_m[:2]
            if abs(sx - sy) <= ROUND_XY * max(sx, sy):
                return "round" if "round" in self.entry.shape or "cyl" in self.entry.shape else "square"
            return "y" if sy < sx else "x"
        return {"cube": "square", "laptop": "y", "cup": "round"}.get(self.kind, "round")

    @property
    def push_half(self) -> float:
        """Half-extent (m) of the object along a push (the pusher's contact offset)."""
        if self.imported:
            return 0.5 * float(min(self.entry.size_m[:2]))
        return CUBE_HALF

    @property
    def footprint_half(self) -> np.ndarray:
        """Half-extents [2] (m) of the rectangle, centred on the origin in the body frame, that covers the
        object seen from above (a round one: its radius twice; the box: its base, the lid closed)."""
        if self.imported:
            return np.array(self.entry.size_m[:2], np.float64) / 2
        return np.array({"cube": (CUBE_HALF, CUBE_HALF), "cup": (CUP_R_TOP, CUP_R_TOP), "laptop": LAPTOP_HALF[:2],
                         "container": (CONTAINER_INNER_HALF + CONTAINER_T,) * 2,
                         "tray": (TRAY_INNER_HALF[0] + TRAY_T, TRAY_INNER_HALF[1] + TRAY_T),
                         "target_pad": (PAD_HALF, PAD_HALF), "box": BOX_OUTER_HALF}[self.kind], np.float64)

    def region(self) -> tuple[np.ndarray, float] | None:
        """Where "in" holds, body frame: (inner half-extents [2] m, floor z m), or None."""
        if self.kind == "container":
            return np.array([CONTAINER_INNER_HALF] * 2), CONTAINER_T
        if self.kind == "tray":
            return np.array(TRAY_INNER_HALF), TRAY_T
        if self.imported and self.entry.container is not None:
            return np.array(self.entry.container.inner_half_m), float(self.entry.container.floor_z_m)
        return None

    def top(self) -> tuple[np.ndarray, float] | None:
        """Flat top for "on" (stack, place onto), body frame: (half-extents [2] m, z m), or None."""
        if "surface" not in self.tags or self.region() is not None:
            return None
        if self.imported:
            return np.array(self.entry.size_m[:2]) / 2, self.height
        half = {"cube": (CUBE_HALF, CUBE_HALF), "laptop": LAPTOP_HALF[:2]}[self.kind]
        return np.array(half), self.height


def tray_slot(o: ObjectSpec) -> float:
    """Offset (m) along a tray's x axis of the slot object `o` is put into (TRAY_SLOT_X)."""
    return TRAY_SLOT_X["laptop" if o.kind == "laptop" else "other"]


def cup_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Convex truncated cone: vertices [24, 3] (m, origin at bottom centre), faces [44, 3]."""
    ang = 2 * np.pi * np.arange(CUP_SIDES) / CUP_SIDES
    bottom = np.stack([CUP_R_BOTTOM * np.cos(ang), CUP_R_BOTTOM * np.sin(ang), np.zeros_like(ang)], 1)
    top = np.stack([CUP_R_TOP * np.cos(ang), CUP_R_TOP * np.sin(ang), np.full_like(ang, CUP_HEIGHT)], 1)
    verts = np.concatenate([bottom, top]).astype(np.float64)
    n = CUP_SIDES
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i]]
    for i in range(1, n - 1):
        faces += [[0, i + 1, i], [n, n + i, n + i + 1]]
    return verts, np.asarray(faces, np.int32)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _geom(parent: ET.Element, name: str, gtype: str, size, pos=(0, 0, 0), rgba=None,
          col=COL_OBJECT, mass=None, **extra) -> ET.Element:
    attrs = {"name": name, "type": gtype, "size": _fmt(size), "pos": _fmt(pos),
             "contype": str(col[0]), "conaffinity": str(col[1]), "condim": "3"}
    if rgba is not None:
        attrs["rgba"] = _fmt(rgba)
    if mass is not None:
        attrs["mass"] = f"{mass:.6g}"
    attrs.update({k: str(v) for k, v in extra.items()})
    return ET.SubElement(parent, "geom", attrs)


def assets_xml(objects: tuple[ObjectSpec, ...]) -> list[ET.Element]:
    """Asset elements the objects need (the cup mesh, once)."""
    out = []
    if any(o.kind == "cup" for o in objects):
        v, f = cup_mesh()
        out.append(ET.Element("mesh", {"name": "cup_mesh", "vertex": _fmt(v), "face": " ".join(map(str, f.ravel()))}))
    return out


def body_xml(obj: ObjectSpec) -> ET.Element:
    """MJCF body for one object (a free body, or a mocap body for fixtures)."""
    rgba = COLORS[obj.color]
    if obj.movable:
        body = ET.Element("body", {"name": obj.name, "pos": "0 0 0"})
        ET.SubElement(body, "freejoint", {"name": f"{obj.name}_joint"})
        if obj.kind == "cube":
            _geom(body, f"{obj.name}_geom", "box", [CUBE_HALF] * 3, (0, 0, CUBE_HALF), rgba, mass=CUBE_MASS,
                  friction="1 0.005 0.0001")
        elif obj.kind == "cup":
            _geom(body, f"{obj.name}_geom", "mesh", [0, 0, 0], rgba=rgba, mass=CUP_MASS, mesh="cup_mesh",
                  friction="1 0.005 0.0001")
            # Resting contact through a thin box foot 0.5 mm below the mesh: on MJX a convex mesh
            # resting on a box or plane chattered (up to 1.6 cm/s at rest, so the settled-goal window
            # failed) while box contacts rest still; the foot sits inside the bottom ring, so grasps
            # and the cup's outline are unchanged.
            _geom(body, f"{obj.name}_foot", "box", [CUP_FOOT_HALF, CUP_FOOT_HALF, 0.001], (0, 0, 0.0005), rgba,
                  mass=0.001, friction="1 0.005 0.0001")
        elif obj.kind == "laptop":
            _geom(body, f"{obj.name}_geom", "box", LAPTOP_HALF, (0, 0, LAPTOP_HALF[2]), rgba, mass=LAPTOP_MASS,
                  friction="1 0.005 0.0001")
            # Visual hinge line and screen seam (no collision).
            _geom(body, f"{obj.name}_seam", "box", [LAPTOP_HALF[0] * 0.98, 0.002, 0.0005],
                  (0, -LAPTOP_HALF[1] + 0.004, 2 * LAPTOP_HALF[2]), (0.1, 0.1, 0.1, 1), COL_NONE, mass=1e-4)
        ET.SubElement(body, "site", {"name": f"{obj.name}_site", "pos": _fmt((0, 0, obj.height / 2)),
                                     "size": "0.005", "group": "4"})
        return body

    if obj.kind == "box":   # welded to its mocap anchor (see the module docstring)
        body = ET.Element("body", {"name": obj.name, "pos": "0 0 0", "gravcomp": "1"})
        ET.SubElement(body, "freejoint", {"name": f"{obj.name}_joint"})
    else:
        body = ET.Element("body", {"name": obj.name, "mocap": "true", "pos": "0 0 0"})
    wood = COLORS["brown"]
    if obj.kind == "container":
        h, t, w = CONTAINER_INNER_HALF, CONTAINER_T, CONTAINER_WALL_H
        c = COLORS["grey"] if obj.color == "red" else rgba
        _geom(body, f"{obj.name}_floor", "box", [h + t, h + t, t / 2], (0, 0, t / 2), c, COL_FIXTURE)
        for i, (sx, sy, px, py) in enumerate([(t / 2, h + t, h + t / 2, 0), (t / 2, h + t, -h - t / 2, 0),
                                              (h, t / 2, 0, h + t / 2), (h, t / 2, 0, -h - t / 2)]):
            _geom(body, f"{obj.name}_wall{i}", "box", [sx, sy, w / 2], (px, py, w / 2), c, COL_FIXTURE)
    elif obj.kind == "tray":
        (hx, hy), t, w = TRAY_INNER_HALF, TRAY_T, TRAY_RIM_H
        c = COLORS["white"]
        _geom(body, f"{obj.name}_floor", "box", [hx + t, hy + t, t / 2], (0, 0, t / 2), c, COL_FIXTURE)
        for i, (sx, sy, px, py) in enumerate([(t / 2, hy + t, hx + t / 2, 0), (t / 2, hy + t, -hx - t / 2, 0),
                                              (hx, t / 2, 0, hy + t / 2), (hx, t / 2, 0, -hy - t / 2)]):
            _geom(body, f"{obj.name}_rim{i}", "box", [sx, sy, w / 2], (px, py, w / 2), c, COL_FIXTURE)
    elif obj.kind == "target_pad":
        _geom(body, f"{obj.name}_geom", "box", [PAD_HALF, PAD_HALF, 0.0005], (0, 0, 0.0005), COLORS["green"],
              COL_NONE)
    elif obj.kind == "box":
        (hx, hy), t, hz = BOX_OUTER_HALF, BOX_T, BOX_H
        # Heavy floor: the weld's deflection under a push scales with 1 / mass.
        _geom(body, f"{obj.name}_floor", "box", [hx, hy, t / 2], (0, 0, t / 2), wood, COL_FIXTURE,
              mass=BOX_MASS)
        for i, (sx, sy, px, py) in enumerate([(t / 2, hy, hx - t / 2, 0), (t / 2, hy, -hx + t / 2, 0),
                                              (hx - t, t / 2, 0, hy - t / 2), (hx - t, t / 2, 0, -hy + t / 2)]):
            _geom(body, f"{obj.name}_wall{i}", "box", [sx, sy, hz / 2], (px, py, hz / 2), wood, COL_FIXTURE)
        lid = ET.SubElement(body, "body", {"name": f"{obj.name}_lid", "pos": _fmt((0, -hy, hz))})
        ET.SubElement(lid, "joint", {"name": f"{obj.name}_hinge", "type": "hinge", "axis": "1 0 0",
                                     "range": _fmt(LID_RANGE), "damping": "0.2", "armature": "0.005",
                                     "limited": "true"})
        lx, ly, lz = LID_HALF
        _geom(lid, f"{obj.name}_lid_geom", "box", LID_HALF, (0, ly, lz), (0.65, 0.45, 0.28, 1), COL_FIXTURE,
              mass=0.25)
        _geom(lid, f"{obj.name}_knob_stalk", "box", [0.005, 0.005, KNOB_STALK / 2],
              (0, KNOB_AT, 2 * lz + KNOB_STALK / 2), (0.2, 0.2, 0.2, 1), COL_FIXTURE, mass=0.005)
        _geom(lid, f"{obj.name}_knob", "sphere", [KNOB_RADIUS], (0, KNOB_AT, 2 * lz + KNOB_STALK),
              (0.2, 0.2, 0.2, 1), COL_FIXTURE, mass=0.01, friction="1.2 0.005 0.0001")
        ET.SubElement(lid, "site", {"name": f"{obj.name}_knob_site", "pos": _fmt((0, KNOB_AT, 2 * lz + KNOB_STALK)),
                                    "size": "0.005", "group": "4"})
    ET.SubElement(body, "site", {"name": f"{obj.name}_site", "pos": "0 0 0", "size": "0.005", "group": "4"})
    return body


def welded(obj: ObjectSpec) -> bool:
    """True for fixtures whose body is welded to a mocap anchor instead of being one: the articulated
    ones (the box, imported hinges and drawers), whose moving parts MJX would misplace under a mocap body."""
    return obj.articulated


def anchor_xml(obj: ObjectSpec) -> ET.Element | None:
    """The invisible mocap body that carries a welded fixture's pose (None for other objects)."""
    if not welded(obj):
        return None
    return ET.Element("body", {"name": f"{obj.name}_anchor", "mocap": "true", "pos": "0 0 0"})


def weld_xml(obj: ObjectSpec) -> ET.Element | None:
    """Weld of a welded fixture to its anchor: identity relative pose, as stiff as the 5 ms step
    allows (MuJoCo clamps the time constant to 2 steps)."""
    if not welded(obj):
        return None
    return ET.Element("weld", {"name": f"{obj.name}_weld", "body1": f"{obj.name}_anchor", "body2": obj.name,
                               "relpose": "0 0 0 1 0 0 0", "solref": "0.01 1", "solimp": "0.95 0.99 0.001"})
