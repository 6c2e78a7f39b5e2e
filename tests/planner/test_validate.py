"""Plan validation: every bad case is refused with its code and a reason naming the step."""

import dataclasses

import pytest

from radar_mjx.envs import tasks
from radar_mjx.envs.tasks import Subtask
from radar_mjx.planner.schema import Grounding, GroundedObject, Plan, Step, TaskProposal
from radar_mjx.planner.validate import DemoCatalog, check_lifo, validate_grounding, validate_plan

T = tasks.get_task("push_stack_blocks")        # red_cube o1, target o2, blue_cube o3
OBJECTS = T.objects
G = Grounding(tuple(GroundedObject(f"o{k + 1}", o.label, o.shape) for k, o in enumerate(OBJECTS)))
LIB = DemoCatalog.from_mapping({"push": ["push-0", "push-1"], "stack": ["stack-0"], "pick_place": ["pp-0"]})
CANDS = ("push_block", "push_stack_blocks")


def good() -> Plan:
    fwd = (Step("push", "o1", "o2", ("push-0",), ("o1", "o2"), "push the red block onto the green target"),
           Step("stack", "o3", "o1", ("stack-0",), ("o3", "o1"), "stack the blue block on the red block"))
    rev = (Step("pick_place", "o3", "initial", ("pp-0",), ("o3",), "put the blue block back"),
           Step("push", "o1", "initial", ("push-1",), ("o1",), "push the red block back"))
    return Plan(TaskProposal("push_stack_blocks", T.instruction, ""), fwd, rev)


def with_step(plan: Plan, which: str, i: int, **kw) -> Plan:
    steps = list(getattr(plan, which))
    steps[i] = dataclasses.replace(steps[i], **kw)
    return dataclasses.replace(plan, **{which: tuple(steps)})


def test_good_plan_passes():
    """The grammar's plan with library demos passes."""
    r = validate_plan(good(), G, OBJECTS, CANDS, LIB)
    assert r.ok, r.rejection


@pytest.mark.parametrize("plan,code,needle", [
    (with_step(good(), "forward", 0, obj="o9"), "unknown_object", "forward[0].obj 'o9'"),
    (with_step(good(), "forward", 0, dest="o7", relevant=("o1",)), "unknown_object", "forward[0].dest 'o7'"),
    (with_step(good(), "forward", 1, relevant=("o3", "o1", "o5")), "unknown_object", "forward[1].relevant 'o5'"),
    (with_step(good(), "forward", 0, skill="pour"), "unknown_skill", "forward[0].skill 'pour'"),
    (with_step(good(), "forward", 0, demo_ids=("push-9",)), "unknown_demo", "'push-9' is not a push demo"),
    (with_step(good(), "forward", 0, demo_ids=("stack-0",)), "unknown_demo", "'stack-0' is not a push demo"),
    (with_step(good(), "forward", 0, demo_ids=()), "no_demos", "forward[0].demo_ids is empty"),
    (with_step(good(), "forward", 0, relevant=("o1",)), "bad_mask", "misses ['o2']"),
    (with_step(good(), "forward", 0, dest="o3", relevant=("o1", "o3")), "bad_argument",
     "push destination must be a target_pad"),
    (with_step(good(), "forward", 0, obj="o2", relevant=("o2",), dest="o2"), "bad_argument", "needs a movable object"),
    (with_step(good(), "forward", 1, skill="open_lid", dest=""), "bad_argument", "needs a box"),
    (with_step(good(), "forward", 0, dest="initial", relevant=("o1",)), "bad_argument", "only belongs in the reverse"),
    (with_step(good(), "forward", 1, dest="o3", relevant=("o3",)), "bad_argument", "same object"),
    (dataclasses.replace(good(), reverse=good().reverse[::-1]), "not_lifo", "reverse[0] is push(o1, initial)"),
    (dataclasses.replace(good(), reverse=good().reverse[:1]), "not_lifo", "reverse has 1 steps"),
    (with_step(good(), "reverse", 0, skill="push", demo_ids=("push-0",)), "not_lifo", "needs pick_place(o3, initial)"),
    (dataclasses.replace(good(), task=TaskProposal("open_box", "open the box")), "unknown_task", "'open_box'"),
    (dataclasses.replace(good(), forward=(), reverse=()), "empty_plan", "no forward steps"),
    (Plan(TaskProposal("", "", "all done"), (), ()), "no_feasible_task", "all done"),
])
def test_bad_plans_are_refused_with_a_reason(plan, code, needle):
    """Each malformed plan gets its rejection code and a detail naming the offending step."""
    r = validate_plan(plan, G, OBJECTS, CANDS, LIB)
    assert not r.ok and r.rejection.code == code and needle in r.rejection.detail, r.rejection


def test_demo_checks_are_skipped_without_a_library():
    """With no library (None), demo ids are not checked."""
    p = with_step(good(), "forward", 0, demo_ids=())
    assert validate_plan(p, G, OBJECTS, CANDS, None).ok


def test_skill_missing_from_the_library_is_refused():
    """A step whose skill has no demo in the library is refused (no_demos)."""
    lib = DemoCatalog.from_mapping({"push": ["push-0"]})
    r = validate_plan(good(), G, OBJECTS, CANDS, lib)
    assert r.rejection.code == "no_demos" and "no demo for skill stack" in r.rejection.detail


def test_objects_left_out_of_the_grounding_cannot_be_planned():
    """An id that is a scene segment but was not grounded is unknown to the plan."""
    g = Grounding(G.objects[:2])
    r = validate_plan(good(), g, OBJECTS, CANDS, LIB)
    assert r.rejection.code == "unknown_object" and "forward[1].obj 'o3'" in r.rejection.detail


@pytest.mark.parametrize("tid", tasks.TASK_IDS)
def test_registry_reverse_plans_are_lifo(tid):
    """Every task's forward / reverse pair passes the LIFO check (same rule as envs.tasks)."""
    t = tasks.get_task(tid)
    def steps(subs):
        return tuple(Step(s.skill, s.obj, s.dest) for s in subs)
    assert check_lifo(steps(t.forward), steps(t.reverse)).ok
    if t.forward != t.reverse:
        assert check_lifo(steps(t.forward), steps(t.forward)).rejection.code == "not_lifo"


@pytest.mark.parametrize("objs,code,needle", [
    ((GroundedObject("o4", "x", "cuboid"),), "unknown_object", "'o4' is not a segment (o1..o3)"),
    ((GroundedObject("red_cube", "x", "cuboid"),), "unknown_object", "not a segment"),
    ((GroundedObject("o1", "x", "c"), GroundedObject("o1", "y", "c")), "duplicate_object", "listed twice"),
    ((GroundedObject("o1", " ", "c"),), "schema", "name is empty"),
    ((), "schema", "no objects"),
])
def test_bad_groundings_are_refused(objs, code, needle):
    """Hallucinated, duplicated or nameless segments are refused."""
    r = validate_grounding(Grounding(objs), 3)
    assert not r.ok and r.rejection.code == code and needle in r.rejection.detail, r.rejection


def test_lifo_of_close_open_box_is_close_then_open():
    """close then open is undone by close (undo the open) then open (undo the close)."""
    t = tasks.get_task("close_open_box")
    assert t.reverse == (Subtask("close_lid", "box"), Subtask("open_lid", "box"))
