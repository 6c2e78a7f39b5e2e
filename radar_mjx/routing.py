"""Routing one task group's share of a host round: a pure function from the round's events and the
group's state to what must be done, as typed records. The factory applies them (factory.py).

    result = route(events, state)          # RoundEvents, GroupState (read, never written)
    -> RouteResult: fsm + streaks (new arrays), Store / Discard / Replan / BeginSubtask records, a
       Respawn, chain outcomes (planner statistics), RunCounters and label-quality deltas, and the
       updates of the host book (recordings in progress, parked forwards, plans, forward starts)

The FSM's part runs in one jitted call on the host's CPU device (fsm.route_step: the transition,
the chains that ended, the failure streaks, the respawn rules, and the compaction of the worlds
with an event into fixed-size index arrays); the rest reads only those worlds, in order:

  1. verdicts: each recording's per-subtask Verdict and held predicate, label-quality counts;
  2. plans: accepted plans set the chain lengths, rejected ones count towards a respawn;
  3. per event world: chain outcomes; D stores the parked forward and the reverse, E the forward
     only (fsm.path_end), a discarded forward is dropped; B -> C parks the forward; back in A a
     world re-plans; respawns (fsm.respawn_causes); a new subtask begins (its Span, the homing
     decision before a forward that starts away from home, a new recording at a chain's start).

A group with no event (no verdict, no plan, no blow-up) returns an empty result at once: the
transition would move no world and no respawn rule can fire.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from radar_mjx import fsm as fsm_lib
from radar_mjx.carry import NO_CHUNK, Carry, GroupState
from radar_mjx.envs import predicates, scene as scene_lib
from radar_mjx.planner.rounds import PlanOutcome, ResolvedPlan, ResolvedStep
from radar_mjx.planner.vqa import VqaOutcome
from radar_mjx.records import Parked, Pending, RunCounters, Span, Verdict
from radar_mjx.chunk import H
from radar_mjx.task_group import HOME_TOL_RAD, SubtaskIds, subtask_ids

CELLS = ("tp", "fp", "fn", "tn", "no_verdict")   # label quality: a verdict against the held predicate


@dataclasses.dataclass(frozen=True)
class RoundEvents:
    """One group's share of a host round. verdict_rows [n] / verdicts: the judged worlds (rows of
    the group) and their VQA outcomes; plan_rows [m] / plans: the worlds in A and their plan
    outcomes; blow [W] bool: physics failures seen this round; seen: the carry of the tick the
    round is about (hold counters, step counts, commands and read-outs are read at event rows)."""

    verdict_rows: np.ndarray
    verdicts: tuple[VqaOutcome, ...]
    plan_rows: np.ndarray
    plans: tuple[PlanOutcome, ...]
    blow: np.ndarray
    seen: Carry

    @property
    def empty(self) -> bool:
        return not len(self.verdict_rows) and not len(self.plan_rows) and not self.blow.any()


@dataclasses.dataclass(frozen=True)
class Store:
    """Write world's finished recording, chunks [pending.start_chunk, end_chunk) of its buffer."""

    world: int
    pending: Pending
    end_chunk: int


@dataclasses.dataclass(frozen=True)
class Discard:
    """A recording of world that is dropped (reason: 'forward', a failed or unjudged forward)."""

    world: int
    reason: str


@dataclasses.dataclass(frozen=True)
class Replan:
    """World is (back) in A and asks for a plan next round. cause: plan_rejected, forward_failed,
    reverse_failed, vlm_no_verdict or physics_blowup."""

    world: int
    cause: str


@dataclasses.dataclass(frozen=True)
class Respawn:
    """Fresh seeded scenes for worlds rows [n] (ascending), the arm at home; causes: count by
    fsm.RESPAWN_CAUSES."""

    rows: np.ndarray
    causes: dict


@dataclasses.dataclass(frozen=True)
class BeginSubtask:
    """World begins `step` at the next tick. kind: forward | reverse; ids: its object, destination,
    goal index and cloud mask (task_group.subtask_ids); homing: a homing motion comes first (a
    forward plan that starts away from home); new_forward: the step is a forward plan's first."""

    world: int
    step: ResolvedStep
    kind: str
    ids: SubtaskIds
    homing: bool
    new_forward: bool


@dataclasses.dataclass(frozen=True)
class ChainOutcome:
    """A forward or reverse chain ended (the planner's success statistics). task_id: the plan's."""

    world: int
    task_id: str
    kind: str
    success: bool


@dataclasses.dataclass
class RouteResult:
    """What one round means for one group (see the module docstring). fsm, streaks: the new
    arrays. consumed [n]: rows whose verdict was read (their `ended` flag clears). The records, in
    world order: stores, discards, replans, begins, outcomes; respawn (or None). counters: this
    round's RunCounters; confusion: {forward|reverse: {cell: count}} of its verdicts. pending /
    parked / plans / forward_start: world -> new value (None: cleared) for the worlds they name."""

    fsm: fsm_lib.FsmState
    streaks: fsm_lib.Streaks
    consumed: np.ndarray
    stores: list[Store] = dataclasses.field(default_factory=list)
    discards: list[Discard] = dataclasses.field(default_factory=list)
    replans: list[Replan] = dataclasses.field(default_factory=list)
    respawn: Respawn | None = None
    begins: list[BeginSubtask] = dataclasses.field(default_factory=list)
    outcomes: list[ChainOutcome] = dataclasses.field(default_factory=list)
    counters: RunCounters = dataclasses.field(default_factory=RunCounters)
    confusion: dict = dataclasses.field(default_factory=dict)
    pending: dict = dataclasses.field(default_factory=dict)
    parked: dict = dataclasses.field(default_factory=dict)
    plans: dict = dataclasses.field(default_factory=dict)
    forward_start: dict = dataclasses.field(default_factory=dict)


def route(events: RoundEvents, state: GroupState) -> RouteResult:
    """Route one round of one group (pure: `state` is read, never written; see the module docstring)."""
    if events.empty:
        return RouteResult(fsm=state.fsm, streaks=state.streaks, consumed=np.zeros(0, np.int64))
    w = len(events.blow)
    book = _Book(state)
    confusion = _judge(events, book)
    inputs = _inputs(events, state, book, w)
    fsm, streaks, routed = fsm_lib.route_step(state.fsm, state.streaks, inputs)
    r = _read(routed)
    reads = None   # commands and object positions of the tick routed: read once, where a subtask begins
    chunk_now = state.routed_chunk   # a recording that ends now ends before this chunk (not the tick in flight)
    out = RouteResult(fsm=fsm, streaks=streaks, consumed=np.asarray(events.verdict_rows, np.int64), confusion=confusion,
                      pending=book.pending, parked=book.parked, plans=book.plans, forward_start=book.forward_start)
    for j, wi in enumerate(r["rows"].tolist()):
        fl = int(r["flags"][j])
        ph, ph0 = int(r["phase"][j]), int(r["phase_before"][j])
        if fl & (fsm_lib.F_FORWARD_END | fsm_lib.F_REVERSE_END):
            plan = book.plan(wi)
            out.outcomes.append(ChainOutcome(wi, plan.task_id if plan is not None else state.static.task_id,
                                             "forward" if fl & fsm_lib.F_FORWARD_END else "reverse",
                                             bool(fl & fsm_lib.F_SUCCESS)))
        _storage(wi, fl, book, out, chunk_now)
        if ph == fsm_lib.A_PLAN:
            book.forward_start[wi] = NO_CHUNK   # back in A: no plan start
        if fl & fsm_lib.F_PARK:
            book.parked[wi] = Parked(book.get(wi), chunk_now)
            book.pending[wi] = None
        if fl & fsm_lib.F_TO_A:
            out.replans.append(Replan(wi, _replan_cause(fl, ph0, events.blow[wi])))
        if fl & fsm_lib.F_BEGIN:
            seen = events.seen
            reads = reads or tuple(np.asarray(a) for a in (seen.q_cmd, seen.ro.obj_pos, seen.init_ro.obj_pos))
            ref = reads[1] if ph == fsm_lib.B_FORWARD else reads[2]   # 'back to initial' goals: the plan start
            out.begins.append(_begin(wi, ph, ph0, int(r["subtask"][j]), int(r["loop"][j]), book, state,
                                     reads[0][wi], ref[wi]))
    resp = r["rows"][(r["flags"] & fsm_lib.F_RESPAWN) != 0]
    if len(resp):
        out.respawn = Respawn(rows=resp, causes={k: int(n) for k, n in zip(fsm_lib.RESPAWN_CAUSES, r["respawns"])})
        out.counters.respawns += len(resp)
        for k, n in out.respawn.causes.items():
            out.counters.respawn_causes[k] += n
    return out


class _Book:
    """Copy-on-write view of a group's host book for one round: updates are kept apart, reads see them."""

    def __init__(self, state: GroupState):
        self.state = state
        self.pending: dict[int, Pending | None] = {}
        self.parked: dict[int, Parked | None] = {}
        self.plans: dict[int, ResolvedPlan] = {}
        self.forward_start: dict[int, int] = {}

    def get(self, wi: int) -> Pending | None:
        return self.pending[wi] if wi in self.pending else self.state.pending[wi]

    def get_parked(self, wi: int) -> Parked | None:
        return self.parked[wi] if wi in self.parked else self.state.fwd_done.get(wi)

    def plan(self, wi: int) -> ResolvedPlan | None:
        return self.plans[wi] if wi in self.plans else self.state.plans[wi]


def _judge(events: RoundEvents, book: _Book) -> dict:
    """Verdicts: each judged recording gets its Verdict and held predicate (its open span closes);
    returns the label-quality counts {forward|reverse: {cell: n}}, phases in order of first verdict."""
    rows = np.asarray(events.verdict_rows, np.int64)
    if not len(rows):
        return {}
    seen = events.seen
    truth = np.asarray(seen.hold)[rows] >= predicates.HOLD_STEPS
    nsub = np.asarray(seen.nsub)[rows]
    phase = np.asarray(book.state.fsm.phase)[rows]
    verdict = np.array([bool(v.verdict) for v in events.verdicts], bool)
    got = np.array([bool(v.received) for v in events.verdicts], bool)
    wrong = (verdict != truth).astype(int)
    cell = np.where(~got, 4, np.where(verdict, wrong, 3 - wrong))   # index into CELLS: tp fp | fn tn
    confusion: dict = {}
    for name in dict.fromkeys("forward" if p == fsm_lib.B_FORWARD else "reverse" for p in phase.tolist()):
        mine = (phase == fsm_lib.B_FORWARD) == (name == "forward")
        confusion[name] = {c: int(np.sum(mine & (cell == i))) for i, c in enumerate(CELLS)}
    for j, (wi, v) in enumerate(zip(rows.tolist(), events.verdicts)):
        p = book.get(wi)
        if p is not None:
            book.pending[wi] = p.judged(Verdict(v.question, v.answer, bool(v.verdict), bool(v.received)),
                                        bool(truth[j]), int(nsub[j]))
    return confusion


def _inputs(events: RoundEvents, state: GroupState, book: _Book, w: int) -> fsm_lib.RoundInputs:
    """The round's news as [W] arrays for fsm.route_step (accepted plans go into the book)."""
    z = lambda dt=bool: np.zeros(w, dt)  # noqa: E731
    done, ok, got, ready, rejected, nf, nr = z(), z(), z(), z(), z(), z(np.int32), z(np.int32)
    rows = np.asarray(events.verdict_rows, np.int64)
    done[rows] = True
    ok[rows] = [bool(v.verdict) for v in events.verdicts]
    got[rows] = [bool(v.received) for v in events.verdicts]
    for wi, o in zip(np.asarray(events.plan_rows).tolist(), events.plans):
        if o.ok and o.plan is not None:
            ready[wi] = True
            book.plans[wi] = o.plan
            nf[wi], nr[wi] = len(o.plan.forward), len(o.plan.reverse)
        else:
            rejected[wi] = True
    return fsm_lib.RoundInputs(plan_ready=ready, plan_rejected=rejected, n_forward=nf, n_reverse=nr,
                               subtask_done=done, verdict=ok, verdict_received=got, blowup=np.asarray(events.blow))


def _read(routed: fsm_lib.Routed) -> dict:
    """The first n entries of every Routed field, as numpy (the event worlds only)."""
    n = int(routed.n)
    out = {f.name: np.asarray(getattr(routed, f.name))[:n] for f in dataclasses.fields(routed)
           if f.name not in ("n", "respawns")}
    out["respawns"] = np.asarray(routed.respawns)
    return out


def _storage(wi: int, fl: int, book: _Book, out: RouteResult, chunk_now: int) -> None:
    """D / E storage and discards of world wi's events (a finished forward is parked until its
    reverse decides D or E)."""
    dual = bool(fl & fsm_lib.F_STORE_REVERSE)
    if fl & fsm_lib.F_STORE_FORWARD:
        parked = book.get_parked(wi)
        if parked is not None:
            book.parked[wi] = None
            out.stores.append(Store(wi, parked.pending.ended(fsm_lib.path_end("forward", dual=dual)),
                                    parked.end_chunk))
    p = book.get(wi)
    if dual and p is not None and p.kind == "reverse":
        out.stores.append(Store(wi, p.ended(fsm_lib.path_end("reverse", dual=True)), chunk_now))
        book.pending[wi] = None
    if fl & fsm_lib.F_STORE_FORWARD and not dual:
        out.counters.E += 1
        book.pending[wi] = None
    if fl & fsm_lib.F_STORE_FORWARD and dual:
        out.counters.D += 1
    if fl & fsm_lib.F_DISCARD:
        out.counters.discarded_forward += 1
        out.discards.append(Discard(wi, "forward"))
        book.pending[wi] = None
        book.parked[wi] = None


def _replan_cause(fl: int, phase_before: int, blow: bool) -> str:
    """Why a world is (back) in A: fsm.CAUSES' name for it."""
    if blow:
        return "physics_blowup"
    if not fl & fsm_lib.F_JUDGED:
        return "plan_rejected"
    if not fl & fsm_lib.F_RECEIVED:
        return "vlm_no_verdict"
    return "forward_failed" if phase_before == fsm_lib.B_FORWARD else "reverse_failed"


def _begin(wi: int, phase: int, phase_before: int, sub: int, loop: int, book: _Book, state: GroupState,
           q_now: np.ndarray, ref: np.ndarray) -> BeginSubtask:
    """World wi begins subtask `sub` of its plan's chain: a new recording at a chain's start, the
    subtask's span and mask in it, the homing decision."""
    plan = book.plan(wi)
    kind = "forward" if phase == fsm_lib.B_FORWARD else "reverse"
    step = (plan.forward if kind == "forward" else plan.reverse)[sub]
    homing = new_forward = False
    p = book.get(wi)
    if sub == 0:
        if kind == "forward":
            new_forward = True
            # A forward plan that starts where the last one (or its reverse) left the arm first goes
            # home: from a pose next to a just-released object the executor's first target can sweep
            # the hand through it (loop forwards, CPU: 0.85 -> 1.00 on container_block, 0.84 -> 0.95
            # on container_laptop with homing).
            homing = bool(np.max(np.abs(q_now - np.asarray(scene_lib.Q_HOME))) > HOME_TOL_RAD)
        p = Pending(kind=kind, start_chunk=state.chunk,
                    fsm_path=tuple(fsm_lib.path_begin(kind, from_plan=phase_before == fsm_lib.A_PLAN)),
                    loop=loop, plan_ref=ref.tolist(), task_id=plan.task_id)
    st = state.static
    ids = subtask_ids(st.object_names, st.plan_steps, step.subtask, tuple(step.mask), st.mask_objects)
    gs = st.plan_steps[ids.goal]
    span = Span(goal_index=ids.goal, skill=gs.skill, obj=gs.obj, dest=gs.dest, start_step=(state.chunk - p.start_chunk) * H)
    book.pending[wi] = p.begun(span, step.text, step.subtask.skill, ids.mask)
    return BeginSubtask(world=wi, step=step, kind=kind, ids=ids, homing=homing, new_forward=new_forward)

