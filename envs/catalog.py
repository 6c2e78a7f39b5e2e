"""Catalog entries: the on-disk description of one imported object type (`object.toml` + files).

`radar-mjx objects import` writes an entry; scenes place instances of it. One entry is a folder

    <catalog>/<name>/object.toml          this schema (CatalogObject), written by `save`
    <catalog>/<name>/visual.obj           the cleaned, scaled render mesh (body frame)
    <catalog>/<name>/collision_<i>.obj    convex collision parts (each within MJX's vertex limit)
    <catalog>/<name>/samples.npy          float32 [N, 6] surface samples: point (m) and outward normal
    <catalog>/<name>/<file>.xml           articulated objects only: the MJCF body tree (`mjcf`)

Body frame: origin at the centre of the bottom face of the axis-aligned bounding box, z up,
metres; the object rests on the table at z = 0 in this frame. Mass in kg, inertia in kg m^2
about the centre of mass, principal axes aligned with the body frame.

Catalog folders are searched in order: each entry of $RADAR_MJX_OBJECTS (os.pathsep list),
`./objects`, then `~/.local/share/radar-mjx/objects` (`catalog_dirs`). `find(name)` returns the
first folder holding `<name>/object.toml`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib

ROLES = ("movable", "fixture", "articulated")
AFFORDANCES = ("graspable", "container", "surface", "lid", "pushable")
ENTRY_FILE = "object.toml"
SCHEMA_VERSION = 1
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,39}$")


class CatalogError(ValueError):
    """A catalog entry that cannot be used: names the file, the field and the problem."""

    def __init__(self, path: str | os.PathLike, field: str, problem: str):
        self.path, self.field, self.problem = os.fspath(path), field, problem
        super().__init__(f"{self.path}: {field}: {problem}" if field else f"{self.path}: {problem}")


IN_ABOVE_FLOOR_M = 0.02   # "in" holds for an origin resting up to this far above a container's floor


@dataclasses.dataclass(frozen=True)
class Container:
    """Where "in" holds for a container (body frame, m): |x| <= inner_half[0], |y| <= inner_half[1],
    floor_z <= z <= rim_z. inner_half is the clear cavity: the largest rectangle centred on the origin
    that the inner wall does not cross from IN_ABOVE_FLOOR_M above the floor up to the rim
    (envs/mesh_analysis.py, `inner_half`)."""

    inner_half_m: tuple[float, float]
    floor_z_m: float
    rim_z_m: float


@dataclasses.dataclass(frozen=True)
class Articulation:
    """An articulated object's moving part: `joint` (a hinge or slide in `mjcf`), its range in the
    joint's units (rad or m), and the closed / open set points; "closed" holds within `tolerance`
    of `closed`, "open" beyond `open - tolerance` (towards `open`). `handle_site` names the site
    the gripper pulls or pushes."""

    mjcf: str
    joint: str
    kind: str                      # "hinge" | "slide"
    range: tuple[float, float]
    closed: float
    open: float
    tolerance: float
    handle_site: str


@dataclasses.dataclass(frozen=True)
class CatalogObject:
    """One object type of the catalog (see the module docstring for frames and units).

    name: catalog id (lower-case identifier); label: the noun used in prompts ("mug");
    shape: the shape class used for grounding and demo retrieval ("mug", "bowl", "cuboid", ...);
    role: one of ROLES; tags: subset of AFFORDANCES.
    size_m [3]: bounding-box extents; mass_kg, com_m [3], inertia_kgm2 [3] (principal diagonal);
    friction: sliding friction; grasp_width_m: finger opening across the narrow horizontal axis
    (0 if not graspable); foot_half_m [3] or None: a thin box foot under the mesh (resting contact
    that does not chatter on MJX); descriptor: fixed-length geometric shape descriptor (retrieval);
    container / articulation: set for those affordances; source: provenance (file, sha256, unit,
    scale, importer version).
    """

    name: str
    label: str
    shape: str
    role: str
    tags: tuple[str, ...]
    size_m: tuple[float, float, float]
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_kgm2: tuple[float, float, float]
    friction: float = 1.0
    grasp_width_m: float = 0.0
    foot_half_m: tuple[float, float, float] | None = None
    visual_mesh: str = "visual.obj"
    collision_meshes: tuple[str, ...] = ()
    samples: str = "samples.npy"
    descriptor: tuple[float, ...] = ()
    container: Container | None = None
    articulation: Articulation | None = None
    source: dict = dataclasses.field(default_factory=dict, compare=False, hash=False)
    schema_version: int = SCHEMA_VERSION

    def check(self, path: str | os.PathLike = "<entry>") -> None:
        """Raise CatalogError naming the first field that is out of its domain."""
        if not _NAME.match(self.name):
            raise CatalogError(path, "name", f"{self.name!r} is not a lower-case identifier of <= 40 chars")
        if self.role not in ROLES:
            raise CatalogError(path, "role", f"{self.role!r} is not one of {', '.join(ROLES)}")
        bad = [t for t in self.tags if t not in AFFORDANCES]
        if bad:
            raise CatalogError(path, "tags", f"unknown affordance {bad[0]!r}; known: {', '.join(AFFORDANCES)}")
        for field in ("size_m", "com_m", "inertia_kgm2"):
            v = getattr(self, field)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise CatalogError(path, field, f"needs 3 finite numbers, got {v!r}")
        if min(self.size_m) <= 0:
            raise CatalogError(path, "size_m", f"extents must be > 0, got {self.size_m}")
        if not (self.mass_kg > 0 and math.isfinite(self.mass_kg)):
            raise CatalogError(path, "mass_kg", f"must be > 0, got {self.mass_kg}")
        if min(self.inertia_kgm2) <= 0:
            raise CatalogError(path, "inertia_kgm2", f"must be > 0, got {self.inertia_kgm2}")
        if "graspable" in self.tags and not self.grasp_width_m > 0:
            raise CatalogError(path, "grasp_width_m", "a graspable object needs grasp_width_m > 0")
        if "container" in self.tags and self.container is None:
            raise CatalogError(path, "container", "an object tagged 'container' needs a [container] table")
        if self.role == "articulated" and self.articulation is None:
            raise CatalogError(path, "articulation", "an articulated object needs an [articulation] table")
        if self.role != "articulated" and not self.collision_meshes:
            raise CatalogError(path, "collision_meshes", "needs at least one convex collision part")


def _tuple(x):
    return tuple(_tuple(v) for v in x) if isinstance(x, list) else x


def _from_dict(d: dict, path: str) -> CatalogObject:
    d = dict(d)
    try:
        if "container" in d:
            d["container"] = Container(**{k: _tuple(v) for k, v in d["container"].items()})
        if "articulation" in d:
            d["articulation"] = Articulation(**{k: _tuple(v) for k, v in d["articulation"].items()})
        fields = {f.name for f in dataclasses.fields(CatalogObject)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise CatalogError(path, unknown[0], f"unknown field; known: {', '.join(sorted(fields))}")
        return CatalogObject(**{k: (v if k == "source" else _tuple(v)) for k, v in d.items()})
    except TypeError as e:   # a missing required field or a bad sub-table key
        raise CatalogError(path, "", str(e)) from None


def load(folder: str | os.PathLike) -> CatalogObject:
    """Read and check `<folder>/object.toml`; every file it names must exist in the folder."""
    path = os.path.join(os.fspath(folder), ENTRY_FILE)
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise CatalogError(path, "", "no such catalog entry") from None
    except tomllib.TOMLDecodeError as e:
        raise CatalogError(path, "", f"not valid TOML: {e}") from None
    if raw.get("schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
        raise CatalogError(path, "schema_version", f"{raw['schema_version']} is not {SCHEMA_VERSION}")
    entry = _from_dict(raw, path)
    entry.check(path)
    files = [entry.visual_mesh, entry.samples, *entry.collision_meshes]
    if entry.articulation is not None:
        files.append(entry.articulation.mjcf)
    for name in files:
        if not os.path.isfile(os.path.join(os.fspath(folder), name)):
            raise CatalogError(path, "files", f"{name} is missing from the entry folder")
    return entry


def _toml_value(v) -> str:
    if hasattr(v, "item") and not isinstance(v, (list, tuple, str)):   # numpy scalars -> Python numbers
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"cannot write non-finite number {v}")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps(entry: CatalogObject) -> str:
    """TOML text of an entry (top-level fields, then [container], [articulation], [source])."""
    lines, tables = [], []
    for f in dataclasses.fields(entry):
        v = getattr(entry, f.name)
        if v is None:
            continue
        if dataclasses.is_dataclass(v):
            tables.append((f.name, dataclasses.asdict(v)))
        elif isinstance(v, dict):
            tables.append((f.name, v))
        else:
            lines.append(f"{f.name} = {_toml_value(v)}")
    for name, table in tables:
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def save(entry: CatalogObject, folder: str | os.PathLike) -> str:
    """Check `entry` and write `<folder>/object.toml` atomically; returns its path."""
    path = os.path.join(os.fspath(folder), ENTRY_FILE)
    entry.check(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(dumps(entry))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def catalog_dirs() -> list[str]:
    """Catalog folders in search order (see the module docstring)."""
    env = [p for p in os.environ.get("RADAR_MJX_OBJECTS", "").split(os.pathsep) if p]
    return env + [os.path.abspath("objects"), os.path.expanduser("~/.local/share/radar-mjx/objects")]


def find(name: str) -> str:
    """The entry folder of catalog object `name`; KeyError lists the folders searched."""
    for d in catalog_dirs():
        folder = os.path.join(d, name)
        if os.path.isfile(os.path.join(folder, ENTRY_FILE)):
            return folder
    raise KeyError(f"no catalog object {name!r} in {', '.join(catalog_dirs())} "
                   f"(import one with `radar-mjx objects import FILE --name {name}`)")
