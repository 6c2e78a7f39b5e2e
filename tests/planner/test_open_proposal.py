"""Open task proposal over a scene file: the scene-oracle proposes composed chains, validation checks
them structurally, the OpenAI backend's prompt carries affordances, statistics steer the ranking,
and demos are retrieved by shape."""

import asyncio
import tempfile
import types

import mujoco
import numpy as np
import pytest
import trimesh
from catalog_entries import make_entry
from planner_worlds import layouts

from radar_mjx.datasets.library import Library
from radar_mjx.envs import catalog, compose, objects as objs, predicates as P, scene, scene_file, spawn
from radar_mjx.envs.tasks import Subtask
from radar_mjx.planner import Planner, PlannerConfig, world_states
from radar_mjx.planner.backend import Candidate, PlanRequest
from radar_mjx.planner.openai_backend import OPEN_TASKS, OpenAIBackend, OpenAIConfig
from radar_mjx.planner.oracle import rank_demos
from radar_mjx.planner.propose import ProposalConfig, propose
from radar_mjx.planner.schema import Grounding, GroundedObject, Plan, Step, TaskProposal
from radar_mjx.planner.stats import SuccessStats
from radar_mjx.planner.validate import as_catalog, validate_plan

SCENE = """
[scene]
id = "open_demo"
[[object]]
name = "red_cube"
kind = "cube"
y_m = [-0.38, -0.04]
[[object]]
name = "blue_cube"
kind = "cube"
color = "blue"
y_m = [-0.38, -0.04]
[[object]]
name = "red_cup"
kind = "cup"
y_m = [-0.38, -0.04]
[[object]]
name = "tray"
kind = "tray"
color = "white"
x_m = [0.46, 0.54]
y_m = [0.12, 0.18]
[[object]]
name = "green_cube"
kind = "cube"
color = "green"
distractor = true
y_m = [-0.38, -0.04]
[propose]
max_steps = 2
"""
W = 8
NO_EPS = PlannerConfig(proposal=ProposalConfig(epsilon=0.0), seed=3)


@pytest.fixture(scope="module")
def worlds():
    s = scene_file.parse(SCENE, "open_demo.toml")
    m, info, _ = scene.build_scene(s.base.objects)
    qpos, mpos, mquat = spawn.initial_state(s.base, info, layouts(s.base, W, 0))
    d, sd = mujoco.MjData(m), []
    for w in range(W):
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[w], mpos[w], mquat[w]
        mujoco.mj_forward(m, d)
        sd.append(d.sensordata.copy())
    return s, info, P.readout(info, np.stack(sd))


def _states(worlds):
    s, info, ro = worlds
    reg = {t.id: t for t in s.proposals}
    return world_states(info, ro, range(W), tasks=tuple(reg), registry=reg, open_tasks=True)


def test_oracle_proposes_composed_tasks_with_lifo_reverses(worlds):
    """Every world gets a validated composed chain (not one of the ten registry tasks); equal,
    untried candidates are spread over the worlds."""
    s, info, _ = worlds
    reg = {t.id: t for t in s.proposals}
    with Planner("scene-oracle", library=Library.load(), config=NO_EPS) as pl:
        out = pl.plan_round(_states(worlds)).outcomes
    assert all(o.ok for o in out), [o.reasons for o in out]
    for o in out:
        t = reg[o.plan.task_id]
        assert o.plan.forward_subtasks == t.forward and o.plan.reverse_subtasks == t.reverse
        assert all(st.demo_ids and st.demo_ids[0].startswith(st.subtask.skill) for st in o.plan.forward)
        assert not any("green_cube" in (st.subtask.obj, st.subtask.dest) for st in o.plan.forward)
    assert len({o.plan.task_id for o in out}) >= 3


def _plan(forward, info, task_id="mine"):
    sid = {o.name: f"o{k + 1}" for k, o in enumerate(info.objects)}
    step = lambda s: Step(s.skill, sid[s.obj], sid.get(s.dest, s.dest), (), tuple(  # noqa: E731
        sid[n] for n in (s.obj, s.dest) if n in sid), "")
    rev = compose.chain_task(compose.scene_base("x", info.objects, ()), forward).reverse
    return Plan(TaskProposal(task_id, "", ""), tuple(step(s) for s in forward), tuple(step(s) for s in rev))


def test_open_validation_accepts_a_new_consistent_chain_and_refuses_bad_ones(worlds):
    _, info, _ = worlds
    g = Grounding(tuple(GroundedObject(f"o{k + 1}", o.label, o.shape) for k, o in enumerate(info.objects)))
    good = _plan((Subtask("stack", "red_cube", "blue_cube"), Subtask("pick_place", "red_cup", "tray")), info)
    assert validate_plan(good, g, info.objects, [], open_tasks=True).ok
    assert validate_plan(good, g, info.objects, [], open_tasks=False).rejection.code == "unknown_task"
    bad = _plan((Subtask("pick_place", "red_cube", "tray"), Subtask("stack", "red_cup", "red_cube")), info)
    r = validate_plan(bad, g, info.objects, [], open_tasks=True)
    assert r.rejection.code == "bad_chain" and "red_cube was itself put into" in r.rejection.detail
    dis = _plan((Subtask("pick_place", "green_cube", "tray"),), info)
    assert validate_plan(dis, g, info.objects, [], open_tasks=True).rejection.detail.endswith("never part of a task")


def test_statistics_steer_the_ranking():
    """A composed task tried often without success falls behind untried ones (SOAR's UCB)."""
    stats = SuccessStats()
    for _ in range(12):
        stats.record_task("a", False)
    reg = {i: None for i in "abc"}
    for seed in range(5):
        ranked = propose(list(reg), stats, np.random.default_rng(seed), ProposalConfig(epsilon=0.0),
                         registry={i: types.SimpleNamespace(instruction=i) for i in reg}, shuffle_ties=True)
        assert ranked[-1].task_id == "a"


def test_openai_prompt_lists_affordances_and_invites_new_tasks(worlds):
    s, info, ro = worlds
    sent = []

    class Raw:
        retries_taken = 0

        def parse(self):
            msg = types.SimpleNamespace(content='{"task": {}}', refusal=None)
            return types.SimpleNamespace(choices=[types.SimpleNamespace(message=msg)])

    async def create(**kw):
        sent.append(kw)
        return Raw()

    client = types.SimpleNamespace(chat=types.SimpleNamespace(completions=types.SimpleNamespace(
        with_raw_response=types.SimpleNamespace(create=create))))
    be = OpenAIBackend(OpenAIConfig(base_url="http://127.0.0.1:1/v1", model="m", api_key="k", max_candidates=4),
                       client=client)
    st = _states(worlds)[0]
    g = Grounding(tuple(GroundedObject(f"o{k + 1}", o.label, o.shape) for k, o in enumerate(info.objects)))
    cands = tuple(Candidate(t.id, t.instruction) for t in s.proposals)
    asyncio.run(be.plan([PlanRequest(st, g, cands, as_catalog(Library.load()))]))
    user = sent[0]["messages"][-1]["content"][0]["text"]
    assert '"affords": ["graspable", "pushable", "surface"]' in user and '"affords": ["container"]' in user
    assert OPEN_TASKS.strip() in user and f"\n4. {cands[3].task_id}:" in user and "\n5. " not in user


def test_demos_are_retrieved_by_shape_not_name():
    """Objects no demo was recorded on get the demos of the nearest shape: a 6 cm x 8 cm
    cylinder the cup's, a 14 x 6 x 3 cm slab the laptop's."""
    lib = as_catalog(Library.load())
    root = tempfile.mkdtemp()
    out = {}
    for name, mesh, shape in [("jar", trimesh.creation.cylinder(radius=0.03, height=0.08, sections=16), "jar"),
                              ("book", trimesh.creation.box(extents=(0.14, 0.06, 0.03)), "book")]:
        folder = make_entry(root, name, mesh, shape=shape)
        o = objs.ObjectSpec(name, objs.CATALOG_KIND, "red", entry=catalog.load(folder), entry_dir=folder)
        out[name] = rank_demos(lib, "pick_place", o, "container")[0]
    assert out == {"jar": "pick_place-container_cup-forward0-s100w0",
                   "book": "pick_place-container_laptop-forward0-s100w0"}


def test_shape_ranking_keeps_the_ten_tasks_first_demos():
    """For every step of the ten tasks, ranking by shape descriptor picks the same two best demos as
    ranking by object kind did (the retargeting executor imitates the first, the policy the first two)."""
    from radar_mjx.envs import tasks
    from radar_mjx.planner.oracle import dest_kind
    from radar_mjx.planner.validate import DemoCatalog

    lib = as_catalog(Library.load())
    assert all(d.descriptor for ds in lib.by_skill.values() for d in ds)
    by_kind = DemoCatalog({k: tuple(d.__class__(d.id, d.skill, d.text, d.shapes, d.obj_kind, d.dest_kind) for d in v)
                           for k, v in lib.by_skill.items()})
    for t in tasks.TASKS.values():
        for s in t.forward + t.reverse:
            dk = dest_kind(t.objects, s)
            o = t.object(s.obj)
            assert rank_demos(lib, s.skill, o, dk)[:2] == rank_demos(by_kind, s.skill, o, dk)[:2], (t.id, s)
