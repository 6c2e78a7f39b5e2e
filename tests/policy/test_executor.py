"""The Executor protocol (policy/protocol.py) for both executors: the GNN on a random tiny model
(the shipped-weights test comes later) and retargeting on a library demo."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.datasets.library import Library
from radar_mjx.envs import tasks
from radar_mjx.policy import executor, geometry as geo, protocol
from radar_mjx.policy.protocol import ExecObs


@pytest.fixture(scope="module")
def ex(tiny_params, tiny_cfg):
    """The GNN executor with begin/act jitted (as the tick runs them; eager op-by-op is ~4x slower)."""
    gnn = protocol.make("gnn", horizon=tiny_cfg.horizon, policy=executor.GNNPolicy(params=tiny_params, cfg=tiny_cfg))
    gnn.begin, gnn.act = jax.jit(gnn.begin), jax.jit(gnn.act)
    return gnn


def _row(cfg, seed=0):
    rng = np.random.default_rng(seed)
    N, L, P = cfg.n_demos, cfg.n_waypoints, cfg.n_points
    poses = np.tile(np.eye(4, dtype=np.float32), (N, L, 1, 1))
    poses[..., :3, 3] = rng.uniform([0.3, -0.2, 0.1], [0.7, 0.2, 0.3], (N, L, 3))
    valid = np.ones((N, L, P), bool)
    valid[..., -5:] = False  # masked-out slots
    return executor.GnnContextRow(points=rng.uniform(0.3, 0.6, (N, L, P, 3)).astype(np.float32), valid=valid,
                                  poses=poses, grips=np.ones((N, L), np.float32), mask=np.ones(N, bool))


def _obs(W, P, seed=1):
    rng = np.random.default_rng(seed)
    ee = np.tile(np.eye(4, dtype=np.float32), (W, 1, 1))
    ee[:, :3, 3] = rng.uniform([0.3, -0.2, 0.1], [0.7, 0.2, 0.3], (W, 3))
    ids = np.ones((W, P), np.int32)
    ids[:, P // 2:] = 2
    return ExecObs(points=jnp.asarray(rng.uniform(0.3, 0.6, (W, P, 3)), jnp.float32), object_id=jnp.asarray(ids),
                   valid=jnp.ones((W, P), bool), ee=jnp.asarray(ee), grip=jnp.ones(W), obj_id=jnp.ones(W, jnp.int32),
                   dest_id=jnp.full(W, 2, jnp.int32), anchor_pts=jnp.zeros((W, 128, 3)),
                   anchor_ok=jnp.zeros((W, 128), bool))


@pytest.mark.slow
def test_gnn_act_shapes_and_finiteness(ex, tiny_cfg):
    """act() returns EE targets [W, H, 4, 4] (rigid, finite, inside the normalisation box around the
    current pose), gripper commands [W, H] in [0, 1], done [W] bool."""
    W = 3
    state = ex.begin(ex.params, ex.set_context(ex.init(W), {w: _row(tiny_cfg) for w in range(W)}),
                     jnp.ones(W, bool), obs := _obs(W, tiny_cfg.n_points))
    state, T, g, done = ex.act(ex.params, state, obs, jnp.ones(W, bool), jax.random.PRNGKey(0))
    assert T.shape == (W, tiny_cfg.horizon, 4, 4) and g.shape == (W, tiny_cfg.horizon) and done.shape == (W,)
    assert done.dtype == bool and bool(jnp.all(jnp.isfinite(T)))
    assert np.all((np.asarray(g) >= 0.0) & (np.asarray(g) <= 1.0))
    R = T[..., :3, :3]
    np.testing.assert_allclose(R @ jnp.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-4)
    rel = geo.relative(obs.ee[:, None], T)     # <= sqrt(3) * 1 cm * (j + 1) from the current pose
    bound = np.sqrt(3) * tiny_cfg.trans_step_m * np.arange(1, tiny_cfg.horizon + 1) + 1e-5
    assert np.all(np.linalg.norm(np.asarray(rel[..., :3, 3]), axis=-1) <= bound)


@pytest.mark.slow
def test_gnn_begin_reencodes_only_the_masked_worlds_and_act_keeps_the_idle_ones(ex, tiny_cfg):
    """set_context + begin with mask [F, T, F]: only world 1's cache changes; act with running
    [T, F, T] moves only those worlds' policy grip."""
    W = 3
    state = ex.set_context(ex.init(W), {w: _row(tiny_cfg, seed=2) for w in range(W)})
    obs = _obs(W, tiny_cfg.n_points)
    state = ex.begin(ex.params, state, jnp.ones(W, bool), obs)
    before = np.asarray(state.cache["cond_k"])
    state = ex.set_context(state, {1: _row(tiny_cfg, seed=5)})
    state = ex.begin(ex.params, state, jnp.array([False, True, False]), obs)
    after = np.asarray(state.cache["cond_k"])
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[2], after[2])
    assert not np.allclose(before[1], after[1])
    idle = dataclasses.replace(state, grip=jnp.full(W, 0.37))
    moved, _, _, _ = ex.act(ex.params, idle, obs, jnp.array([True, False, True]), jax.random.PRNGKey(1))
    assert float(moved.grip[1]) == pytest.approx(0.37)


def test_make_refuses_what_it_cannot_build(tiny_params, tiny_cfg):
    with pytest.raises(ValueError, match="needs a policy"):
        protocol.make("gnn")
    with pytest.raises(ValueError, match="horizon"):
        protocol.make("gnn", horizon=tiny_cfg.horizon + 1, policy=executor.GNNPolicy(params=tiny_params, cfg=tiny_cfg))
    with pytest.raises(ValueError, match="unknown executor"):
        protocol.make("scripted")


@pytest.mark.slow
def test_retarget_context_rows_travel_only_to_their_worlds():
    """A library demo's context row goes to world 1 only; begin registers it there, act follows it
    with targets [W, H, 4, 4] and commands in [0, 1]; a world not running keeps its state."""
    lib = Library.load()
    t = tasks.get_task("container_block")
    sub = t.forward[0]
    demo_id = lib.retrieve(sub.skill, t.object(sub.obj).kind, t.object(sub.dest).kind)[0].id
    ex = protocol.make("retarget", horizon=8)
    W = 3
    state0 = ex.init(W)
    row = ex.context(lib, (demo_id,), t, sub)
    state = ex.set_context(state0, {1: row})
    np.testing.assert_array_equal(np.asarray(state.ctx.T[1]), row.ctx.T)
    for w in (0, 2):
        np.testing.assert_array_equal(np.asarray(state.ctx.T[w]), np.asarray(state0.ctx.T[w]))
    # The demo's own first clouds as the observation: object id 1, destination id 2.
    ctx = row.ctx
    P = 2 * ctx.obj_pts.shape[1]
    pts = np.concatenate([ctx.obj_pts[0], ctx.dest_pts[0]])
    ok = np.concatenate([ctx.obj_ok[0], ctx.dest_ok[0]])
    ids = np.where(ok, np.repeat([1, 2], P // 2), 0).astype(np.int32)
    rep = lambda a: jnp.asarray(np.broadcast_to(a, (W,) + a.shape))  # noqa: E731
    obs = ExecObs(points=rep(pts), object_id=rep(ids), valid=rep(ok), ee=rep(ctx.T[0]), grip=jnp.ones(W),
                  obj_id=jnp.ones(W, jnp.int32), dest_id=jnp.full(W, 2, jnp.int32),
                  anchor_pts=jnp.zeros((W, 128, 3)), anchor_ok=jnp.zeros((W, 128), bool))
    state = jax.jit(ex.begin)(None, state, jnp.array([False, True, False]), obs)
    running = jnp.array([False, True, False])
    new, T, g, done = jax.jit(ex.act)(None, state, obs, running, jax.random.PRNGKey(0))
    assert T.shape == (W, 8, 4, 4) and g.shape == (W, 8) and done.shape == (W,)
    assert np.isfinite(np.asarray(T[1])).all() and np.all((np.asarray(g) >= 0) & (np.asarray(g) <= 1))
    assert float(new.run.clock[1]) > 0 and float(new.run.clock[0]) == float(state.run.clock[0])
    # Registered onto its own clouds, the demo maps onto itself: the first targets lead from its first waypoint.
    assert np.linalg.norm(np.asarray(T[1, 0, :3, 3]) - ctx.T[0][:3, 3]) < 0.03
