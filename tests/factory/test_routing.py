"""routing.route without a factory: a round's events and a group's state in, typed records out.

Each test builds a small GroupState by hand (FSM arrays, the host book) and a RoundEvents with the
read-outs routing reads, and checks the records: D and E storage, discards, respawns after a
failure streak, re-planning on a rejected plan, and nothing at all for a group without events.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np

from radar_mjx import fsm as F
from radar_mjx import routing
from radar_mjx.carry import GroupState, GroupStatic
from radar_mjx.envs import predicates, scene as scene_lib, tasks
from radar_mjx.planner.rounds import PlanOutcome, ResolvedPlan, ResolvedStep
from radar_mjx.planner.vqa import VqaOutcome
from radar_mjx.records import Parked, Pending, Span, Verdict
from radar_mjx.task_group import H

TASK = tasks.get_task("container_block")
W = 4


@dataclasses.dataclass
class _Ro:
    obj_pos: np.ndarray


@dataclasses.dataclass
class _Seen:
    """The carry fields routing reads (a stand-in for carry.Carry)."""

    hold: np.ndarray
    nsub: np.ndarray
    q_cmd: np.ndarray
    ro: _Ro
    init_ro: _Ro


def _plan() -> ResolvedPlan:
    step = lambda s: ResolvedStep(s, ("demo",), (), tasks.subtask_text(TASK, s))  # noqa: E731
    return ResolvedPlan(TASK.id, TASK.instruction, "atomic", tuple(map(step, TASK.forward)),
                        tuple(map(step, TASK.reverse)), raw=None)


def _state(phase=F.A_PLAN, subtask=0, chunk=10, **book) -> GroupState:
    """W worlds of container_block, all in `phase` (plans of one forward and one reverse subtask)."""
    s0 = F.init(W)
    nf, nr = len(TASK.forward), len(TASK.reverse)
    fsm = dataclasses.replace(s0, phase=jnp.full(W, phase, jnp.int32), subtask=jnp.full(W, subtask, jnp.int32),
                              n_forward=jnp.full(W, nf if phase else 0, jnp.int32),
                              n_reverse=jnp.full(W, nr if phase else 0, jnp.int32))
    static = GroupStatic(task_id=TASK.id, object_names=tuple(o.name for o in TASK.objects),
                         plan_steps=TASK.forward + TASK.reverse)
    plans = [_plan() if phase else None] * W
    return GroupState(c=None, sim=None, fsm=fsm, static=static, plans=plans, chunk=chunk, **book)


def _seen(hold=0, q=scene_lib.Q_HOME) -> _Seen:
    k = len(TASK.objects)
    pos = np.arange(W * k * 3, dtype=np.float32).reshape(W, k, 3)
    return _Seen(hold=np.full(W, hold), nsub=np.full(W, 50), q_cmd=np.tile(np.asarray(q, np.float32), (W, 1)),
                 ro=_Ro(pos), init_ro=_Ro(-pos))


def _events(verdicts=(), plans=(), blow=(), seen=None) -> routing.RoundEvents:
    """verdicts: [(world, verdict, received)], plans: [(world, ok)], blow: worlds blown up."""
    b = np.zeros(W, bool)
    b[list(blow)] = True
    return routing.RoundEvents(
        verdict_rows=np.array([w for w, _, _ in verdicts], np.int64),
        verdicts=tuple(VqaOutcome(w, v, r, "q?", "a.") for w, v, r in verdicts),
        plan_rows=np.array([w for w, _ in plans], np.int64),
        plans=tuple(PlanOutcome(w, ok, _plan() if ok else None, None, (), 1, ()) for w, ok in plans),
        blow=b, seen=seen if seen is not None else _seen())


def _running(kind: str, start_chunk=2) -> Pending:
    return Pending(kind=kind, start_chunk=start_chunk, fsm_path=("A", "B") if kind == "forward" else ("C",),
                   spans=(Span(0, "pick_place", "block", "container", 0),), texts=("t",), skills=("pick_place",))


def test_a_group_with_no_event_returns_nothing():
    """No verdict, no plan, no blow-up: no record, the FSM arrays as they were."""
    s = _state(F.B_FORWARD)
    r = routing.route(_events(), s)
    assert r.fsm is s.fsm and r.streaks is s.streaks
    assert not (r.stores or r.discards or r.replans or r.begins or r.outcomes or r.pending) and r.respawn is None


def test_accepted_plan_begins_the_forward_with_homing_only_away_from_home():
    """A plan for world 1: its forward's first subtask begins (a new recording A B at this chunk);
    a world whose arm is away from home homes first."""
    s = _state(F.A_PLAN)
    r = routing.route(_events(plans=[(1, True)]), s)
    assert [(b.world, b.kind, b.step.subtask, b.homing, b.new_forward) for b in r.begins] == [
        (1, "forward", TASK.forward[0], False, True)]
    p = r.pending[1]
    assert (p.kind, p.start_chunk, p.fsm_path, p.skills) == ("forward", 10, ("A", "B"), (TASK.forward[0].skill,))
    assert p.spans == (Span(0, TASK.forward[0].skill, TASK.forward[0].obj, TASK.forward[0].dest, 0),)
    assert p.plan_ref == _seen().ro.obj_pos[1].tolist()
    away = np.asarray(scene_lib.Q_HOME) + 0.5
    r = routing.route(_events(plans=[(1, True)], seen=_seen(q=away)), s)
    assert r.begins[0].homing


def test_reverse_success_stores_forward_and_reverse_D():
    """C judged a success on its last subtask: the parked forward (A B C D) and the reverse (C D)
    are stored, in that order, D counted, and the world loops into the same plan's forward."""
    fwd = _running("forward")
    s = _state(F.C_REVERSE, subtask=len(TASK.reverse) - 1, pending=[None, _running("reverse", 6), None, None],
               fwd_done={1: Parked(fwd, 6)})
    r = routing.route(_events(verdicts=[(1, True, True)], seen=_seen(hold=predicates.HOLD_STEPS)), s)
    assert [(x.world, x.pending.kind, x.pending.fsm_path, x.end_chunk) for x in r.stores] == [
        (1, "forward", ("A", "B", "C", "D"), 6), (1, "reverse", ("C", "D"), 10)]
    rev = r.stores[1].pending
    assert rev.verdicts == (Verdict("q?", "a.", True, True),) and rev.truths == (True,)
    assert rev.spans[-1].num_steps == 50                                  # the judged span closes
    assert r.counters.D == 1 and r.counters.E == 0 and r.parked == {1: None}
    assert [(o.kind, o.success) for o in r.outcomes] == [("reverse", True)]
    assert [(b.world, b.kind, b.new_forward) for b in r.begins] == [(1, "forward", True)]
    assert r.pending[1].fsm_path == ("B",) and r.pending[1].loop == 1     # a looped forward: B, loop 1
    assert r.confusion == {"reverse": {"tp": 1, "fp": 0, "fn": 0, "tn": 0, "no_verdict": 0}}


def test_reverse_failure_stores_the_forward_only_E():
    """C judged a failure: the forward is stored (A B C E), the reverse dropped, the world re-plans."""
    s = _state(F.C_REVERSE, pending=[None, None, _running("reverse", 6), None], fwd_done={2: Parked(_running("forward"), 6)})
    r = routing.route(_events(verdicts=[(2, False, True)]), s)
    assert [(x.world, x.pending.fsm_path) for x in r.stores] == [(2, ("A", "B", "C", "E"))]
    assert r.counters.E == 1 and r.pending[2] is None and not r.begins
    assert r.replans == [routing.Replan(2, "reverse_failed")]
    assert r.confusion == {"reverse": {"tp": 0, "fp": 0, "fn": 0, "tn": 1, "no_verdict": 0}}


def test_forward_failure_discards_and_lost_verdict_never_stores():
    """B judged a failure: its recording is discarded; a lost verdict likewise, with its own cause."""
    s = _state(F.B_FORWARD, pending=[_running("forward"), _running("forward"), None, None])
    r = routing.route(_events(verdicts=[(0, False, True), (1, True, False)]), s)
    assert not r.stores and [d.world for d in r.discards] == [0, 1] and r.counters.discarded_forward == 2
    assert r.replans == [routing.Replan(0, "forward_failed"), routing.Replan(1, "vlm_no_verdict")]
    assert r.pending == {0: None, 1: None}
    assert [(o.world, o.kind, o.success) for o in r.outcomes] == [(0, "forward", False), (1, "forward", False)]
    assert r.confusion["forward"]["no_verdict"] == 1 and r.confusion["forward"]["fn"] == 0
    assert np.asarray(r.streaks.fail_streak).tolist() == [1, 0, 0, 0]   # a lost verdict is no failure of the executor


def test_second_forward_failure_in_a_row_respawns_the_scene():
    """A forward failure with fail streak MAX_FORWARD_FAILURES - 1: the scene is respawned, the
    streak restarts, and the cause is counted."""
    s = _state(F.B_FORWARD, pending=[None, None, None, _running("forward")])
    s.streaks = F.Streaks(rejects=jnp.zeros(W, jnp.int32),
                          fail_streak=jnp.full(W, F.MAX_FORWARD_FAILURES - 1, jnp.int32))
    r = routing.route(_events(verdicts=[(3, False, True)]), s)
    assert r.respawn is not None and r.respawn.rows.tolist() == [3]
    assert r.respawn.causes == {"physics": 0, "plan_rejected": 0, "forward_failed": 1}
    assert r.counters.respawns == 1 and r.counters.respawn_causes["forward_failed"] == 1
    assert np.asarray(r.streaks.fail_streak).tolist() == [1, 1, 1, 0]


def test_rejected_plan_replans_and_the_second_in_a_row_respawns():
    """A rejected plan keeps the world in A (re-plan next round); MAX_PLAN_REJECTS in a row respawn it."""
    s = _state(F.A_PLAN)
    r = routing.route(_events(plans=[(0, False), (2, True)]), s)
    assert r.replans == [routing.Replan(0, "plan_rejected")] and r.respawn is None
    assert [b.world for b in r.begins] == [2] and np.asarray(r.fsm.phase).tolist() == [0, 0, 1, 0]
    s.apply(r)
    r = routing.route(_events(plans=[(0, False)]), s)
    assert r.respawn is not None and r.respawn.rows.tolist() == [0]
    assert r.respawn.causes["plan_rejected"] == 1 and np.asarray(r.streaks.rejects).tolist() == [0, 0, 0, 0]


def test_blow_up_discards_and_respawns():
    """A physics blow-up in B: the forward is discarded, the world respawned and back in A."""
    s = _state(F.B_FORWARD, pending=[_running("forward"), None, None, None])
    r = routing.route(_events(blow=[0]), s)
    assert [d.world for d in r.discards] == [0] and r.respawn.rows.tolist() == [0]
    assert r.respawn.causes["physics"] == 1 and r.replans == [routing.Replan(0, "physics_blowup")]


def test_next_forward_subtask_extends_the_recording():
    """B judged a success before its chain's end: the same recording goes on with the next span."""
    task = tasks.get_task("laptop_cup_tray")   # two forward subtasks
    step = lambda st: ResolvedStep(st, ("d",), (), "text")  # noqa: E731
    plan = ResolvedPlan(task.id, "", "long_horizon", tuple(map(step, task.forward)), tuple(map(step, task.reverse)), None)
    s = _state(F.B_FORWARD, pending=[_running("forward"), None, None, None])
    s.static = GroupStatic(task_id=task.id, object_names=tuple(o.name for o in task.objects),
                           plan_steps=task.forward + task.reverse)
    s.plans = [plan] * W
    s.fsm = dataclasses.replace(s.fsm, n_forward=jnp.full(W, 2, jnp.int32), n_reverse=jnp.full(W, 2, jnp.int32))
    r = routing.route(_events(verdicts=[(0, True, True)]), s)
    assert not r.stores and not r.outcomes and [b.step.subtask for b in r.begins] == [task.forward[1]]
    p = r.pending[0]
    assert len(p.spans) == 2 and p.spans[0].num_steps == 50 and p.spans[1].goal_index == 1
    assert p.spans[1].start_step == (10 - 2) * H and p.verdicts[0].verdict
