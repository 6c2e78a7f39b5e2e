"""Contract tests for policy/optim.py: AdamW step by hand, schedule, clipping, tree checks."""

import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import optim

# float32: 1 - 0.999**2 = 0.001999 carries ~3e-5 relative rounding, ~2e-6 in the step-2 params.
_TOLERANCE = 1e-5


def test_adamw_matches_hand_computed_two_steps():
    """Two AdamW steps equal the numbers worked out by hand (decay on "w" only, lr 0.1, wd 0.01)."""
    params = {"w": jnp.array([[1.0, -2.0]]), "b": jnp.array([0.5])}
    init, update = optim.adamw(0.1, b1=0.9, b2=0.999, eps=1e-8, weight_decay=0.01, clip_norm=None)
    state = init(params)
    # Step 1, g = (0.1, -0.3 | 0.2): m = 0.1 g, v = 0.001 g^2, bias-corrected m/(1-0.9) = g and
    # v/(1-0.999) = g^2, so the Adam direction is g/|g| = sign(g) (up to eps/|g| ~ 1e-7).
    #   w0 = 1 - 0.1 * (1 + 0.01 * 1)       = 0.899
    #   w1 = -2 - 0.1 * (-1 + 0.01 * -2)    = -1.898
    #   b  = 0.5 - 0.1 * 1 (no decay)       = 0.4
    g1 = {"w": jnp.array([[0.1, -0.3]]), "b": jnp.array([0.2])}
    params, state, stats = update(g1, state, params)
    np.testing.assert_allclose(params["w"], [[0.899, -1.898]], atol=_TOLERANCE)
    np.testing.assert_allclose(params["b"], [0.4], atol=_TOLERANCE)
    np.testing.assert_allclose(stats["lr"], 0.1)
    # Step 2, g = (0.2, 0.1 | -0.2); bias corrections 1 - 0.9^2 = 0.19 and 1 - 0.999^2 = 0.001999.
    #   w0: m = 0.09*0.1 + 0.1*0.2 = 0.029,     v = 0.000999*0.01 + 0.001*0.04 = 4.999e-5
    #       mhat = 0.1526316, vhat = 0.0250075, step = 0.1526316 / 0.1581376 = 0.9651820
    #       w0 = 0.899 - 0.1 * (0.9651820 + 0.01 * 0.899) = 0.8015828
    #   w1: m = -0.027 + 0.01 = -0.017,         v = 0.000999*0.09 + 0.001*0.01 = 9.991e-5
    #       mhat = -0.0894737, vhat = 0.0499800, step = -0.4002186
    #       w1 = -1.898 - 0.1 * (-0.4002186 + 0.01 * -1.898) = -1.8560801
    #   b:  m = 0.018 - 0.02 = -0.002,          v = 0.000999*0.04 + 0.001*0.04 = 7.996e-5
    #       mhat = -0.0105263, vhat = 0.04, step = -0.0526316;  b = 0.4 + 0.0052632 = 0.4052632
    g2 = {"w": jnp.array([[0.2, 0.1]]), "b": jnp.array([-0.2])}
    params, state, _ = update(g2, state, params)
    np.testing.assert_allclose(params["w"], [[0.8015828, -1.8560801]], atol=_TOLERANCE)
    np.testing.assert_allclose(params["b"], [0.4052632], atol=_TOLERANCE)
    assert int(state["count"]) == 2


def test_clipping_scales_to_the_global_norm():
    """With clip 1, gradients of global norm 5 are scaled by 1/5 before the moments."""
    params = {"w": jnp.zeros((2,)), "b": jnp.zeros((1,))}
    init, update = optim.adamw(1.0, weight_decay=0.0, clip_norm=1.0)
    g = {"w": jnp.array([3.0, 0.0]), "b": jnp.array([4.0])}  # norm 5
    _, state, stats = update(g, init(params), params)
    np.testing.assert_allclose(stats["grad_norm"], 5.0, rtol=1e-6)
    # mu = (1 - 0.9) * g / 5
    np.testing.assert_allclose(state["mu"]["w"], [0.06, 0.0], rtol=1e-5)
    np.testing.assert_allclose(state["mu"]["b"], [0.08], rtol=1e-5)


def test_mismatched_gradient_tree_is_refused():
    """A gradient tree with another structure raises TypeError, naming the gradient tree."""
    params = {"a": jnp.zeros(2), "b": jnp.zeros(2)}
    init, update = optim.adamw(0.1)
    with pytest.raises(TypeError, match="gradient"):
        update({"a": jnp.zeros(2)}, init(params), params)


def test_decay_mask_covers_weights_only():
    """Decay applies to "w" and "e" leaves, not to biases, norm gains or embedding tables."""
    tree = {"l0": {"w": 0, "b": 0}, "n0": {"g": 0, "b": 0}, "emb": {"table": 0}, "att": {"e": 0, "c": 0}}
    mask = optim.default_decay_mask(tree)
    assert mask == {"l0": {"w": True, "b": False}, "n0": {"g": False, "b": False}, "emb": {"table": False},
                    "att": {"e": True, "c": False}}


def test_warmup_cosine_endpoints():
    """Linear warm-up to the peak, cosine to the final value at total_steps, flat after."""
    lr = optim.warmup_cosine(1e-3, 10, 110, 1e-5)
    np.testing.assert_allclose(lr(0), 1e-4, rtol=1e-6)  # (0 + 1) / 10 * peak
    np.testing.assert_allclose(lr(10), 1e-3, rtol=1e-6)
    np.testing.assert_allclose(lr(60), 0.5 * (1e-3 + 1e-5), rtol=1e-5)  # half-way: the mean
    np.testing.assert_allclose(lr(110), 1e-5, rtol=1e-5)
    np.testing.assert_allclose(lr(500), 1e-5, rtol=1e-5)
