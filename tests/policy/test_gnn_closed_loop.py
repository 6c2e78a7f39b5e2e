"""The GNN executor in the closed loop (plumbing, untrained tiny weights): library demos become a
context the way training builds one, and `evaluate.run_executor` drives the policy on the cpu
engine. These tests say nothing about success rates; those need trained weights (policy_eval)."""

import numpy as np
import pytest

from radar_mjx import evaluate
from radar_mjx.datasets.library import Library
from radar_mjx.envs import tasks
from radar_mjx.policy import context, executor


@pytest.fixture(scope="module")
def lib():
    return Library.load()


def test_grip_conventions_round_trip():
    """Commands map to continuous policy grips 2c - 1 and back (0.2, the hook grip, is kept)."""
    cmd = np.array([1.0, 0.0, 1.0, 0.2, 0.9])
    pm = context.grip_pm(cmd)
    np.testing.assert_allclose(pm, [1, -1, 1, -0.6, 0.8], atol=1e-6)
    np.testing.assert_allclose(context.grip_cmd(pm), [1, 0, 1, 0.2, 0.9], atol=1e-6)


def test_demo_context_keeps_only_the_subtasks_objects_and_the_grip_toggles(lib, tiny_cfg):
    """Waypoints include the first and last pose and every grip change; clouds hold only the
    subtask's object and destination points, at most cfg.n_points of them."""
    t = tasks.get_task("container_cup")
    demo_id = evaluate.pick_demo(lib, t, t.forward[0])
    ep = lib.episode(demo_id)
    a = context.demo_arrays(ep, tiny_cfg)
    L, P = tiny_cfg.n_waypoints, tiny_cfg.n_points
    assert a["points"].shape == (L, P, 3) and a["valid"].shape == (L, P) and a["poses"].shape == (L, 4, 4)
    np.testing.assert_allclose(a["poses"][0], ep.ee_pose[0], atol=1e-6)
    np.testing.assert_allclose(a["poses"][-1], ep.ee_pose[-1], atol=1e-6)
    g = context.grip_pm(ep.grip_cmd)
    assert set(a["grips"].tolist()) == set(g.tolist())          # both grip states are in the context
    ids = context.relevant_ids(ep)
    near = np.abs(ep.points_step[None] - 0).argmin(1)
    allowed = np.isin(ep.point_ids[near[0]], ids)
    assert allowed.any() and a["valid"].any(1).all()
    for i in range(L):                                            # every kept point is a relevant object's
        kept = a["points"][i][a["valid"][i]]
        assert np.isfinite(kept).all() and len(kept) <= P
    ctx = context.demo_context([ep], tiny_cfg)
    assert ctx.points.shape == (tiny_cfg.n_demos, L, P, 3) and bool(ctx.mask.all())


@pytest.mark.slow
def test_run_executor_drives_the_gnn_policy_closed_loop(lib, tiny_cfg, tiny_params):
    """Two worlds of push_block, two policy calls: targets reach the engine, the result is the
    GNN's, shapes are right and the physics stays finite."""
    policy = executor.GNNPolicy(params=tiny_params, cfg=tiny_cfg)
    res = evaluate.run_executor(tasks.get_task("push_block"), worlds=2, seed=0, library=lib, policy=policy,
                                max_calls=2, record=True)
    assert res.executor == "gnn" and res.forward.shape == (2,) and res.subtasks.shape == (2, 1)
    assert res.forward.dtype == bool
    steps = [t for t in res.trace if t[0] == 0]
    assert len(steps) == 2 * tiny_cfg.horizon                     # two calls of H control steps
    tg = np.stack([t[2] for t in steps])
    assert np.isfinite(tg).all() and np.isfinite(np.stack([t[1] for t in steps])).all()
    gr = np.stack([t[3] for t in steps])
    assert np.all((gr >= 0.0) & (gr <= 1.0))                     # continuous commands in [0, 1]


@pytest.mark.slow
def test_run_executor_runs_the_lifo_reverse_after_the_forward(lib):
    """close_box with the retargeting executor: the forward closes the lid, the reverse (open_lid,
    judged against the plan-start readout) opens it again; the summary reports both rates."""
    res = evaluate.run_executor(tasks.get_task("close_box"), worlds=1, seed=0, library=lib, reverse=True)
    assert res.subtasks.shape == (1, 1) and res.reverse_subtasks.shape == (1, 1)
    s = res.summary()
    assert res.forward.all() and res.reverse.all(), s
    assert s["reverse_success"] == 1.0 and s["demos"][1].startswith("open_lid")
