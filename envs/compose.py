"""Task composition from a scene's affordances: which subtasks the objects afford, which chains of
them are consistent, and the runnable TaskSpec of a chain.

A subtask is afforded when its objects carry the tags the skill needs (objects.ObjectSpec.tags):

    pick_place(X, Y)  X graspable; Y has a container region ("in") or is a fixture with a flat top ("on")
    stack(X, Y)       X graspable; Y a movable object with a flat top ("on")
    push(X, T)        X pushable; T a push target ("at")
    open_lid(Z) / close_lid(Z)   Z articulated (the box lid, an imported hinge or drawer)

Distractors are never part of a composed task. A chain (2..MAX_STEPS steps) is consistent when
every step is afforded and its preconditions follow from the steps before it (`chain_problem`):
an object is placed at most once; nothing is placed onto an object that was moved into or onto
something, nor is an object moved once something was put on it; a container takes at most
`capacity` objects; an articulation alternates open and close. The goal of every step is derived
from its relation (tasks.relation: in, on, at, open, closed) and the reverse is the LIFO inverse
(tasks.lifo_reverse), back to the plan-start poses.
"""

from __future__ import annotations

import numpy as np

import dataclasses
import itertools

from radar_mjx.envs.objects import TRAY_INNER_HALF, ObjectSpec, tray_slot
from radar_mjx.envs.tasks import INITIAL, LID_SKILLS, Placement, Subtask, TaskSpec, lifo_reverse, subtask_text

MAX_STEPS = 3
MAX_TASKS = 512          # enumeration cap per scene (chains are enumerated shortest first)
CARRY_CLEAR_M = 0.01     # a carried object's bottom passes this far above its destination's top


def _by_name(objects) -> dict[str, ObjectSpec]:
    return {o.name: o for o in objects}


def capacity(o: ObjectSpec) -> int:
    """Objects a container takes in one chain: the tray's two slots (one laptop, one other), else 1."""
    return 2 if o.kind == "tray" else 1


def step_problem(objects: tuple[ObjectSpec, ...], s: Subtask, *, reverse: bool = False) -> str | None:
    """Why subtask `s` is not afforded by the scene's `objects` (None if it is). `reverse`: a step
    of a reverse plan, which may send an object back to 'initial'."""
    objs = _by_name(objects)
    o = objs.get(s.obj)
    if o is None:
        return f"{s.obj!r} is not an object of the scene"
    if s.skill in LID_SKILLS:
        if not o.articulated:
            return f"{s.skill} needs an articulated object (a lid, door or drawer); {o.name} is a {o.type_name}"
        return None if not s.dest else f"{s.skill} takes no destination, got {s.dest!r}"
    need = "pushable" if s.skill == "push" else "graspable"
    if need not in o.tags:
        return f"{s.skill} needs a {need} object; {o.name} is a {o.type_name} ({', '.join(o.tags) or 'no tags'})"
    if s.dest == INITIAL:
        if not reverse:
            return f"'{INITIAL}' only belongs in a reverse plan"
        return f"stack cannot go to '{INITIAL}' (use pick_place)" if s.skill == "stack" else None
    d = objs.get(s.dest)
    if d is None:
        return f"destination {s.dest!r} is not an object of the scene"
    if d.name == o.name:
        return f"{s.skill} of {o.name} onto itself"
    if s.skill == "push" and "target" not in d.tags:
        return f"push needs a push target as destination; {d.name} is a {d.type_name}"
    if s.skill == "stack" and not (d.movable and d.top() is not None):
        return f"stack needs a movable object with a flat top as destination; {d.name} is a {d.type_name}"
    if s.skill == "pick_place" and d.region() is None and not (not d.movable and d.top() is not None):
        return f"pick_place needs a container or a fixed flat surface as destination; {d.name} is a {d.type_name}"
    return fit_problem(o, d) if s.skill in ("pick_place", "stack") else None


def fit_problem(o: ObjectSpec, d: ObjectSpec) -> str | None:
    """Why graspable `o` cannot be put into or onto `d` for its size (None if it can): carried at the
    experts' SAFE_Z, its bottom must clear d's top by CARRY_CLEAR_M; into a container, its narrow side
    must fit the clear cavity and its long side d's outline (a mug in a flared bowl); into a tray, its
    footprint circle (any yaw) must fit its slot (objects.TRAY_SLOT_X) inside the rim."""
    from radar_mjx.envs.experts import SAFE_Z   # experts imports JAX and MuJoCo; compose stays light to import

    bottom = SAFE_Z - o.grasp_height
    if bottom < d.height + CARRY_CLEAR_M:
        return (f"{o.name} is carried with its bottom {bottom * 100:.1f} cm above the table, not clear of {d.name}'s "
                f"top at {d.height * 100:.1f} cm")
    if d.region() is None:
        return None
    inner, outer, need = np.sort(d.region()[0]), np.sort(d.footprint_half), np.sort(o.footprint_half)
    if need[0] > inner[0] or need[1] > outer[1]:
        return (f"{o.name} ({2 * need[1] * 100:.1f} x {2 * need[0] * 100:.1f} cm) does not fit into {d.name} "
                f"(region {2 * inner[1] * 100:.1f} x {2 * inner[0] * 100:.1f} cm inside "
                f"{2 * outer[1] * 100:.1f} x {2 * outer[0] * 100:.1f} cm)")
    if d.kind == "tray":
        slot, r = tray_slot(o), o.footprint_radius
        if abs(slot) + r > TRAY_INNER_HALF[0] or r > TRAY_INNER_HALF[1]:
            return (f"{o.name} ({2 * r * 100:.1f} cm across, at any yaw) does not fit the tray's slot "
                    f"{slot * 100:+.1f} cm from its centre ({TRAY_INNER_HALF[0] * 100:.0f} cm to the rim)")
    return None


def chain_problem(objects: tuple[ObjectSpec, ...], forward: tuple[Subtask, ...]) -> str | None:
    """Why a forward chain is inconsistent (see the module docstring), naming the step; None if it is not."""
    if not forward:
        return "the chain has no steps"
    objs = _by_name(objects)
    placed, moved, carries, lids = set(), set(), {}, {}
    for i, s in enumerate(forward):
        p = step_problem(objects, s)
        if p is not None:
            return f"step {i} {_sig(s)}: {p}"
        if s.skill in LID_SKILLS:
            want = s.skill == "open_lid"
            if lids.get(s.obj) == want:
                return f"step {i} {_sig(s)}: it is already {'open' if want else 'closed'} after an earlier step"
            lids[s.obj] = want
            continue
        if s.obj in placed:
            return f"step {i} {_sig(s)}: {s.obj} was already placed by an earlier step"
        if carries.get(s.obj):
            return f"step {i} {_sig(s)}: {', '.join(carries[s.obj])} rests on {s.obj}"
        d = objs[s.dest]
        if s.skill in ("stack", "pick_place") and s.dest in moved and d.movable:
            return f"step {i} {_sig(s)}: {s.dest} was itself put into or onto something"
        if s.skill != "push":
            load = carries.setdefault(s.dest, [])
            cap = capacity(d) if d.region() is not None else 1
            if len(load) >= cap:
                return f"step {i} {_sig(s)}: {s.dest} already holds {', '.join(load)}"
            if d.kind == "tray" and objs[s.obj].kind == "laptop" and any(objs[x].kind == "laptop" for x in load):
                return f"step {i} {_sig(s)}: the tray's laptop slot is taken"
            if d.kind == "tray" and objs[s.obj].kind != "laptop" and any(objs[x].kind != "laptop" for x in load):
                return f"step {i} {_sig(s)}: the tray's second slot is taken"
            load.append(s.obj)
            moved.add(s.obj)
        placed.add(s.obj)
    return None


def _sig(s: Subtask) -> str:
    return f"{s.skill}({s.obj}{', ' + s.dest if s.dest else ''})"


def afforded(objects: tuple[ObjectSpec, ...]) -> tuple[Subtask, ...]:
    """Every forward subtask the non-distractor objects afford, in object order."""
    task_objs = [o for o in objects if not o.distractor]
    out = []
    for o in task_objs:
        if o.articulated:
            out += [Subtask("open_lid", o.name), Subtask("close_lid", o.name)]
        for skill in ("pick_place", "stack", "push"):
            for d in task_objs:
                s = Subtask(skill, o.name, d.name)
                if step_problem(objects, s) is None:
                    out.append(s)
    return tuple(out)


def goal_table(objects: tuple[ObjectSpec, ...]) -> tuple[Subtask, ...]:
    """Every goal a composed task over `objects` can have: the afforded subtasks and their inverses
    (the hold counter of a factory group evaluates each of them every control step)."""
    fwd = afforded(objects)
    inv = []
    for s in fwd:
        for r in lifo_reverse((s,)):
            if r not in inv and r not in fwd:
                inv.append(r)
    return fwd + tuple(inv)


def chain_id(forward: tuple[Subtask, ...]) -> str:
    """Canonical task id of a chain, e.g. 'pick_place.red_cup.tray+stack.red_cube.blue_cube'."""
    return "+".join(".".join(x for x in (s.skill, s.obj, s.dest) if x) for s in forward)


def chain_task(base: TaskSpec, forward: tuple[Subtask, ...]) -> TaskSpec:
    """The runnable TaskSpec of a chain over `base`'s scene (objects, placements, spawn rules):
    canonical id, instruction text from the steps, LIFO reverse (TaskSpec.reverse)."""
    t = TaskSpec(id=chain_id(forward), title="", instruction="", objects=base.objects, placements=base.placements,
                 forward=tuple(forward), lid_init=base.lid_init, spawn_gap=base.spawn_gap,
                 clear_paths=base.clear_paths, joint_init=base.joint_init, proposed=True)
    text = ", then ".join(subtask_text(t, s) for s in forward)
    return dataclasses.replace(t, title=text, instruction=text)


def compose(base: TaskSpec, max_steps: int = 2, limit: int = MAX_TASKS) -> tuple[TaskSpec, ...]:
    """Consistent chains of 1..max_steps afforded subtasks over `base`'s objects, shortest first
    (then in `afforded` order), at most `limit`: the scene's open task proposals."""
    if not 1 <= max_steps <= MAX_STEPS:
        raise ValueError(f"max_steps must be in 1..{MAX_STEPS}, got {max_steps}")
    steps = afforded(base.objects)
    out = []
    for n in range(1, max_steps + 1):
        for chain in itertools.product(steps, repeat=n):
            if chain_problem(base.objects, chain) is None:
                out.append(chain_task(base, chain))
                if len(out) >= limit:
                    return tuple(out)
    return tuple(out)


def scene_base(id: str, objects: tuple[ObjectSpec, ...], placements: tuple[Placement, ...], **spawn) -> TaskSpec:
    """A task-less TaskSpec of a scene (objects and spawn rules, no steps): what proposals build on."""
    return TaskSpec(id=id, title=id, instruction="", objects=objects, placements=placements, forward=(), **spawn)
