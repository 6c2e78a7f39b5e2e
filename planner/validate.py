"""Semantic checks of a grounding and a plan; each failure is a `Rejection` with a reason.

Nothing here raises on model output: a refused plan makes that world re-plan (the planner
bounds the attempts). Codes (counted per round by the planner):

    unknown_object   an id not in the grounding (or not a segment of the scene)
    duplicate_object the grounding lists one id twice
    unknown_skill    a skill outside envs.tasks.SKILLS
    unknown_task     the plan's task is not one of the candidates offered
    no_feasible_task the model says no candidate is feasible (empty task id, no steps)
    empty_plan       a task but no forward steps
    bad_argument     an argument of the wrong kind (e.g. pick_place into a cube, push a box), or a step
                     on a distractor in an open-proposal scene
    bad_chain        open proposal: the forward chain's preconditions do not follow (envs.compose)
    bad_mask         the relevant-object mask misses the step's object or destination
    no_demos         the library has no demo for a step's skill, or the step names none
    unknown_demo     a demo id not in the library for that skill
    not_lifo         the reverse plan is not the LIFO inverse of the forward plan

The demo library is anything mapping `skill -> demo ids` (`DemoCatalog.from_mapping`); the
affordance library (datasets/) provides it, the planner only needs ids and short notes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from radar_mjx.envs import compose
from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.tasks import INITIAL, LID_SKILLS, SKILLS, Subtask, lifo_reverse
from radar_mjx.planner.schema import Grounding, Plan, Result, Step, segment_index

DEST_KINDS = {  # forward destinations per skill, as the messages name them (reverse steps go to INITIAL)
    "pick_place": ("container", "tray", "fixed flat surface"),
    "push": ("target_pad",),
    "stack": ("cube", "movable flat top"),
}


def dest_ok(skill: str, d: ObjectSpec) -> bool:
    """Can `d` be the forward destination of `skill`? (by affordance: a container region or a
    fixed flat top for pick_place, a push target for push, a movable flat top for stack)."""
    if skill == "pick_place":
        return d.region() is not None or (not d.movable and d.top() is not None)
    if skill == "push":
        return "target" in d.tags
    return d.movable and d.top() is not None


@dataclasses.dataclass(frozen=True)
class DemoRef:
    """One library demo as the planner sees it: id, skill, a one-line note, the shape
    attributes of the objects it was recorded on, the kind of object moved and the kind of
    destination ('initial' = back to the start pose), and the moved object's geometric shape
    descriptor (envs.shapes; () if unknown) -- what demo ranking compares."""

    id: str
    skill: str
    text: str = ""
    shapes: tuple[str, ...] = ()
    obj_kind: str = ""
    dest_kind: str = ""
    descriptor: tuple[float, ...] = ()


@dataclasses.dataclass(frozen=True)
class DemoCatalog:
    """Demo ids per skill, in library order: by_skill {skill: (DemoRef, ...)}."""

    by_skill: Mapping[str, tuple[DemoRef, ...]]

    @staticmethod
    def from_mapping(m: Mapping[str, Sequence[str | DemoRef]]) -> "DemoCatalog":
        """From {skill: [demo id or DemoRef, ...]}; plain ids get empty notes."""
        out = {}
        for skill, demos in m.items():
            out[skill] = tuple(d if isinstance(d, DemoRef) else DemoRef(str(d), skill) for d in demos)
        return DemoCatalog(out)

    def demos(self, skill: str) -> tuple[DemoRef, ...]:
        return tuple(self.by_skill.get(skill, ()))

    def ids(self, skill: str) -> tuple[str, ...]:
        return tuple(d.id for d in self.demos(skill))


def as_catalog(library) -> DemoCatalog | None:
    """None, a DemoCatalog, a {skill: ids or DemoRefs} mapping, or an affordance library
    object whose `list()` gives rows with id, skill, text, obj_shape, obj_kind, dest_kind
    (datasets.library.Library) -> DemoCatalog | None."""
    if library is None or isinstance(library, DemoCatalog):
        return library
    if isinstance(library, Mapping):
        return DemoCatalog.from_mapping(library)
    if callable(getattr(library, "list", None)):
        out: dict[str, list[DemoRef]] = {}
        shape = getattr(library, "shape", lambda _: ())
        for d in library.list():
            out.setdefault(d.skill, []).append(DemoRef(d.id, d.skill, getattr(d, "text", ""),
                                                       (getattr(d, "obj_shape", ""),), getattr(d, "obj_kind", ""),
                                                       getattr(d, "dest_kind", ""), shape(d.id)))
        return DemoCatalog({k: tuple(v) for k, v in out.items()})
    raise TypeError(f"library must be a {{skill: demo ids}} mapping or have .list(), got {type(library).__name__}")


def validate_grounding(g: Grounding, n_segments: int) -> Result[Grounding]:
    """Ids must be segments o1..o{n_segments}, each listed once; names must not be empty."""
    seen = set()
    for i, o in enumerate(g.objects):
        k = segment_index(o.id)
        if not 0 <= k < n_segments:
            return Result.fail("unknown_object", f"objects[{i}].id {o.id!r} is not a segment (o1..o{n_segments})")
        if o.id in seen:
            return Result.fail("duplicate_object", f"objects[{i}].id {o.id!r} is listed twice")
        if not o.name.strip():
            return Result.fail("schema", f"objects[{i}].name is empty")
        seen.add(o.id)
    if not g.objects:
        return Result.fail("schema", "the grounding lists no objects")
    return Result(g)


def check_step(step: Step, where: str, grounding: Grounding, objects: tuple[ObjectSpec, ...],
               library: DemoCatalog | None, *, reverse: bool) -> Result[Step]:
    """Ids, skill, argument kinds, mask and demos of one step. `where` names it ('forward[0]')."""
    ids = set(grounding.ids)
    if step.skill not in SKILLS:
        return Result.fail("unknown_skill", f"{where}.skill {step.skill!r}; known: {', '.join(SKILLS)}")
    if step.obj not in ids:
        return Result.fail("unknown_object", f"{where}.obj {step.obj!r} is not in the grounding {sorted(ids)}")
    o = objects[segment_index(step.obj)]
    kind = o.type_name
    if step.skill in LID_SKILLS:
        if not o.articulated:
            return Result.fail("bad_argument", f"{where}: {step.skill} needs a box with a lid (or another "
                               f"articulated object), {step.obj} is a {kind}")
        if step.dest:
            return Result.fail("bad_argument", f"{where}.dest must be '' for {step.skill}, got {step.dest!r}")
    else:
        if not o.movable:
            return Result.fail("bad_argument", f"{where}: {step.skill} needs a movable object, {step.obj} is a {kind}")
        need = "pushable" if step.skill == "push" else "graspable"
        if o.imported and need not in o.tags:
            return Result.fail("bad_argument", f"{where}: {step.skill} needs a {need} object, {step.obj} "
                               f"({kind}) affords {', '.join(o.tags) or 'nothing'}")
        if step.dest == INITIAL:
            if not reverse:
                return Result.fail("bad_argument", f"{where}.dest '{INITIAL}' only belongs in the reverse plan")
            if step.skill == "stack":
                return Result.fail("bad_argument", f"{where}: stack cannot go to '{INITIAL}' (use pick_place)")
        elif step.dest not in ids:
            return Result.fail("unknown_object", f"{where}.dest {step.dest!r} is not in the grounding {sorted(ids)}")
        elif step.dest == step.obj:
            return Result.fail("bad_argument", f"{where}: obj and dest are the same object {step.obj}")
        else:
            d = objects[segment_index(step.dest)]
            if not dest_ok(step.skill, d):
                return Result.fail("bad_argument", f"{where}: {step.skill} destination must be a "
                                   f"{' or '.join(DEST_KINDS[step.skill])}, {step.dest} is a {d.type_name}")
    for r in step.relevant:
        if r not in ids:
            return Result.fail("unknown_object", f"{where}.relevant {r!r} is not in the grounding {sorted(ids)}")
    need = [step.obj] + ([step.dest] if step.dest in ids else [])
    missing = [n for n in need if n not in step.relevant]
    if missing:
        return Result.fail("bad_mask", f"{where}.relevant {list(step.relevant)} misses {missing}")
    if library is not None:
        known = library.ids(step.skill)
        if not known:
            return Result.fail("no_demos", f"{where}: the library has no demo for skill {step.skill}")
        if not step.demo_ids:
            return Result.fail("no_demos", f"{where}.demo_ids is empty; choose from {list(known)}")
        for d in step.demo_ids:
            if d not in known:
                return Result.fail("unknown_demo", f"{where}.demo_ids {d!r} is not a {step.skill} demo; "
                                   f"known: {list(known)}")
    return Result(step)


def as_subtask(step: Step) -> Subtask:
    """The (skill, obj, dest) triple of a step, over segment ids."""
    return Subtask(step.skill, step.obj, step.dest)


def check_lifo(forward: Sequence[Step], reverse: Sequence[Step]) -> Result[None]:
    """Reverse step j must undo forward step N-j+1 (envs.tasks.lifo_reverse)."""
    want = lifo_reverse(tuple(as_subtask(s) for s in forward))
    if len(reverse) != len(want):
        return Result.fail("not_lifo", f"reverse has {len(reverse)} steps, the LIFO inverse of the "
                           f"{len(forward)}-step forward plan has {len(want)}")
    n = len(forward)
    for j, (got, w) in enumerate(zip(reverse, want)):
        if as_subtask(got) != w:
            need = Step(w.skill, w.obj, w.dest).signature()
            return Result.fail("not_lifo", f"reverse[{j}] is {got.signature()}; undoing forward[{n - 1 - j}] "
                               f"({forward[n - 1 - j].signature()}) needs {need}")
    return Result(None)


def check_chain(plan: Plan, objects: tuple[ObjectSpec, ...]) -> Result[None]:
    """Open proposal: no step on a distractor, and the forward chain is consistent (envs.compose)."""
    names = lambda sid: objects[segment_index(sid)].name if sid not in ("", INITIAL) else sid  # noqa: E731
    for i, s in enumerate(plan.forward):
        for sid in (s.obj, s.dest):
            if sid not in ("", INITIAL) and objects[segment_index(sid)].distractor:
                return Result.fail("bad_argument", f"forward[{i}]: {sid} is a distractor, never part of a task")
    chain = tuple(Subtask(s.skill, names(s.obj), names(s.dest)) for s in plan.forward)
    problem = compose.chain_problem(objects, chain)
    return Result.fail("bad_chain", f"forward: {problem}") if problem else Result(None)


def validate_plan(plan: Plan, grounding: Grounding, objects: tuple[ObjectSpec, ...],
                  candidates: Sequence[str], library: DemoCatalog | None = None,
                  open_tasks: bool = False) -> Result[Plan]:
    """All semantic checks of a plan for one world.

    grounding: the validated grounding the plan was made from. objects: the scene's objects
    (segment k+1 = objects[k]) for argument kinds. candidates: task ids offered to the model.
    library: demo ids per skill, or None to skip demo checks. open_tasks: the scene proposes its own
    tasks, so the plan may be any consistent chain (check_chain), not only one of the candidates.
    """
    if not plan.task.task_id and not plan.forward:
        return Result.fail("no_feasible_task", plan.task.reason or "the model found no feasible candidate")
    if plan.task.task_id not in candidates and not open_tasks:
        return Result.fail("unknown_task",
                           f"task {plan.task.task_id!r} is not a candidate; offered: {list(candidates)}")
    if not plan.forward:
        return Result.fail("empty_plan", f"task {plan.task.task_id} has no forward steps")
    for name, steps in (("forward", plan.forward), ("reverse", plan.reverse)):
        for i, s in enumerate(steps):
            r = check_step(s, f"{name}[{i}]", grounding, objects, library, reverse=name == "reverse")
            if not r.ok:
                return r
    r = check_lifo(plan.forward, plan.reverse)
    if r.ok and open_tasks:
        r = check_chain(plan, objects)
    return r if not r.ok else Result(plan)
