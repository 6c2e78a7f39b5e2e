"""scene-oracle: plans from the task grammar that pass validation, verdicts equal to the
ground-truth predicates, and error rates that corrupt at the requested rate."""

import asyncio

import numpy as np
import pytest
from planner_worlds import task_worlds

from radar_mjx.envs import predicates as P
from radar_mjx.envs.tasks import SKILLS
from radar_mjx.planner import Planner, PlannerConfig, vqa_checks, world_states
from radar_mjx.planner.backend import Candidate, PlanRequest
from radar_mjx.planner.oracle import SceneOracle, oracle_truth
from radar_mjx.planner.propose import ProposalConfig
from radar_mjx.planner.schema import Grounding, GroundedObject, parse_plan, segment_id
from radar_mjx.planner.validate import DemoRef

LIBRARY = {s: [DemoRef(f"{s}-{i}", s, f"demo {i}", shapes) for i, shapes in
               enumerate([("cuboid",), ("cylinder", "container"), ("slab", "tray")])] for s in SKILLS}
NO_EPS = PlannerConfig(proposal=ProposalConfig(epsilon=0.0))


def _checks(tw, goals, commands=None):
    n = len(goals)
    commands = commands or [f"check {i}" for i in range(n)]
    return vqa_checks(tw.info, tw.ro, tw.init, range(n), commands, goals)


def _goal(t, w):
    """Cycle through every forward and reverse subtask, and the whole forward plan, out of
    step with the walk (world w has w % (S + 1) steps applied)."""
    options = [(s,) for s in t.forward + t.reverse] + [t.forward]
    return options[(w // (len(t.forward) + len(t.reverse) + 1)) % len(options)]


def test_plans_follow_the_grammar_and_pass_validation_for_every_task(all_task_worlds):
    """For each task, the oracle plans task.forward with its LIFO reverse; masks hold only the
    step's object and destination (no distractors); every plan passes validation."""
    with Planner("scene-oracle", library=LIBRARY, config=NO_EPS) as pl:
        for tid, tw in all_task_worlds.items():
            states = world_states(tw.info, tw.init, range(4), tasks=(tid,))
            rnd = pl.plan_round(states)
            for o in rnd.outcomes:
                assert o.ok and o.attempts == 1 and not o.reasons, (tid, o.reasons)
                assert o.plan.task_id == tid
                assert o.plan.forward_subtasks == tw.task.forward
                assert o.plan.reverse_subtasks == tw.task.reverse
                distractors = {tw.info.object_index(n) + 1 for n in tw.task.distractors}
                for s in o.plan.forward + o.plan.reverse:
                    want = {tw.info.object_index(s.subtask.obj) + 1}
                    if s.subtask.dest not in ("", "initial"):
                        want.add(tw.info.object_index(s.subtask.dest) + 1)
                    assert set(s.mask) == want and not set(s.mask) & distractors
                    assert s.demo_ids and s.demo_ids[0].startswith(s.subtask.skill)
                    assert s.text
                expected_mode = ("long_horizon" if len(tw.task.forward) > 1
                                 else "atomic_clutter" if len(tw.info.objects) > 2 or tw.task.distractors
                                 else "atomic")
                assert o.plan.mode == expected_mode
        assert pl.log.summary()["plan"]["rejections"] == {}


def test_demos_ranked_by_shape_match():
    """Demos of the step's skill come first by shared shape attributes (the cup's cylinder)."""
    tw = task_worlds("container_cup", 1)
    with Planner("scene-oracle", library=LIBRARY, config=NO_EPS) as pl:
        o = pl.plan_round(world_states(tw.info, tw.init, [0], tasks=("container_cup",))).outcomes[0]
    assert o.plan.forward[0].demo_ids[0] == "pick_place-1"


def test_noise_free_verdicts_equal_ground_truth_on_200_worlds(all_task_worlds):
    """Three-stage verdicts agree with predicates.subtask_holds on every world of a 200-world
    batch over all ten tasks, and both verdicts occur for every task."""
    checks, truth = [], []
    for tid, tw in all_task_worlds.items():
        goals = [_goal(tw.task, w) for w in range(20)]
        cs = _checks(tw, goals, [f"{tid} {g}" for g in goals])
        checks += cs
        for w, g in enumerate(goals):
            ro1 = P.Readout(**{k: v[w:w + 1] for k, v in tw.ro.__dict__.items()})
            in1 = P.Readout(**{k: v[w:w + 1] for k, v in tw.init.__dict__.items()})
            truth.append(bool(np.all([np.asarray(P.subtask_holds(tw.task, tw.info, s, ro1, in1))[0]
                                      for s in P.final_subtasks(g)])))
    assert len(checks) == 200
    with Planner("scene-oracle") as pl:
        rnd = pl.vqa_round(checks)
    verdicts = np.array([o.verdict for o in rnd.outcomes])
    truth = np.array(truth)
    assert all(o.received and not o.reason for o in rnd.outcomes)
    np.testing.assert_array_equal(verdicts, truth)
    np.testing.assert_array_equal(oracle_truth(checks), truth)
    per_task = truth.reshape(10, 20)
    assert per_task.any(1).all() and (~per_task).any(1).all()
    assert [r.stage for r in rnd.rounds] == ["vqa_question", "vqa_answer", "decode"]
    assert [r.requests for r in rnd.rounds][1:] == [200, 200]


def test_error_rates_flip_verdicts_at_the_requested_rate(all_task_worlds):
    """false_positive / false_negative rates show up in the decoded verdicts (2000 checks)."""
    base = []
    for tid, tw in all_task_worlds.items():
        goals = [_goal(tw.task, w) for w in range(20)]
        base += _checks(tw, goals, [f"{tid} {g}" for g in goals])
    checks = base * 10
    truth = oracle_truth(checks)
    with Planner("scene-oracle", seed=3, false_positive=0.2, false_negative=0.1) as pl:
        v = np.array([o.verdict for o in pl.vqa_round(checks).outcomes])
    fp = v[~truth].mean()
    fn = (~v[truth]).mean()
    assert abs(fp - 0.2) < 0.05, fp
    assert abs(fn - 0.1) < 0.04, fn


def _plan_request(tw, w, grounding_ids=None):
    objs = tuple(GroundedObject(segment_id(k), o.label, o.shape) for k, o in enumerate(tw.info.objects))
    st = world_states(tw.info, tw.init, [w])[0]
    return PlanRequest(st, Grounding(objs), (Candidate(tw.task.id, tw.task.instruction),), None)


def test_wrong_object_rate_corrupts_plans_at_the_requested_rate():
    """wrong_object = 0.3 swaps the forward step's object in about 30% of plans."""
    tw = task_worlds("container_block", 1, walk=False)
    oracle = SceneOracle(seed=5, wrong_object=0.3)
    replies = asyncio.run(oracle.plan([_plan_request(tw, 0)] * 1000))
    objs = [parse_plan(r.text).value.forward[0].obj for r in replies]
    rate = np.mean([o != segment_id(0) for o in objs])
    assert abs(rate - 0.3) < 0.05, rate


def test_wrong_objects_are_refused_or_pass_as_valid_plans_and_never_crash():
    """A swap to a fixture is refused (bad_argument) and re-planned; a swap to another
    movable object is a valid plan that the verdict must catch later."""
    tw = task_worlds("container_block", 100, walk=False)
    with Planner("scene-oracle", config=PlannerConfig(max_plan_attempts=6, proposal=ProposalConfig(epsilon=0.0)),
                 wrong_object=0.3, seed=1) as pl:
        rnd = pl.plan_round(world_states(tw.info, tw.init, range(100), tasks=("container_block",)))
    assert all(o.ok for o in rnd.outcomes)
    assert pl.log.summary()["plan"]["rejections"].get("bad_argument", 0) > 0
    wrong = [o for o in rnd.outcomes if o.plan.forward[0].subtask.obj != "red_cube"]
    assert wrong and all(o.plan.reverse[0].subtask.obj == o.plan.forward[0].subtask.obj for o in wrong)


def test_grounding_reports_lid_state_and_support():
    """Grounding names objects, reports the lid state and what each object rests in or on."""
    tw = task_worlds("container_cup", 2)      # world 1 has its forward step applied
    bw = task_worlds("open_box", 1, walk=False)
    from radar_mjx.planner.backend import GroundRequest
    oracle = SceneOracle()
    st = world_states(tw.info, tw.ro, [0, 1])
    reps = asyncio.run(oracle.ground([GroundRequest(s, ()) for s in st]))
    from radar_mjx.planner.schema import parse_grounding
    g0, g1 = (parse_grounding(r.text).value for r in reps)
    cup = tw.info.object_index("red_cup")
    cont = segment_id(tw.info.object_index("container"))
    assert g0.objects[cup].on == "table" and g1.objects[cup].on == cont
    assert g0.objects[cup].name == "red cup" and g0.objects[cup].shape == "cylinder"
    gb = parse_grounding(asyncio.run(oracle.ground([GroundRequest(world_states(bw.info, bw.ro, [0])[0], ())]))[0]
                         .text).value
    assert gb.objects[0].articulation == "hinged_lid" and gb.objects[0].state == "closed"


def test_feasibility_picks_the_task_whose_goal_does_not_hold():
    """In a closed box scene, close_box is infeasible, so open_box is planned even if ranked
    lower; when every goal already holds the world gets no_feasible_task, not a crash."""
    bw = task_worlds("open_box", 1, walk=False)        # lid closed
    with Planner("scene-oracle", config=NO_EPS) as pl:
        o = pl.plan_round(world_states(bw.info, bw.ro, [0])).outcomes[0]
        assert o.ok and o.plan.task_id in ("open_box",) and [c.task_id for c in o.candidates][0] == "close_box"
        cw = task_worlds("container_cup", 2)            # world 1: cup already in the container
        o = pl.plan_round(world_states(cw.info, cw.ro, [1], tasks=("container_cup",))).outcomes[0]
        assert not o.ok and "no_feasible_task" in o.reasons[0] and o.attempts == 1


@pytest.mark.parametrize("tid", ["push_stack_blocks", "close_open_box"])
def test_scene_candidates_include_subtasks_of_the_scene(tid):
    """Proposal offers every registry task the scene's objects support (e.g. push_block in
    the push & stack scene), restricted by WorldState.tasks when given."""
    tw = task_worlds(tid, 1, walk=False)
    with Planner("scene-oracle", config=NO_EPS) as pl:
        o = pl.plan_round(world_states(tw.info, tw.init, [0])).outcomes[0]
        ids = {c.task_id for c in o.candidates}
        assert tid in ids and len(ids) >= 2
        o = pl.plan_round(world_states(tw.info, tw.init, [0], tasks=(tid,))).outcomes[0]
        assert [c.task_id for c in o.candidates] == [tid] and o.plan.task_id == tid


class _Broken:
    """A backend whose stages raise or miscount: the planner must count, not crash."""

    name, needs_images = "broken", False

    async def ground(self, reqs):
        raise RuntimeError("bug in a backend")

    async def plan(self, reqs):
        return []

    async def vqa_question(self, reqs):
        return []

    async def vqa_answer(self, reqs):
        raise RuntimeError("bug")

    async def decode(self, reqs):
        raise RuntimeError("bug")

    async def aclose(self):
        pass


def test_a_failing_backend_is_counted_not_raised():
    """Exceptions and wrong reply counts from a backend become per-world reasons."""
    tw = task_worlds("open_box", 2, walk=False)
    with Planner(_Broken(), config=PlannerConfig(max_plan_attempts=2)) as pl:
        rnd = pl.plan_round(world_states(tw.info, tw.init, [0, 1]))
        v = pl.vqa_round(_checks(tw, [tw.task.forward] * 2))
    assert all(not o.ok and o.reasons == ("ground: backend_error",) * 2 for o in rnd.outcomes)
    assert all(not o.received and o.reason == "vqa_question: reply_count" for o in v.outcomes)
    assert pl.log.summary()["ground"]["errors"] == {"backend_error": 4}


def test_plans_retrieve_demos_from_the_shipped_affordance_library(all_task_worlds):
    """With datasets' Library as the demo source, every task's plan validates and each step's
    first demo matches its motion (destination kind) and object kind."""
    library = pytest.importorskip("radar_mjx.datasets.library").Library.load()
    if not len(library):
        pytest.skip("no shipped demos")
    rows = {d.id: d for d in library.list()}
    with Planner("scene-oracle", library=library, config=NO_EPS) as pl:
        for tid, tw in all_task_worlds.items():
            o = pl.plan_round(world_states(tw.info, tw.init, [0], tasks=(tid,))).outcomes[0]
            assert o.ok, (tid, o.reasons)
            for s in o.plan.forward + o.plan.reverse:
                best = rows[s.demo_ids[0]]
                dest = s.subtask.dest
                want = ("" if s.subtask.skill in ("open_lid", "close_lid") else "initial") if dest in ("", "initial") \
                    else tw.info.objects[tw.info.object_index(dest)].kind
                assert best.skill == s.subtask.skill and best.dest_kind == want, (tid, s, best)
                assert best.obj_kind == tw.info.objects[tw.info.object_index(s.subtask.obj)].kind, (tid, s, best)
