"""Contract tests for policy/diffusion.py: labels -> x0 -> Kabsch recovers the target, schedule, DDIM."""

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import diffusion, geometry as geo
from radar_mjx.policy.config import IPConfig

_TOLERANCE = 1e-5  # research note pitfall 8 (measured there: 2e-7)
_CFG = IPConfig()


def _actions(key, scale=1.0):
    """Random relative actions [8, 4, 4] inside the per-step box (1 cm, 3 deg times j + 1)."""
    x = jax.random.uniform(key, (8, 6), minval=-scale, maxval=scale)
    return diffusion.denormalise(x, _CFG)


def test_flow_labels_decode_to_the_target():
    """labels(T_noisy, T_gt) -> x0 keypoints -> Kabsch -> T_noisy T = T_gt (< 1e-5), grip exact."""
    for i in range(4):
        k1, k2, k3 = jax.random.split(jax.random.PRNGKey(i), 3)
        T_gt, T_noisy = _actions(k1, 0.9), _actions(k2)
        g_gt = jnp.where(jax.random.uniform(k3, (8,)) < 0.5, 1.0, -1.0)
        labels = diffusion.flow_labels(T_noisy, T_gt, g_gt, _CFG)
        assert labels.shape == (8, 6, 7)
        T_x0, g_x0 = diffusion.pred_to_pose(T_noisy, labels, _CFG)
        np.testing.assert_allclose(T_x0, T_gt, atol=_TOLERANCE)
        np.testing.assert_allclose(g_x0, g_gt, atol=1e-6)


def test_labels_are_normalised_per_horizon_step():
    """A motion of one full step (1 cm (j+1)) in x gives a translation label of 0.5 at every j."""
    j = jnp.arange(1, 9, dtype=jnp.float32)
    T_gt = jax.vmap(lambda d: geo.translation(jnp.array([d, 0.0, 0.0])))(0.01 * j)
    labels = diffusion.flow_labels(jnp.broadcast_to(jnp.eye(4), (8, 4, 4)), T_gt, jnp.ones(8), _CFG)
    np.testing.assert_allclose(labels[..., 0], 0.5, atol=1e-6)
    np.testing.assert_allclose(labels[..., 3:6], 0.0, atol=1e-6)


def test_normalise_round_trip_and_box():
    """denormalise(normalise(T)) = T; the box edge of step j is 1 cm (j+1) and 3 deg (j+1)."""
    T = _actions(jax.random.PRNGKey(5))
    np.testing.assert_allclose(diffusion.denormalise(diffusion.normalise(T, _CFG), _CFG), T, atol=1e-6)
    x = jnp.zeros((8, 6)).at[:, 0].set(1.0)
    np.testing.assert_allclose(diffusion.denormalise(x, _CFG)[:, 0, 3], 0.01 * np.arange(1, 9), atol=1e-7)


def test_ddim_timesteps_and_schedule():
    """K = 4 of 100: leading 75, 50, 25, 0; trailing 99, 74, 49, 24; squaredcos alpha-bar decreases."""
    assert diffusion.ddim_timesteps(4, 100, "leading").tolist() == [75, 50, 25, 0]
    assert diffusion.ddim_timesteps(4, 100, "trailing").tolist() == [99, 74, 49, 24]
    ac = diffusion.alphas_cumprod(100)
    assert ac[0] > 0.999 and ac[-1] < 1e-3 and np.all(np.diff(ac) < 0)


def test_sampler_with_an_oracle_returns_the_target():
    """A denoiser that returns the exact labels of a fixed target makes DDIM land on it."""
    T_gt = _actions(jax.random.PRNGKey(7), 0.8)
    g_gt = jnp.array([1.0, 1, 1, -1, -1, -1, -1, -1])
    oracle = lambda Tn, gn, k: diffusion.flow_labels(Tn, T_gt, g_gt, _CFG)  # noqa: E731
    for mode in ("ddim", "x0"):
        T, g = diffusion.sample(oracle, jax.random.PRNGKey(0), _CFG, num_steps=4, mode=mode)
        np.testing.assert_allclose(T, T_gt, atol=1e-4)
        np.testing.assert_array_equal(g, g_gt)
