"""Issue 13 pseudo-data fixes: random valid point counts, plans that fit the buffer, grip holds,
hook grips, lid open / close tasks on the new hollow fixtures of the mesh bank."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import geometry as geo, meshes, pseudo


@pytest.fixture(scope="module")
def lid_bank():
    """One mesh of every kind (the new container, tray, hingebox and lid included)."""
    return pseudo.bank_to_device(meshes.build(n_meshes=len(meshes.KINDS), n_surface=128, n_queries=64, seed=1))


@pytest.mark.slow
def test_training_clouds_have_random_valid_counts(tiny_bank, tiny_cfg, tiny_pcfg):
    """Live and demo clouds keep a random number of valid points within [lo, hi] (they held
    every visible point up to P before), and the counts spread over that range."""
    pcfg = dataclasses.replace(tiny_pcfg, valid_points_lo=8, valid_points_hi=40)
    b = jax.jit(lambda k: pseudo.sample_batch(k, tiny_bank, 6, tiny_cfg, pcfg))(jax.random.PRNGKey(3))
    cur = np.asarray(b["cur"]["valid"]).sum(-1).ravel()
    dem = np.asarray(b["demo"]["valid"]).sum(-1).ravel()
    assert cur.max() <= 40 and dem.max() <= 40 and dem.min() >= 1
    assert len(np.unique(dem)) >= 5 and len(np.unique(cur)) >= 3


@pytest.mark.slow
def test_no_task_is_cut_by_the_buffer(tiny_bank, tiny_cfg):
    """The default 256-step buffer and 25-step grip holds: every task marked ok has all its demos
    within t_max (nothing cut mid-motion; long plans start closer), and almost all tasks are ok."""
    pcfg = pseudo.PseudoConfig(samples_per_task=1)
    b = jax.jit(lambda k: pseudo.sample_batch(k, tiny_bank, 64, tiny_cfg, pcfg))(jax.random.PRNGKey(0))
    need, ok = np.asarray(b["need"]), np.asarray(b["ok"])
    assert np.all(need[ok] <= pcfg.t_max)
    assert ok.mean() >= 0.9, ok.mean()


@pytest.mark.slow
def test_long_plan_starts_closer_instead_of_overrunning(tiny_bank, tiny_cfg):
    """A plan whose first move alone overruns the buffer is shortened there: its length fits, the
    first waypoint is still reached, and the first step is still <= 1 cm / 3 deg."""
    pcfg = pseudo.PseudoConfig(t_max=40, grip_hold_steps=2, start_lo=(0.3, -0.3, 0.6), start_hi=(0.3, -0.3, 0.6))
    key = jax.random.PRNGKey(1)
    ids = jnp.array([0, 1, 2])
    present = jnp.array([True, False, False])
    prog = pseudo.sample_program(key, tiny_bank, ids, 1, 0, pcfg)
    demo = pseudo.make_demo(key, tiny_bank, ids, present, prog, tiny_cfg, pcfg)
    assert bool(demo["fits"]) and int(demo["length"]) == int(demo["need"]) <= 40
    T, _ = pseudo.dense_track(demo, pcfg.t_max)
    d = np.linalg.norm(np.diff(np.asarray(T[:, :3, 3]), axis=0), axis=-1)
    assert d.max() <= tiny_cfg.trans_step_m + 1e-5
    n0 = int(demo["n"][0])
    np.testing.assert_allclose(T[n0], demo["T1"][0], atol=1e-5)


@pytest.mark.slow
def test_grip_toggle_holds_the_pose(tiny_bank, tiny_cfg):
    """A grasp closes and then holds still for grip_hold_steps steps before lifting."""
    pcfg = pseudo.PseudoConfig(t_max=256, grip_hold_steps=7)
    key = jax.random.PRNGKey(2)
    ids = jnp.array([0, 1, 2])
    prog = pseudo.sample_program(key, tiny_bank, ids, 1, 0, pcfg)
    demo = pseudo.make_demo(key, tiny_bank, ids, jnp.array([True, False, False]), prog, tiny_cfg, pcfg)
    T, g = pseudo.dense_track(demo, pcfg.t_max)
    g = np.asarray(g)
    t_close = int(np.nonzero(np.diff(g) < 0)[0][0]) + 1        # first closed step
    still = np.asarray(T[t_close:t_close + 7, :3, 3])
    assert np.abs(still - still[0]).max() < 1e-6
    assert np.all(g[t_close:t_close + 7] < 0)


def test_partial_grip_programs(tiny_bank):
    """With p_partial_grip = 1 every template close is the hook grip -0.6."""
    pcfg = pseudo.PseudoConfig(p_partial_grip=1.0)
    ids = jnp.array([0, 1, 2])
    prog = pseudo.sample_program(jax.random.PRNGKey(0), tiny_bank, ids, 2, 1, pcfg)
    closes = np.asarray(prog["grip"])[np.asarray(prog["grip"]) < 0]
    np.testing.assert_allclose(closes, -0.6, atol=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lid_task_opens_or_closes_a_lid_on_its_base(lid_bank, tiny_cfg, seed):
    """The lid template puts a lid plate on a hollow base and turns it about the hinge: a closing
    task starts >= 35 deg open and ends flat; an opening one starts flat and ends >= 35 deg open."""
    pcfg = pseudo.PseudoConfig(t_max=256, grip_hold_steps=4, wp_noise_deg=0.0, wp_noise_m=0.0, capture_radius_m=0.05)
    kinds = np.asarray(lid_bank["kind"])
    base = int(np.nonzero(kinds == meshes.KINDS.index("container"))[0][0])
    lid = int(np.nonzero(kinds == meshes.KINDS.index("lid"))[0][0])
    ids = jnp.array([base, lid, 0])
    present = jnp.array([True, True, False])
    key = jax.random.PRNGKey(seed)
    prog = pseudo.sample_program(key, lid_bank, ids, 2, 4, pcfg)
    demo = pseudo.make_demo(key, lid_bank, ids, present, prog, tiny_cfg, pcfg)
    _, _, objs0, _, _ = pseudo.state_at(demo, jnp.asarray(0))
    _, _, objs1, _, _ = pseudo.state_at(demo, demo["length"] - 1)
    tilt = lambda o: float(np.rad2deg(geo.rot_angle(o[0, :3, :3].T @ o[1, :3, :3])))  # noqa: E731
    np.testing.assert_allclose(float(objs0[1, 2, 3]) if tilt(objs0) < 1 else float(objs1[1, 2, 3]),
                               float(lid_bank["extents"][base, 2]), atol=1e-4)     # the closed lid sits on top
    if abs(float(prog["lid0"])) > 0:      # closing (signed angle)
        assert tilt(objs0) >= 35 and tilt(objs1) < 1.0
    else:
        assert tilt(objs0) < 1e-3 and tilt(objs1) >= 35
