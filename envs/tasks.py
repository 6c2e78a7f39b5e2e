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

from radar_mjx.envs.objects import ObjectSpec

SKILLS = ("pick_place", "push", "stack", "open_lid", "close_lid")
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
    prep = "into" if task.object(s.dest).kind in ("container", "tray") else "onto"
    return f"put the {o} {prep} the {d}"


# --- the ten tasks ------------------------------------------------------------------------

_NEAR = (0.36, 0.50)
_FAR = (0.48, 0.64)
_LEFT = (0.10, 0.28)
_RIGHT = (-0.28, -0.10)


def _container_task(tid: str, title: str, item: ObjectSpec) -> TaskSpec:
    distractors = (ObjectSpec("blue_cup", "cup", "blue", True), ObjectSpec("green_cube", "cube", "green", True))
    return TaskSpec(
        id=tid, title=title, instruction=f"put the {item.label} into the large container",
        objects=(item, ObjectSpec("container", "container", "red")) + distractors,
        placements=(
            Placement("container", x=(0.46, 0.56), y=_LEFT, yaw=(-math.pi / 4, math.pi / 4)),
            Placement(item.name, x=(0.38, 0.60), y=(-0.26, -0.02)),
            Placement("blue_cup", x=(0.36, 0.62), y=(-0.26, 0.02)),
            Placement("green_cube", x=(0.36, 0.62), y=(-0.26, 0.02)),
        ),
        forward=(Subtask("pick_place", item.name, "container"),),
    )


def _box_task(tid: str, title: str, instruction: str, forward, lid_init: float) -> TaskSpec:
    return TaskSpec(
        id=tid, title=title, instruction=instruction,
        objects=(ObjectSpec("box", "box", "brown"),),
        placements=(Placement("box", x=(0.42, 0.52), y=(0.0, 0.14), yaw=(-math.pi / 8, math.pi / 8)),),
        forward=forward, lid_init=lid_init,
    )


def _make_tasks() -> dict[str, TaskSpec]:
    red_cube = ObjectSpec("red_cube", "cube", "red")
    tasks = [
        _container_task("container_cup", "Large Container (Cup)", ObjectSpec("red_cup", "cup", "red")),
        _container_task("container_block", "Large Container (Block)", red_cube),
        _container_task("container_laptop", "Large Container (Laptop)", ObjectSpec("laptop", "laptop", "grey")),
        TaskSpec(
            id="push_block", title="Push Block", instruction="push the red block onto the green target",
            objects=(red_cube, ObjectSpec("target", "target_pad", "green"),
                     ObjectSpec("blue_cube", "cube", "blue", True), ObjectSpec("yellow_cup", "cup", "yellow", True)),
            placements=(
                Placement("red_cube", x=(0.42, 0.56), y=(-0.12, 0.12), yaw=(-math.pi / 4, math.pi / 4)),
                Placement("target", relative_to="red_cube", distance=0.175, direction=(-math.pi, math.pi),
                          yaw=(0.0, 0.0)),
                Placement("blue_cube"), Placement("yellow_cup"),
            ),
            forward=(Subtask("push", "red_cube", "target"),),
            clear_paths=(("red_cube", "target"),),
        ),
        TaskSpec(
            id="stack_block", title="Stack Block", instruction="stack the red block on the blue block",
            objects=(red_cube, ObjectSpec("blue_cube", "cube", "blue"), ObjectSpec("green_cube", "cube", "green", True)),
            placements=(Placement("red_cube", y=(-0.25, 0.0)), Placement("blue_cube", y=(0.0, 0.25)),
                        Placement("green_cube")),
            forward=(Subtask("stack", "red_cube", "blue_cube"),),
        ),
        _box_task("close_box", "Close Box", "close the box", (Subtask("close_lid", "box"),), 2.0),
        _box_task("open_box", "Open Box", "open the box", (Subtask("open_lid", "box"),), 0.0),
        TaskSpec(
            id="laptop_cup_tray", title="Put Laptop & Cup into Tray", instruction="put the laptop and the cup into the tray",
            objects=(ObjectSpec("laptop", "laptop", "grey"), ObjectSpec("red_cup", "cup", "red"),
                     ObjectSpec("tray", "tray", "white")),
            placements=(Placement("tray", x=(0.46, 0.54), y=(0.08, 0.16), yaw=(-math.pi / 10, math.pi / 10)),
                        Placement("laptop", x=(0.38, 0.58), y=(-0.28, -0.12)),
                        Placement("red_cup", x=(0.38, 0.60), y=(-0.28, -0.08))),
            forward=(Subtask("pick_place", "laptop", "tray"), Subtask("pick_place", "red_cup", "tray")),
        ),
        TaskSpec(
            id="push_stack_blocks", title="Push & Stack Blocks",
            instruction="push the red block onto the green target, then stack the blue block on it",
            objects=(red_cube, ObjectSpec("target", "target_pad", "green"), ObjectSpec("blue_cube", "cube", "blue")),
            placements=(
                Placement("red_cube", x=(0.42, 0.56), y=(-0.12, 0.12), yaw=(-math.pi / 4, math.pi / 4)),
                Placement("target", relative_to="red_cube", distance=0.175, direction=(-math.pi, math.pi),
                          yaw=(0.0, 0.0)),
                Placement("blue_cube"),
            ),
            forward=(Subtask("push", "red_cube", "target"), Subtask("stack", "blue_cube", "red_cube")),
            clear_paths=(("red_cube", "target"),),
        ),
        _box_task("close_open_box", "Close then Open Box", "close the box, then open it again",
                  (Subtask("close_lid", "box"), Subtask("open_lid", "box")), 2.0),
    ]
    return {t.id: t for t in tasks}


TASKS: dict[str, TaskSpec] = _make_tasks()
TASK_IDS: tuple[str, ...] = tuple(TASKS)


def get_task(task_id: str) -> TaskSpec:
    """Look up a task by id; the error lists the known ids."""
    try:
        return TASKS[task_id]
    except KeyError:
        raise KeyError(f"unknown task {task_id!r}; known tasks: {', '.join(TASK_IDS)}") from None
