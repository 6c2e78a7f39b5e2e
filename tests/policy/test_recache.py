"""The factory tick's context cache: only the worlds that begin are re-encoded."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import executor


def _ctx(cfg, W, seed):
    rng = np.random.default_rng(seed)
    N, L, P = cfg.n_demos, cfg.n_waypoints, cfg.n_points
    poses = np.tile(np.eye(4, dtype=np.float32), (W, N, L, 1, 1))
    poses[..., :3, 3] = rng.uniform([0.3, -0.2, 0.1], [0.6, 0.2, 0.3], (W, N, L, 3))
    return {"points": jnp.asarray(rng.uniform(0.3, 0.6, (W, N, L, P, 3)).astype(np.float32)),
            "valid": jnp.asarray(rng.uniform(size=(W, N, L, P)) < 0.8), "poses": jnp.asarray(poses),
            "grips": jnp.asarray(np.where(rng.uniform(size=(W, N, L)) < 0.5, 1.0, -0.6).astype(np.float32)),
            "mask": jnp.ones((W, N), bool)}


@pytest.mark.slow
def test_recache_rows_equals_full_encoding_for_beginners_only(tiny_cfg, tiny_params):
    """Rows that begin get exactly the full re-encoding of their new context; the others keep
    their old cache bit for bit (5 worlds, 3 begin, 2 rows per pass: a partial last pass)."""
    W = 5
    full = jax.jit(jax.vmap(lambda c: executor.context_cache(tiny_params, c, tiny_cfg)))
    old = full(_ctx(tiny_cfg, W, 0))
    new_ctx = _ctx(tiny_cfg, W, 1)
    want_new = full(new_ctx)
    begin = jnp.array([False, True, False, True, True])
    fn = jax.jit(lambda c, b, o: executor.recache_rows(tiny_params, c, b, o, tiny_cfg, rows=2))
    got = fn(new_ctx, begin, old)
    for a, n, o in zip(jax.tree.leaves(got), jax.tree.leaves(want_new), jax.tree.leaves(old)):
        a, n, o = np.asarray(a), np.asarray(n), np.asarray(o)
        b = np.asarray(begin)
        np.testing.assert_allclose(a[b], n[b], atol=1e-5, rtol=1e-5)
        np.testing.assert_array_equal(a[~b], o[~b])
    # Nobody begins: the caches come back unchanged.
    same = fn(new_ctx, jnp.zeros(W, bool), old)
    for a, o in zip(jax.tree.leaves(same), jax.tree.leaves(old)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(o))
