"""policy.rows.update_rows: the masked rows get fn's result, the others stay bit for bit, any count."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.envs.rows import first_matches
from radar_mjx.policy.rows import default_rows, update_rows


def _fn(x, y):
    """A per-world step with a reduction and a matmul, shaped like one row of `current`."""
    return {"a": jnp.tanh(x @ x.T).sum(0) + y, "b": (x * y).max()}


@pytest.mark.parametrize("n_masked", [0, 1, 3, 8, 9, 20])
def test_masked_rows_match_the_full_vmap_and_the_others_are_kept(n_masked):
    W = 20
    rng = np.random.default_rng(n_masked)
    x = jnp.asarray(rng.normal(size=(W, 5, 4)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(W,)), jnp.float32)
    cur = {"a": jnp.asarray(rng.normal(size=(W, 5)), jnp.float32), "b": jnp.full((W,), -7.0)}
    mask = np.zeros(W, bool)
    mask[rng.choice(W, n_masked, replace=False)] = True
    got = jax.jit(lambda m, x, y, c: update_rows(_fn, m, (x, y), c, rows=4))(jnp.asarray(mask), x, y, cur)
    full = jax.vmap(_fn)(x, y)
    for k in cur:
        g, f, c = np.asarray(got[k]), np.asarray(full[k]), np.asarray(cur[k])
        np.testing.assert_allclose(g[mask], f[mask], rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(g[~mask], c[~mask])


def test_rows_are_capped_by_the_world_count():
    assert default_rows(3) == 3 and default_rows(64) == 8 and default_rows(4096) == 128
    W = 3
    got = update_rows(lambda v: v * 2, jnp.ones(W, bool), (jnp.arange(W, dtype=jnp.float32),), jnp.zeros(W), rows=16)
    np.testing.assert_array_equal(np.asarray(got), [0.0, 2.0, 4.0])


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.5, 1.0])
@pytest.mark.parametrize("N,n", [(512, 128), (512, 512), (16, 10)])
def test_first_matches_is_the_stable_argsort_prefix(frac, N, n):
    for seed in range(5):
        m = np.random.default_rng(seed).uniform(size=N) < frac
        np.testing.assert_array_equal(np.asarray(first_matches(jnp.asarray(m), n)),
                                      np.argsort(~m, kind="stable")[:n])
