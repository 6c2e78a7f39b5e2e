"""Scene files: a table-top scene in TOML (objects, spawn randomisation, distractors, tasks) -> TaskSpecs.

    [scene]      id, title, spawn_gap_m, spawn_order, clear_paths
    [[object]]   name, kind (built-in) | catalog (imported entry), color, distractor,
                 x_m, y_m, yaw_deg | relative_to, distance_m, direction_deg, yaw_deg; state / joint
    [[task]]     id, title, instruction, forward = ["pick_place(red_cup, container)", ...]
    [propose]    max_steps: open task proposal over the objects (the default when no [[task]] is given)

The README's "Make a scene" section documents every field with an annotated example; the ten
registry tasks are the files in envs/scenes/. Frames and units: world frame (robot base at the
origin, x forward, table top z = 0), metres, degrees in the file (radians inside).

`load(path)` reads and checks a file; every problem is a `SceneError` with one line naming the file,
the line where it can be found, and the field (`object[2].kind: ...`). Besides the fields and the
tasks' rules, the geometry is checked (envs/scene_check.py): origin ranges within the arm's reach,
fixed placements whose footprints overlap, spawn ranges the spawner cannot fit, containers that hold
none of the objects. Catalog entries are looked up by name in `<scene folder>/objects/<name>` first,
then on the catalog path (envs.catalog.find).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
import tomllib

from radar_mjx.envs import catalog, compose, scene_check
from radar_mjx.envs import objects as objs
from radar_mjx.envs.tasks import LID_SKILLS, SKILLS, WORKSPACE_X, WORKSPACE_Y, Placement, Subtask, TaskSpec, subtask_text

SCENES_DIR = os.path.join(os.path.dirname(__file__), "scenes")
REACH_X = (0.25, 0.75)       # spawn ranges must stay on the table within the arm's reach (m, world)
REACH_Y = (-0.40, 0.40)
_ID = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
_STEP = re.compile(r"^\s*([a-z_]+)\s*\(\s*([a-z0-9_]+)\s*(?:,\s*([a-z0-9_]+)\s*)?\)\s*$")
SKILL_ALIASES = {"open": "open_lid", "close": "close_lid"}

SCENE_KEYS = ("id", "title", "spawn_gap_m", "spawn_order", "clear_paths")
OBJECT_KEYS = ("name", "kind", "catalog", "color", "distractor", "x_m", "y_m", "yaw_deg", "relative_to",
               "distance_m", "direction_deg", "state", "joint")
TASK_KEYS = ("id", "title", "instruction", "forward")
PROPOSE_KEYS = ("max_steps",)


class SceneError(ValueError):
    """A scene file that cannot be used: one line naming the file, the line, the field and the problem."""

    def __init__(self, path: str, field: str, problem: str, line: int | None = None):
        self.path, self.field, self.problem, self.line = path, field, problem, line
        where = f"{path}:{line}" if line else path
        super().__init__(f"{where}: {field}: {problem}" if field else f"{where}: {problem}")


@dataclasses.dataclass(frozen=True)
class Scene:
    """A parsed scene file.

    id: lower-case scene id. base: a TaskSpec with the scene's objects and spawn rules and no steps.
    tasks: the fixed [[task]] tables as TaskSpecs (in file order). propose_steps: 0, or the longest
    chain of open task proposal (1..3). path: the file. text: its contents (episodes carry it).
    """

    id: str
    title: str
    base: TaskSpec
    tasks: tuple[TaskSpec, ...]
    propose_steps: int
    path: str = ""
    text: str = dataclasses.field(default="", compare=False, repr=False)

    @property
    def proposals(self) -> tuple[TaskSpec, ...]:
        """The composed tasks of open proposal (envs.compose), () when the scene has fixed tasks only."""
        return _proposals(self.base, self.propose_steps) if self.propose_steps else ()


@functools.lru_cache(maxsize=32)
def _proposals(base: TaskSpec, steps: int) -> tuple[TaskSpec, ...]:
    return compose.compose(base, steps)


class _Where:
    """Line numbers of fields in the raw text, for error messages (tomllib reports none)."""

    def __init__(self, text: str):
        self.lines = text.splitlines()

    def line(self, table: str, index: int | None, key: str | None) -> int | None:
        header = f"[[{table}]]" if index is not None else f"[{table}]"
        count, start = -1, None
        for i, ln in enumerate(self.lines):
            s = ln.split("#", 1)[0].strip()
            if s == header:
                count += 1
                if index is None or count == index:
                    start = i
                    break
        if start is None:
            return None
        if key is None:
            return start + 1
        for i in range(start + 1, len(self.lines)):
            s = self.lines[i].split("#", 1)[0].strip()
            if s.startswith("["):
                break
            if re.match(rf"^{re.escape(key)}\s*=", s):
                return i + 1
        return start + 1


def load(path: str | os.PathLike, check: bool = True) -> Scene:
    """Read and check a scene file (SceneError names the problem); see `parse` for `check`."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        raise SceneError(path, "", "no such scene file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(path, "", f"cannot read: {e}") from None
    return parse(text, path, check)


def builtin(scene_id: str) -> Scene:
    """One of the shipped scene files (envs/scenes/<id>.toml)."""
    return load(os.path.join(SCENES_DIR, f"{scene_id}.toml"))


def builtin_ids() -> tuple[str, ...]:
    """Ids of the shipped scene files, sorted."""
    return tuple(sorted(f[:-5] for f in os.listdir(SCENES_DIR) if f.endswith(".toml")))


def parse(text: str, path: str = "<scene>", check: bool = True) -> Scene:
    """Check a scene file's text and build its TaskSpecs (see the module docstring). check=False skips
    the geometric checks (envs/scene_check.py): for replaying a scene an episode already ran."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column \d+\)", str(e))
        raise SceneError(path, "", f"not valid TOML: {str(e).split(' (at line')[0]}",
                         int(m.group(1)) if m else None) from None
    return _Parser(path, raw, _Where(text), check).scene(text)


class _Parser:
    def __init__(self, path: str, raw: dict, where: _Where, check: bool = True):
        self.path, self.raw, self.where, self.check = path, raw, where, check

    def fail(self, table: str, index: int | None, key: str | None, problem: str):
        field = table + (f"[{index}]" if index is not None else "") + (f".{key}" if key else "")
        raise SceneError(self.path, field, problem, self.where.line(table, index, key))

    # --- typed getters -------------------------------------------------------------------------
    def _get(self, d, table, i, key, types, default, what):
        if key not in d:
            if default is _REQUIRED:
                self.fail(table, i, key, f"missing ({what})")
            return default
        v = d[key]
        if isinstance(v, bool) and bool not in types:
            self.fail(table, i, key, f"expected {what}, got {v!r}")
        if not isinstance(v, types):
            self.fail(table, i, key, f"expected {what}, got {v!r}")
        return v

    def _str(self, d, table, i, key, default=None):
        return self._get(d, table, i, key, (str,), default, "a string")

    def _num(self, d, table, i, key, default=None, lo=None, hi=None):
        v = self._get(d, table, i, key, (int, float), default, "a number")
        if v is not None and v is not default and (not math.isfinite(v) or (lo is not None and v < lo)
                                                   or (hi is not None and v > hi)):
            self.fail(table, i, key, f"{v!r} is outside [{lo}, {hi}]")
        return None if v is None else float(v)

    def _range(self, d, table, i, key, default, lo=None, hi=None):
        v = self._get(d, table, i, key, (list,), None, "a [low, high] pair of numbers")
        if v is None:
            return default
        if len(v) != 2 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                                  for x in v):
            self.fail(table, i, key, f"expected a [low, high] pair of numbers, got {v!r}")
        if v[0] > v[1]:
            self.fail(table, i, key, f"low {v[0]} is above high {v[1]}")
        if lo is not None and (v[0] < lo or v[1] > hi):
            self.fail(table, i, key, f"{v} leaves [{lo}, {hi}] (the table within the arm's reach)")
        return float(v[0]), float(v[1])

    def _keys(self, d, table, i, known):
        if not isinstance(d, dict):
            self.fail(table, i, None, "expected a table")
        for k in d:
            if k not in known:
                self.fail(table, i, k, f"unknown field; known: {', '.join(known)}")

    # --- sections --------------------------------------------------------------------------
    def scene(self, text: str) -> Scene:
        raw = self.raw
        for k in raw:
            if k not in ("scene", "object", "task", "propose"):
                raise SceneError(self.path, k, "unknown table; known: [scene], [[object]], [[task]], [propose]")
        sc = raw.get("scene")
        if sc is None:
            raise SceneError(self.path, "scene", "missing the [scene] table (id = ...)")
        self._keys(sc, "scene", None, SCENE_KEYS)
        sid = self._str(sc, "scene", None, "id", _REQUIRED)
        if not _ID.match(sid):
            self.fail("scene", None, "id", f"{sid!r} is not a lower-case identifier")
        title = self._str(sc, "scene", None, "title", sid)
        gap = self._num(sc, "scene", None, "spawn_gap_m", 0.03, 0.0, 0.2)
        items = raw.get("object")
        if isinstance(items, dict):
            raise SceneError(self.path, "object", "expected [[object]] tables (double brackets)",
                             self.where.line("object", None, None))
        if not isinstance(items, list) or not items:
            raise SceneError(self.path, "object", "the scene needs at least one [[object]] table",
                             self.where.line("scene", None, None))
        objects, places, states = [], {}, {}
        for i, d in enumerate(items):
            o, p, st = self.object(i, d, [x.name for x in objects])
            objects.append(o)
            places[o.name] = p
            if st is not None:
                states[o.name] = st
        objects = tuple(objects)
        names = [o.name for o in objects]
        order = sc.get("spawn_order", names)
        if "spawn_order" in sc and (not isinstance(order, list) or not all(isinstance(n, str) for n in order)
                                    or sorted(order) != sorted(names)):
            self.fail("scene", None, "spawn_order", f"must list every object once: {names}")
        for i, n in enumerate(order):
            rel = places[n].relative_to
            if rel and order.index(rel) > i:
                self.fail("scene", None, "spawn_order", f"{n} is placed relative to {rel}, which comes later")
        clear = sc.get("clear_paths", [])
        if not isinstance(clear, list) or not all(isinstance(c, list) and len(c) == 2 and all(x in names for x in c)
                                                  for c in clear):
            self.fail("scene", None, "clear_paths", f"expected [[a, b], ...] pairs of object names from {names}")
        lid_init, joint_init = self.lids(objects, states)
        if "task" in raw and not isinstance(raw["task"], list):
            raise SceneError(self.path, "task", "expected [[task]] tables (double brackets)", self.where.line("task", None, None))
        base = compose.scene_base(sid, objects, tuple(places[n] for n in order), lid_init=lid_init, spawn_gap=gap,
                                  clear_paths=tuple(tuple(c) for c in clear), joint_init=joint_init)
        tasks = tuple(self.task(i, d, base, sid, len(raw.get("task", []))) for i, d in enumerate(raw.get("task", [])))
        ids = [t.id for t in tasks]
        if len(set(ids)) != len(ids):
            self.fail("task", ids.index(next(x for x in ids if ids.count(x) > 1), 1), "id", "task ids must be unique")
        steps = 0
        if "propose" in raw:
            pr = raw["propose"]
            self._keys(pr, "propose", None, PROPOSE_KEYS)
            steps = int(self._num(pr, "propose", None, "max_steps", 2, 1, compose.MAX_STEPS))
            if tasks:
                self.fail("propose", None, None, "give either [[task]] tables or [propose], not both")
        elif not tasks:
            steps = 2
        scene = Scene(id=sid, title=title, base=base, tasks=tasks, propose_steps=steps, path=self.path, text=text)
        if steps and not scene.proposals:
            raise SceneError(self.path, "propose", "the objects afford no task (nothing graspable with a container "
                             "or flat top, pushable with a target, or articulated)", self.where.line("propose", None, None))
        if self.check:
            for problem in (scene_check.fixed_problem(base), scene_check.spawn_problem(base),
                            scene_check.container_problem(base, scene.proposals)):
                if problem is not None:
                    self.fail("object", problem.index, problem.key, problem.text)
        return scene

    def object(self, i: int, d: dict, seen: list[str]):
        t = "object"
        self._keys(d, t, i, OBJECT_KEYS)
        name = self._str(d, t, i, "name", _REQUIRED)
        if not _ID.match(name):
            self.fail(t, i, "name", f"{name!r} is not a lower-case identifier")
        if name in seen:
            self.fail(t, i, "name", f"{name!r} is used by another object")
        kind, cat = self._str(d, t, i, "kind"), self._str(d, t, i, "catalog")
        if (kind is None) == (cat is None):
            self.fail(t, i, "kind", "give exactly one of kind (built-in: " + ", ".join(objs.KINDS) +
                      ") or catalog (an imported entry's name)")
        color = self._str(d, t, i, "color", "red")
        if color not in objs.COLORS:
            self.fail(t, i, "color", f"unknown colour {color!r}; known: {', '.join(objs.COLORS)}")
        distractor = self._get(d, t, i, "distractor", (bool,), False, "true or false")
        if kind is not None:
            if kind not in objs.KINDS:
                self.fail(t, i, "kind", f"unknown kind {kind!r}; built-in kinds: {', '.join(objs.KINDS)} "
                          "(imported objects: catalog = \"<name>\")")
            o = objs.ObjectSpec(name, kind, color, distractor)
        else:
            folder, entry = self.entry(i, cat)
            o = objs.ObjectSpec(name, objs.CATALOG_KIND, color, distractor, entry=entry, entry_dir=folder)
        rel = self._str(d, t, i, "relative_to", "")
        if rel and rel not in seen:
            self.fail(t, i, "relative_to", f"{rel!r} is not an object listed before {name}")
        yaw = self._range(d, t, i, "yaw_deg", (-180.0, 180.0))
        if rel:
            for k in ("x_m", "y_m"):
                if k in d:
                    self.fail(t, i, k, "a relative placement takes distance_m and direction_deg, not x_m / y_m")
            dist = self._num(d, t, i, "distance_m", _REQUIRED, 0.0, 0.5)
            direction = self._range(d, t, i, "direction_deg", (-180.0, 180.0))
            p = Placement(name, yaw=_rad(yaw), relative_to=rel, distance=dist, direction=_rad(direction))
        else:
            for k in ("distance_m", "direction_deg"):
                if k in d:
                    self.fail(t, i, k, "needs relative_to (the object this one is placed from)")
            p = Placement(name, x=self._range(d, t, i, "x_m", WORKSPACE_X, *REACH_X),
                          y=self._range(d, t, i, "y_m", WORKSPACE_Y, *REACH_Y), yaw=_rad(yaw))
            far = scene_check.reach_problem(p) if self.check else None
            if far:
                self.fail(t, i, "x_m" if "x_m" in d else "y_m", far)
        state = None
        if "state" in d or "joint" in d:
            if not o.articulated:
                self.fail(t, i, "state" if "state" in d else "joint", f"only articulated objects have a state; "
                          f"{name} is a {o.type_name}")
            if "state" in d and "joint" in d:
                self.fail(t, i, "joint", "give state or joint, not both")
            if "state" in d:
                s = self._str(d, t, i, "state")
                if s not in ("open", "closed"):
                    self.fail(t, i, "state", f"{s!r} is not 'open' or 'closed'")
                state = _joint_value(o, s == "open")
            else:
                lo, hi = _joint_range(o)
                state = self._num(d, t, i, "joint", None, lo, hi)
        return o, p, state

    def entry(self, i: int, name: str):
        local = os.path.join(os.path.dirname(os.path.abspath(self.path)), "objects", name)
        try:
            folder = local if os.path.isfile(os.path.join(local, catalog.ENTRY_FILE)) else catalog.find(name)
        except KeyError as e:
            self.fail("object", i, "catalog", str(e.args[0]))
        try:
            return folder, catalog.load(folder)
        except catalog.CatalogError as e:
            self.fail("object", i, "catalog", f"entry {name!r} is unusable: {e}")

    def lids(self, objects, states):
        boxes = {states.get(o.name, 0.0) for o in objects if o.kind == "box"}
        if len(boxes) > 1:
            self.fail("object", [o.kind for o in objects].index("box"), "state", "boxes of one scene share a lid state")
        lid_init = boxes.pop() if boxes else 0.0
        # Imported articulations start where the file says, else closed (never at the box's lid angle).
        joint_init = tuple((o.name, states.get(o.name, _joint_value(o, False)))
                           for o in objects if o.articulated and o.kind != "box")
        return lid_init, joint_init

    def task(self, i: int, d: dict, base: TaskSpec, sid: str, n_tasks: int) -> TaskSpec:
        t = "task"
        self._keys(d, t, i, TASK_KEYS)
        tid = self._str(d, t, i, "id", sid if n_tasks == 1 else _REQUIRED)
        if not _ID.match(tid):
            self.fail(t, i, "id", f"{tid!r} is not a lower-case identifier")
        steps = self._get(d, t, i, "forward", (list,), _REQUIRED, "a list of steps such as \"pick_place(cup, tray)\"")
        if not steps:
            self.fail(t, i, "forward", "needs at least one step")
        if len(steps) > compose.MAX_STEPS:
            self.fail(t, i, "forward", f"{len(steps)} steps; at most {compose.MAX_STEPS}")
        forward = []
        for j, s in enumerate(steps):
            m = _STEP.match(s) if isinstance(s, str) else None
            if m is None:
                self.fail(t, i, "forward", f"step {j} {s!r} is not skill(object) or skill(object, destination)")
            skill = SKILL_ALIASES.get(m.group(1), m.group(1))
            if skill not in SKILLS:
                self.fail(t, i, "forward", f"step {j}: unknown skill {m.group(1)!r}; known: "
                          f"{', '.join(SKILLS + tuple(SKILL_ALIASES))}")
            if skill not in LID_SKILLS and not m.group(3):
                self.fail(t, i, "forward", f"step {j}: {skill} needs a destination: {skill}({m.group(2)}, <object>)")
            sub = Subtask(skill, m.group(2), m.group(3) or "")
            for n in (sub.obj, sub.dest):
                if n and any(o.name == n and o.distractor for o in base.objects):
                    self.fail(t, i, "forward", f"step {j}: {n} is a distractor (never part of a task)")
            forward.append(sub)
        forward = tuple(forward)
        problem = compose.chain_problem(base.objects, forward)
        if problem:
            self.fail(t, i, "forward", problem)
        spec = dataclasses.replace(base, id=tid, forward=forward, title="", instruction="")
        text = ", then ".join(subtask_text(spec, s) for s in forward)
        return dataclasses.replace(spec, title=self._str(d, t, i, "title", tid),
                                   instruction=self._str(d, t, i, "instruction", text))


_REQUIRED = object()


def _rad(r: tuple[float, float]) -> tuple[float, float]:
    return math.radians(r[0]), math.radians(r[1])


def _joint_value(o: objs.ObjectSpec, want_open: bool) -> float:
    """Joint value of the open / closed state: the box lid on its stops, an imported entry's set points."""
    if o.kind == "box":
        return objs.LID_RANGE[1] if want_open else objs.LID_RANGE[0]
    a = o.entry.articulation
    return float(a.open if want_open else a.closed)


def _joint_range(o: objs.ObjectSpec) -> tuple[float, float]:
    return objs.LID_RANGE if o.kind == "box" else tuple(o.entry.articulation.range)
