"""`scene-oracle`: the embedded default backend. It answers every stage from simulator state,
as JSON text that goes through the same parsing and validation as a model's replies.

    ground       objects of the scene with their shape, lid state and support (on what each rests)
    plan         the first feasible candidate (its first goal does not hold yet; for a task composed
                 from a scene's affordances, no step on an untouched object holds yet), decomposed
                 by the task grammar: task.forward, its LIFO reverse, mask = object + destination
                 (distractors excluded), demos ranked by motion then object shape (descriptor)
    vqa_question the phrase table of vqa.question_for
    vqa_answer   natural-language text from the ground-truth predicates (predicates.plan_holds)
    decode       a leading yes/no of the answer read back as 'true'/'false'

Optional error rates study how a noisy VLM corrupts data: `false_positive` = P(verdict true |
goal does not hold), `false_negative` = P(verdict false | goal holds) (both applied to the
answer, so the verdict follows), `wrong_object` = P(a forward step acts on another grounded
object than the grammar's; the reverse still undoes the corrupted forward, so some such plans
pass validation and some are refused). Every stage draws from one seeded numpy Generator in
request order, the same number of draws whatever the rates, so runs that differ only in a
rate corrupt the same worlds.

Predicates run once per (scene, subtask) group over a stacked [G, ...] Readout, in one jitted call,
not per world; a reply (a grounding, a plan, an answer, a decoding) is built once per distinct
content and shared by every world it answers, so a round's host time follows the number of
distinct answers, not of worlds.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Sequence

import jax
import numpy as np

from radar_mjx.envs import predicates, shapes
from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.predicates import Readout
from radar_mjx.envs.tasks import INITIAL, TASKS, Subtask, TaskSpec, dest_kind, lifo_reverse, subtask_text
from radar_mjx.planner import schema, vqa
from radar_mjx.planner.backend import (AnswerRequest, DecodeRequest, GroundRequest, PlanRequest, QuestionRequest,
                                       Reply, register_backend)
from radar_mjx.planner.schema import GroundedObject, Grounding, Plan, Step, TaskProposal, segment_id
from radar_mjx.planner.validate import DemoCatalog
from radar_mjx.planner.worlds import stack_of


@dataclasses.dataclass(frozen=True)
class OracleConfig:
    """seed: of the error Generator. false_positive, false_negative: verdict error rates.
    wrong_object: per forward step, probability of acting on another grounded object."""

    seed: int = 0
    false_positive: float = 0.0
    false_negative: float = 0.0
    wrong_object: float = 0.0

    def __post_init__(self):
        for f in ("false_positive", "false_negative", "wrong_object"):
            v = getattr(self, f)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{f} must be a probability in [0, 1], got {v}")


@functools.lru_cache(maxsize=64)
def scene_spec(objects: tuple[ObjectSpec, ...]) -> TaskSpec:
    """A task-less TaskSpec over a scene's objects (for object labels and predicate calls)."""
    return TaskSpec(id="scene", title="scene", instruction="", objects=objects, placements=(), forward=())


def _groups(keys: Sequence) -> dict:
    out: dict = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return out


HOLDS_ROWS = 64   # the smallest batch of a predicate call; larger groups round up to a power of two


_HOLDS_FNS: dict = {}   # (scene objects, subtask) -> jitted predicate


def _holds_fn(info, sub: Subtask):
    """predicates.subtask_holds of one (scene, subtask), jitted: one compile per batch size."""
    key = (info.objects, sub)
    if key not in _HOLDS_FNS:
        spec = scene_spec(info.objects)
        _HOLDS_FNS[key] = jax.jit(lambda ro, init: predicates.subtask_holds(spec, info, sub, ro, init))
    return _HOLDS_FNS[key]


def _holds(info, sub: Subtask, ro: Readout, init: Readout) -> np.ndarray:
    """[G] bool: subtask goal holds, batched over a stacked group (numpy Readouts [G, ...]) in one
    jitted call on the host's CPU device, the group padded (repeats of its last world) to
    max(HOLDS_ROWS, the next power of two): a few compiled shapes per (scene, subtask), whatever the
    group size."""
    g = len(ro.finger)
    n = max(HOLDS_ROWS, 1 << max(0, g - 1).bit_length())
    rows = np.minimum(np.arange(n), g - 1)
    part = lambda r: jax.tree.map(lambda a: np.asarray(a)[rows], r)  # noqa: E731
    # On the host's CPU device: on an accelerator the call would wait behind the factory's tick in its queue.
    with jax.default_device(jax.devices("cpu")[0]):
        h = np.asarray(_holds_fn(info, sub)(part(ro), part(init)), bool)
    return np.broadcast_to(h, (n,))[:g]


def truth(checks: Sequence) -> tuple[np.ndarray, list[list[bool]]]:
    """Ground truth of n VqaChecks' goals (predicates.plan_holds), batched per (scene, goal).

    Returns (holds [n] bool, per-world list of the truth of each of
    predicates.final_subtasks(goal), in order).
    """
    n = len(checks)
    per: list[list[bool]] = [[] for _ in range(n)]
    for (objects, goal), idx in _groups([(c.info.objects, c.goal) for c in checks]).items():
        info = checks[idx[0]].info
        group = [checks[i] for i in idx]
        ro, init = stack_of(group), stack_of(group, "init", "init_batch")
        for s in predicates.final_subtasks(goal):
            h = _holds(info, s, ro, init)
            for j, i in enumerate(idx):
                per[i].append(bool(h[j]))
    return np.array([all(p) for p in per], bool), per


def oracle_truth(checks) -> np.ndarray:
    """[n] bool: does each VqaCheck's goal hold (the scene-oracle's ground truth)?"""
    return truth(checks)[0]


def rank_demos(library: DemoCatalog | None, skill: str, obj: ObjectSpec, dest_kind: str) -> tuple[str, ...]:
    """Library demos of `skill`, best first: by the motion (same destination kind, 'initial'
    for a return to the start pose), then by the geometry of the object moved (shape descriptor
    distance, envs.shapes; demos within SAME_SHAPE tie; without descriptors: the same object kind
    or shape), then library order."""
    if library is None:
        return ()
    demos = library.demos(skill)
    want = shapes.object_descriptor(obj) if any(d.descriptor for d in demos) else ()

    def key(i: int):
        d = demos[i]
        if want and d.descriptor:
            dist = shapes.distance(want, d.descriptor)
            geo = (dist >= shapes.SAME_SHAPE, dist if dist >= shapes.SAME_SHAPE else 0.0)
        else:
            geo = (not (d.obj_kind == obj.kind or obj.shape in d.shapes), 0.0)
        return (-(d.dest_kind == dest_kind),) + geo + (i,)

    return tuple(demos[i].id for i in sorted(range(len(demos)), key=key))


def feasible(info, task: TaskSpec, ro: Readout, holds) -> np.ndarray:
    """[G] bool: can `task` start now? Its first goal must not hold yet; a composed task's (envs.compose)
    every step on an object no earlier step touched must not hold either. `holds(sub)` -> [G] bool."""
    ok = ~holds(task.forward[0])
    if task.proposed:
        touched = {task.forward[0].obj}
        for s in task.forward[1:]:
            if s.obj not in touched:
                ok &= ~holds(s)
            touched.add(s.obj)
    return ok


def support_skill(o: ObjectSpec) -> str | None:
    """The skill whose goal says that something rests in / on `o` (grounding's 'on'), or None:
    pick_place for a container or a fixed flat top, push for a push target, stack for a movable flat
    top."""
    if o.region() is not None or (not o.movable and o.top() is not None):
        return "pick_place"
    if "target" in o.tags:
        return "push"
    if o.movable and o.top() is not None and (o.kind == "cube" or o.imported):
        return "stack"
    return None


def articulation_kind(o: ObjectSpec) -> str:
    """Grounding's articulation of an articulated object: hinged_lid, or drawer for a slide joint."""
    if o.imported and o.entry.articulation.kind == "slide":
        return "drawer"
    return "hinged_lid"


@register_backend("scene-oracle")
class SceneOracle:
    """Embedded backend answering from simulator state (see module docstring)."""

    name = "scene-oracle"
    needs_images = False

    def __init__(self, config: OracleConfig | None = None, **kwargs):
        if config is not None and kwargs:
            raise ValueError("pass either config= or keyword rates, not both")
        self.config = config or OracleConfig(**kwargs)
        self.rng = np.random.default_rng(self.config.seed)

    # --- stage 1: grounding ------------------------------------------------------------------

    async def ground(self, reqs: Sequence[GroundRequest]) -> list[Reply]:
        out: list[Reply | None] = [None] * len(reqs)
        for objects, idx in _groups([r.world.info.objects for r in reqs]).items():
            info = reqs[idx[0]].world.info
            ro = stack_of([reqs[i].world for i in idx])
            on = np.full((len(idx), len(objects)), "table", dtype=object)
            for a, oa in enumerate(objects):
                if not oa.movable:
                    continue
                for b, ob in enumerate(objects):
                    if a == b:
                        continue
                    skill = support_skill(ob)
                    if skill is None:
                        continue
                    h = _holds(info, Subtask(skill, oa.name, ob.name), ro, ro)
                    on[h, a] = segment_id(b)
                centre = ro.obj_pos[:, a] + np.array([0.0, 0.0, 0.02])
                held = (ro.finger <= predicates.OPEN_FINGERS) & (
                    np.linalg.norm(centre - ro.tcp_pos, axis=-1) < predicates.FREE_HAND_DIST)
                on[held, a] = "gripper"
            state = np.full((len(idx), len(objects)), "n/a", dtype=object)
            art = ["none"] * len(objects)
            for k, o in enumerate(objects):
                if o.articulated:
                    lid = np.asarray(ro.lid)[:, k]
                    closed = np.asarray(predicates.articulation_holds(o, lid, False), bool)
                    opened = np.asarray(predicates.articulation_holds(o, lid, True), bool)
                    state[:, k] = np.where(closed, "closed", np.where(opened, "open", "ajar"))
                    art[k] = articulation_kind(o)
            replies: dict[tuple, Reply] = {}   # identical groundings are answered once
            for j, i in enumerate(idx):
                key = tuple(on[j]) + tuple(state[j])
                if key not in replies:
                    objs = [GroundedObject(segment_id(k), o.label, o.shape, art[k], str(state[j, k]), str(on[j, k]))
                            for k, o in enumerate(objects)]
                    replies[key] = Reply(schema.to_json(Grounding(tuple(objs))))
                out[i] = replies[key]
        return out

    # --- stage 2: task choice + decomposition ------------------------------------------------

    async def plan(self, reqs: Sequence[PlanRequest]) -> list[Reply]:
        n = len(reqs)
        feasibility: list[dict[str, bool]] = [dict() for _ in range(n)]
        for (objects, _), idx in _groups([(r.world.info.objects, id(r.world.registry)) for r in reqs]).items():
            info = reqs[idx[0]].world.info
            registry = reqs[idx[0]].world.registry or TASKS
            ro = stack_of([reqs[i].world for i in idx])
            cache: dict[Subtask, np.ndarray] = {}

            def holds(sub: Subtask) -> np.ndarray:
                if sub not in cache:
                    cache[sub] = _holds(info, sub, ro, ro)
                return cache[sub]

            for tid in sorted({c.task_id for i in idx for c in reqs[i].candidates}):
                ok = feasible(info, registry[tid], ro, holds)
                for j, i in enumerate(idx):
                    feasibility[i][tid] = bool(ok[j])
        out = []
        plans: dict[tuple, Reply] = {}   # identical plans (scene, task, forward, library) are written once
        for i, r in enumerate(reqs):
            # Fixed draws per world whatever the rates: one uniform + one index per step (max 2 steps).
            u = self.rng.random(2)
            pick = self.rng.integers(1 << 30, size=2)
            choice = next((c for c in r.candidates if feasibility[i].get(c.task_id)), None)
            if choice is None:
                plan = Plan(TaskProposal("", "", "every candidate's goal already holds"), (), ())
                out.append(Reply(schema.to_json(plan)))
                continue
            task = (r.world.registry or TASKS)[choice.task_id]
            forward = self._forward(r, task, u, pick)
            key = (id(r.world.info), id(r.world.registry), task.id, forward, id(r.library))
            if key not in plans:
                plans[key] = Reply(schema.to_json(self._decompose(r, task, forward)))
            out.append(plans[key])
        return out

    def _forward(self, r: PlanRequest, task: TaskSpec, u: np.ndarray, pick: np.ndarray) -> tuple[Subtask, ...]:
        """The task's forward chain for one world, a step's object swapped with probability wrong_object."""
        info = r.world.info
        sid = {o.name: segment_id(k) for k, o in enumerate(info.objects)}
        grounded = [o.id for o in r.grounding.objects]
        names = {segment_id(k): o.name for k, o in enumerate(info.objects)}
        forward = []
        for j, s in enumerate(task.forward):
            obj = s.obj
            if j < len(u) and u[j] < self.config.wrong_object:
                others = [g for g in grounded if g != sid[s.obj] and g in names]
                if others:
                    obj = names[others[int(pick[j]) % len(others)]]
            forward.append(Subtask(s.skill, obj, s.dest))
        return tuple(forward)

    def _decompose(self, r: PlanRequest, task: TaskSpec, forward: tuple[Subtask, ...]) -> Plan:
        info = r.world.info
        spec = scene_spec(info.objects)
        sid = {o.name: segment_id(k) for k, o in enumerate(info.objects)}

        def step(s: Subtask) -> Step:
            rel = (sid[s.obj],) + ((sid[s.dest],) if s.dest and s.dest != INITIAL else ())
            demos = rank_demos(r.library, s.skill, info.objects[info.object_index(s.obj)],
                               dest_kind(info.objects, s) if s.dest in sid else INITIAL)
            return Step(s.skill, sid[s.obj], sid.get(s.dest, s.dest), demos, rel, subtask_text(spec, s))

        reason = "the highest-ranked candidate whose goal does not hold yet"
        return Plan(TaskProposal(task.id, task.instruction, reason),
                    tuple(step(s) for s in forward), tuple(step(s) for s in lifo_reverse(tuple(forward))))

    # --- stage 3-5: success check ------------------------------------------------------------

    async def vqa_question(self, reqs: Sequence[QuestionRequest]) -> list[Reply]:
        return [Reply(json.dumps({"question": vqa.question_for(r.check.info, r.check.goal)})) for r in reqs]

    async def vqa_answer(self, reqs: Sequence[AnswerRequest]) -> list[Reply]:
        checks = [r.check for r in reqs]
        ok, per = truth(checks)
        u = self.rng.random(len(reqs))
        cfg = self.config
        claim = np.where(ok, u >= cfg.false_negative, u < cfg.false_positive)
        answers: dict[tuple, Reply] = {}   # identical answers are written once
        out = []
        for i, c in enumerate(checks):
            key = (id(c.info), c.goal, tuple(per[i]), bool(claim[i]))
            if key not in answers:
                answers[key] = Reply(json.dumps({"answer": vqa.answer_for(c.info, predicates.final_subtasks(c.goal),
                                                                          per[i], bool(claim[i]))}))
            out.append(answers[key])
        return out

    async def decode(self, reqs: Sequence[DecodeRequest]) -> list[Reply]:
        words: dict[str, Reply] = {}   # one reading per distinct answer
        out = []
        for r in reqs:
            if r.answer not in words:
                word = vqa.read_answer(r.answer)
                words[r.answer] = Reply(json.dumps({"verdict": word}) if word in schema.VERDICTS else word)
            out.append(words[r.answer])
        return out

    async def aclose(self) -> None:
        return None
