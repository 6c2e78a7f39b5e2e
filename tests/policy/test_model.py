"""Contract tests for policy/model.py and graph.py: parameter tree, masks, caching split, overfit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import config, graph, model


def test_param_tree_shapes_at_the_spec_size():
    """IP-S sizes (research note 9.1): D = 256, 8 heads, 191-d node inputs, 63/126/189-d edges, ~7.4M."""
    cfg = config.IPConfig()
    shapes = jax.eval_shape(lambda k: model.init(k, cfg), jax.random.PRNGKey(0))
    s = jax.tree.map(lambda x: x.shape, shapes)
    pol = s["policy"]
    assert pol["in_s"]["w"] == (128 + 63, 256)
    assert pol["in_g"]["w"] == (112 + 16 + 63, 256)
    assert pol["emb"]["table"] == (6 * 9, 112)
    assert set(pol["sigma"]) == {"layer0", "layer1"}
    assert set(pol["sigma"]["layer0"]) == {"ss", "sg", "gg", "skip_s", "skip_g", "mlp_s", "mlp_g"}
    assert set(pol["phi"]["layer0"]) == {"ss", "sg", "demo", "cond", "skip_s", "skip_g", "mlp_s", "mlp_g"}
    assert set(pol["psi"]["layer0"]) == {"ss", "sg", "ta", "rc", "skip_s", "skip_g", "mlp_s", "mlp_g"}
    assert pol["sigma"]["layer0"]["ss"]["e"] == (63, 256)
    assert pol["phi"]["layer1"]["demo"]["e"] == (189, 256) and pol["psi"]["layer0"]["rc"]["e"] == (189, 256)
    assert pol["psi"]["layer0"]["ta"]["e"] == (126, 256)
    assert "e" not in pol["phi"]["layer0"]["cond"] and pol["phi"]["layer0"]["cond"]["c"] == (256,)
    assert pol["head_t"]["l1"]["w"] == (256 // 2, 3) and pol["head_g"]["l1"]["w"] == (128, 1)
    n_pol = sum(int(np.prod(x)) for x in jax.tree.leaves(s["policy"], is_leaf=lambda x: isinstance(x, tuple)))
    n_enc = sum(int(np.prod(x)) for x in jax.tree.leaves(s["encoder"], is_leaf=lambda x: isinstance(x, tuple)))
    assert 6.5e6 < n_pol < 8e6 and 1.0e5 < n_enc < 1.6e5


def _one(tiny_batch, i=0, s=0):
    _, batch = tiny_batch
    task = jax.tree.map(lambda x: x[i], batch)
    cur = jax.tree.map(lambda x: x[s], task["cur"])
    return task, cur


@pytest.fixture(scope="module")
def apply_fn(tiny2_params, tiny2_cfg):
    """One compiled full forward (two layers per sub-network) shared by the tests below."""
    return jax.jit(lambda b: model.apply(tiny2_params, b, cfg=tiny2_cfg))


@pytest.mark.slow
def test_masked_demo_does_not_reach_the_output(apply_fn, tiny_batch):
    """With demo_mask = [True, False], changing the second demo changes nothing; unmasked, it does."""
    task, cur = _one(tiny_batch)
    demo = dict(task["demo"], mask=jnp.array([True, False]))
    other = dict(demo, points=demo["points"].at[1].multiply(-1.0), g=demo["g"].at[1].set(-demo["g"][1]))

    def run(d):
        return apply_fn({"demo": d, "cur": cur, "T_noisy": task["T_gt"][0], "g_noisy": task["g_gt"][0],
                         "k": jnp.array(10)})

    np.testing.assert_allclose(run(demo), run(other), atol=1e-5)
    both = dict(demo, mask=jnp.array([True, True]))
    assert float(jnp.max(jnp.abs(run(both) - run(dict(other, mask=both["mask"]))))) > 1e-4


def test_diffusion_step_k_reaches_the_output(apply_fn, tiny_batch):
    """The k embedding is really fed (fixing the official quirk): k = 5 and k = 90 differ."""
    task, cur = _one(tiny_batch)
    b = {"demo": task["demo"], "cur": cur, "T_noisy": task["T_gt"][0], "g_noisy": task["g_gt"][0]}
    assert float(jnp.max(jnp.abs(apply_fn(dict(b, k=jnp.array(5))) - apply_fn(dict(b, k=jnp.array(90)))))) > 1e-4


def test_attention_mask_and_constant_edge_bias(tiny_cfg):
    """A fully masked destination gets zeros (no softmax over nothing); the cond constant is a bias."""
    cfg = tiny_cfg
    p = graph.attn_init(jax.random.PRNGKey(0), cfg, None, const_edge=True)
    p["c"] = jnp.ones((cfg.hidden,))
    xq = jax.random.normal(jax.random.PRNGKey(1), (3, cfg.hidden))
    xkv = jax.random.normal(jax.random.PRNGKey(2), (5, cfg.hidden))
    mask = jnp.array([[True] * 5, [True, False, False, False, False], [False] * 5])
    out = graph.attention(p, xq, xkv, cfg, mask=mask)
    np.testing.assert_allclose(out[2], 0.0)
    # one valid source: softmax weight 1 on it, so out = v_0 + c
    _, v = graph.project_kv(p, xkv, cfg)
    np.testing.assert_allclose(out[1], v[0].reshape(-1) + 1.0, atol=1e-5)


