"""The ten RADAR tasks: objects, spawn layout, forward skill chain, LIFO reverse.

A task is a static `TaskSpec` (hashable: it keys the compiled scene and jit caches). Its
forward plan is a tuple of `Subtask(skill, obj, dest)`; the reverse plan is derived by the
LIFO rule (`lifo_reverse`): step j of the reverse undoes forward step N-j+1:

    inv(pick_place(o, C)) = pick_place(o, initial)      inv(push(o, T)) = push(o, initial)
    inv(stack(a, b))      = pick_place(a, initial)      inv(close_lid) = open_lid, and back

`initial` means the pose the object had when the forward plan started (p0). Sizes and the
spawn layout are this project's design (after RLBench, scaled to the Panda's 8 cm gripper);
they are listed in envs/README.md.

Frames: world, robot base at the origin, x forward, table top z = 0, metres and radians.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from radar_mjx.envs.objects import ObjectSpec

SKILLS = ("pick_place", "push", "stack", "open_lid", "close_lid")
LID_SKILLS = ("open_lid", "close_lid")   # open / close of any articulation (box lid, imported hinge or drawer)
INITIAL = "initial"

# Reachable tabletop workspace for spawned objects (world frame, m).
WORKSPACE_X = (0.34, 0.66)
WORKSPACE_Y = (-0.30, 0.30)


@dataclasses.dataclass(frozen=True)
class Subtask:
    """One atomic step: `skill` applied to object `obj`, towards `dest` (an object name,
    `initial`, or '' for lid skills)."""

    skill: str
    obj: str
    dest: str = ""

    def __post_init__(self):
        if self.skill not in SKILLS:
            raise ValueError(f"unknown skill {self.skill!r}; known: {', '.join(SKILLS)}")


@dataclasses.dataclass(frozen=True)
class Placement:
    """Spawn rule of one object.

    x, y: uniform ranges (m) of the body origin, world frame. yaw: uniform range (rad).
    relative_to: if set, the position is `relative_to`'s position plus `distance` (m) along a
    direction drawn uniformly from `direction` (rad); x, y are then ignored but the result
    must still lie in the workspace.
    """

    obj: str
    x: tuple[float, float] = WORKSPACE_X
    y: tuple[float, float] = WORKSPACE_Y
    yaw: tuple[float, float] = (-math.pi, math.pi)
    relative_to: str = ""
    distance: float = 0.0
    direction: tuple[float, float] = (-math.pi, math.pi)

    @property
    def fixed(self) -> bool:
        """At one spot: x and y ranges of zero width, not relative to another object."""
        return not self.relative_to and self.x[0] == self.x[1] and self.y[0] == self.y[1]


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """Static spec of one task (see module docstring)."""

    id: str
    title: str
    instruction: str
    objects: tuple[ObjectSpec, ...]
    placements: tuple[Placement, ...]
    forward: tuple[Subtask, ...]
    lid_init: float = 0.0            # initial lid angle (rad) of a box, if the scene has one
    spawn_gap: float = 0.03          # extra clearance (m) between spawned footprints
    clear_paths: tuple[tuple[str, str], ...] = ()   # (a, b): keep other objects off the a->b corridor
    joint_init: tuple[tuple[str, float], ...] = ()  # (object, joint value): overrides lid_init per object
    proposed: bool = False           # composed from the scene's affordances (envs.compose), not written down

    @property
    def reverse(self) -> tuple[Subtask, ...]:
        return lifo_reverse(self.forward)

    @property
    def atomic(self) -> bool:
        return len(self.forward) == 1

    @property
    def distractors(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects if o.distractor)

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"task {self.id} has no object {name!r}")


def lifo_reverse(forward: tuple[Subtask, ...]) -> tuple[Subtask, ...]:
    """The LIFO reverse plan: inverse steps in reverse order."""
    def inv(s: Subtask) -> Subtask:
        if s.skill in ("pick_place", "stack"):
            return Subtask("pick_place", s.obj, INITIAL)
        if s.skill == "push":
            return Subtask("push", s.obj, INITIAL)
        if s.skill == "open_lid":
            return Subtask("close_lid", s.obj)
        return Subtask("open_lid", s.obj)
    return tuple(inv(s) for s in reversed(forward))


RELATIONS = ("in", "on", "at", "open", "closed", "initial")


def relation(objects: tuple[ObjectSpec, ...], s: Subtask) -> str:
    """The goal relation of a subtask over a scene's objects (one of RELATIONS): open / closed for
    lid skills, initial for a return to the plan-start pose, at for a push onto a target, on for a
    stack or a placement onto a flat top, in for a placement into a container's region."""
    if s.skill == "open_lid":
        return "open"
    if s.skill == "close_lid":
        return "closed"
    if s.dest == INITIAL:
        return "initial"
    if s.skill == "push":
        return "at"
    if s.skill == "stack":
        return "on"
    d = next((o for o in objects if o.name == s.dest), None)
    if d is None:
        raise KeyError(f"no object {s.dest!r} among {[o.name for o in objects]}")
    if d.region() is not None:
        return "in"
    if d.top() is not None:
        return "on"
    raise ValueError(f"pick_place destination must be a container or a flat top, {d.name} is a {d.type_name}")


def dest_kind(objects: tuple[ObjectSpec, ...], s: Subtask) -> str:
    """The motion class a demo must share with subtask `s` (demo ranking's first criterion): the
    destination's kind, 'initial' for a return to the start pose, '' for lid skills; an imported
    destination counts as the built-in kind whose demos move the same way (container, target_pad,
    cube for a flat top)."""
    if s.dest == INITIAL:
        return INITIAL
    d = next((o for o in objects if o.name == s.dest), None)
    if d is None:
        return ""
    if not d.imported:
        return d.kind
    return "container" if d.region() is not None else "target_pad" if "target" in d.tags else "cube"


def subtask_text(task: TaskSpec, s: Subtask) -> str:
    """Instruction text for one subtask, e.g. 'put the red cup into the large container'."""
    o = task.object(s.obj).label
    if s.skill == "open_lid":
        return f"open the {o}"
    if s.skill == "close_lid":
        return f"close the {o}"
    if s.dest == INITIAL:
        verb = "push" if s.skill == "push" else "put"
        return f"{verb} the {o} back to where it started"
    d = task.object(s.dest).label
    if s.skill == "push":
        return f"push the {o} onto the {d}"
    if s.skill == "stack":
        return f"stack the {o} on the {d}"
    prep = "into" if task.object(s.dest).region() is not None else "onto"
    return f"put the {o} {prep} the {d}"


# --- the ten tasks: ten scene files (envs/scenes/<id>.toml), in the registry's order --------------

REGISTRY_ORDER = ("container_cup", "container_block", "container_laptop", "push_block", "stack_block", "close_box",
                  "open_box", "laptop_cup_tray", "push_stack_blocks", "close_open_box")


class _Registry(Mapping):
    """The ten tasks by id, read from their scene files on first use (envs/scene_file.py builds on
    this module, so the files cannot be read while it is being imported)."""

    def __init__(self):
        self._tasks: dict[str, TaskSpec] | None = None

    def _load(self) -> dict[str, TaskSpec]:
        if self._tasks is None:
            from radar_mjx.envs import scene_file

            self._tasks = {tid: scene_file.builtin(tid).tasks[0] for tid in REGISTRY_ORDER}
        return self._tasks

    def __getitem__(self, tid: str) -> TaskSpec:
        return self._load()[tid]

    def __iter__(self):
        return iter(self._load())

    def __len__(self) -> int:
        return len(REGISTRY_ORDER)


TASKS: Mapping[str, TaskSpec] = _Registry()
TASK_IDS: tuple[str, ...] = REGISTRY_ORDER


def get_task(task_id: str) -> TaskSpec:
    """Look up a task by id; the error lists the known ids."""
    try:
        return TASKS[task_id]
    except KeyError:
        raise KeyError(f"unknown task {task_id!r}; known tasks: {', '.join(TASK_IDS)}") from None
