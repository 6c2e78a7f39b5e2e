"""Contract tests for policy/executor.py on a random tiny model (the shipped-weights test comes later)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import executor, geometry as geo


@pytest.fixture(scope="module")
def ex(tiny_params, tiny_cfg):
    return executor.GNNExecutor(params=tiny_params, cfg=tiny_cfg)


def _ctx(cfg, W=None, seed=0):
    rng = np.random.default_rng(seed)
    N, L, P = cfg.n_demos, cfg.n_waypoints, cfg.n_points
    lead = () if W is None else (W,)
    poses = np.tile(np.eye(4, dtype=np.float32), lead + (N, L, 1, 1))
    poses[..., :3, 3] = rng.uniform([0.3, -0.2, 0.1], [0.7, 0.2, 0.3], lead + (N, L, 3))
    ids = np.ones(lead + (N, L, P), np.int32)
    ids[..., -5:] = 0  # masked-out slots
    return executor.DemoContext(points=rng.uniform(0.3, 0.6, lead + (N, L, P, 3)).astype(np.float32),
                                object_id=ids, poses=poses, grips=np.ones(lead + (N, L), np.float32))


def _obs(cfg, W, seed=1):
    rng = np.random.default_rng(seed)
    ee = np.tile(np.eye(4, dtype=np.float32), (W, 1, 1))
    ee[:, :3, 3] = rng.uniform([0.3, -0.2, 0.1], [0.7, 0.2, 0.3], (W, 3))
    return executor.Observation(points=rng.uniform(0.3, 0.6, (W, cfg.n_points, 3)).astype(np.float32),
                                valid=np.ones((W, cfg.n_points), bool), ee_pose=ee, grip=np.ones(W, np.float32))


def test_act_shapes_and_finiteness(ex, tiny_cfg):
    """act() returns EE targets [W, H, 4, 4] (rigid, finite), grips [W, H] in [-1, 1], done [W] bool."""
    W = 3
    ex.begin(_ctx(tiny_cfg), W)
    obs = _obs(tiny_cfg, W)
    T, g, done = ex.act(obs, jax.random.PRNGKey(0))
    assert T.shape == (W, tiny_cfg.horizon, 4, 4) and g.shape == (W, tiny_cfg.horizon) and done.shape == (W,)
    assert done.dtype == bool and bool(jnp.all(jnp.isfinite(T)))
    assert np.all(np.abs(np.asarray(g)) <= 1.0)
    R = T[..., :3, :3]
    np.testing.assert_allclose(R @ jnp.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-4)
    # targets stay inside the normalisation box around the current pose: <= sqrt(3) * 1 cm * (j + 1)
    rel = geo.relative(jnp.asarray(obs.ee_pose)[:, None], T)
    bound = np.sqrt(3) * tiny_cfg.trans_step_m * np.arange(1, tiny_cfg.horizon + 1) + 1e-5
    assert np.all(np.linalg.norm(np.asarray(rel[..., :3, 3]), axis=-1) <= bound)


def test_begin_per_world_context_and_mask(ex, tiny_cfg):
    """begin() takes a per-world context; a bool mask replaces only those worlds' caches."""
    W = 3
    ex.begin(_ctx(tiny_cfg, W=W, seed=2), W)
    before = jax.tree.map(np.asarray, ex.cache)
    ex.begin(_ctx(tiny_cfg, seed=5), np.array([False, True, False]))
    after = jax.tree.map(np.asarray, ex.cache)
    k0, k1 = before["cond_k"], after["cond_k"]
    np.testing.assert_array_equal(k0[0], k1[0])
    np.testing.assert_array_equal(k0[2], k1[2])
    assert not np.allclose(k0[1], k1[1])
    T, _, _ = ex.act(_obs(tiny_cfg, W), jax.random.PRNGKey(1))
    assert T.shape[0] == W


def test_act_before_begin_is_refused(tiny_params, tiny_cfg):
    """act() without a cached context raises instead of acting on garbage."""
    fresh = executor.GNNExecutor(params=tiny_params, cfg=tiny_cfg)
    with pytest.raises(RuntimeError, match="begin"):
        fresh.act(_obs(tiny_cfg, 2), jax.random.PRNGKey(0))
