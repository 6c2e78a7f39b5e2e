"""Contract tests for policy/pseudo.py and waypoints.py: layout, determinism, targets, waypoints."""

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo, pseudo, waypoints


def test_batch_layout(tiny_batch, tiny_cfg, tiny_pcfg):
    """Shapes and dtypes of one batch (2 tasks, 2 samples) follow the documented layout."""
    _, b = tiny_batch
    N, L, P, T, S = tiny_cfg.n_demos, tiny_cfg.n_waypoints, tiny_cfg.n_points, tiny_cfg.horizon, tiny_pcfg.samples_per_task
    assert b["demo"]["points"].shape == (2, N, L, P, 3) and b["demo"]["valid"].shape == (2, N, L, P)
    assert b["demo"]["T"].shape == (2, N, L, 4, 4) and b["demo"]["g"].shape == (2, N, L)
    assert b["demo"]["mask"].shape == (2, N) and b["demo"]["mask"].dtype == bool
    assert b["cur"]["points"].shape == (2, S, P, 3) and b["cur"]["g"].shape == (2, S)
    assert b["T_gt"].shape == (2, S, T, 4, 4) and b["g_gt"].shape == (2, S, T)
    assert bool(jnp.all(b["demo"]["mask"][:, 0]))
    for x in jax.tree.leaves(b):
        assert bool(jnp.all(jnp.isfinite(x))) if jnp.issubdtype(x.dtype, jnp.floating) else True
    assert set(np.unique(np.asarray(b["demo"]["g"]))) <= {-1.0, 1.0}
    assert set(np.unique(np.asarray(b["g_gt"]))) <= {-1.0, 1.0}


def test_same_key_same_batch(tiny_batch):
    """The generator is deterministic in its key and different keys give different tasks."""
    gen, b = tiny_batch
    again = gen(jax.random.PRNGKey(0))
    for x, y in zip(jax.tree.leaves(b), jax.tree.leaves(again)):
        np.testing.assert_array_equal(x, y)
    other = gen(jax.random.PRNGKey(1))
    assert not np.allclose(other["cur"]["points"], b["cur"]["points"])


def test_targets_respect_the_step_spacing(tiny_batch, tiny_cfg):
    """Consecutive targets are at most 1 cm / 3 deg apart (plus float slack): the normalisation box."""
    gen, _ = tiny_batch
    for seed in range(3):
        b = gen(jax.random.PRNGKey(seed))
        T = b["T_gt"]
        prev = jnp.concatenate([jnp.broadcast_to(jnp.eye(4), T[:, :, :1].shape), T[:, :, :-1]], 2)
        d = geo.relative(prev, T)
        assert float(jnp.max(jnp.linalg.norm(d[..., :3, 3], axis=-1))) <= tiny_cfg.trans_step_m * 1.01 + 1e-5
        assert float(jnp.max(geo.rot_angle(d[..., :3, :3]))) <= np.deg2rad(tiny_cfg.rot_step_deg) * 1.01 + 1e-4


def test_demo_clouds_are_in_the_ee_frame(tiny_batch):
    """A demo cloud moved back to the world by its EE pose lies on the table side (z >= ~0)."""
    _, b = tiny_batch
    world = geo.transform(b["demo"]["T"][..., None, :, :], b["demo"]["points"][..., None, :, :])[..., 0, :, :]
    valid = b["demo"]["valid"]
    z = np.asarray(world[..., 2])[np.asarray(valid)]
    assert z.min() > -0.05  # objects rest on z = 0; carried objects are above it


def test_final_pose_padding(tiny_bank, tiny_cfg, tiny_pcfg):
    """Past the last step of a demo the state stays at the final pose and grip (target padding)."""
    ids, present = jnp.array([0, 1, 2]), jnp.array([True, True, False])

    @jax.jit
    def run(key):
        prog = pseudo.sample_program(key, tiny_bank, ids, 2, 1, tiny_pcfg)
        demo = pseudo.make_demo(jax.random.fold_in(key, 1), tiny_bank, ids, present, prog, tiny_cfg, tiny_pcfg)
        n = demo["length"]
        last = pseudo.state_at(demo, n - 1)[:2]
        after = pseudo.state_at(demo, n + 5)[:2]
        return n, last, after

    n, (T_last, g_last), (T_after, g_after) = run(jax.random.PRNGKey(3))
    assert 1 < int(n) <= tiny_pcfg.t_max
    np.testing.assert_allclose(T_after, T_last, atol=1e-6)
    assert float(g_after) == float(g_last)


def test_waypoints_keep_start_end_and_toggles():
    """select() returns sorted indices with 0, the last step and every grip change."""
    n = 40
    poses = jax.vmap(lambda i: geo.translation(jnp.array([0.01 * i, 0.0, 0.0])))(jnp.arange(64.0))
    grips = jnp.where((jnp.arange(64) >= 12) & (jnp.arange(64) < 30), -1.0, 1.0)
    idx = np.asarray(waypoints.select(poses, grips, jnp.array(n), 10))
    assert idx.shape == (10,) and np.all(np.diff(idx) >= 0)
    assert {0, n - 1, 12, 30} <= set(idx.tolist()) and idx.max() < n
    assert len(set(idx.tolist())) == 10  # spread: no repeats when the demo is long enough


def test_waypoints_keep_every_mandatory_index_when_they_fill_all_slots():
    """With exactly n mandatory indices (start, end, n - 2 grip changes) all of them are chosen:
    the spread picks must never outrank a mandatory one (they did on the first pick once)."""
    poses = jax.vmap(lambda i: geo.translation(jnp.array([0.01 * i, 0.0, 0.0])))(jnp.arange(200.0))
    grips = jnp.where((jnp.arange(200) >= 44) & (jnp.arange(200) < 119), -1.0, 1.0)
    idx = np.asarray(waypoints.select(poses, grips, jnp.array(179), 4))
    assert idx.tolist() == [0, 44, 119, 178]
