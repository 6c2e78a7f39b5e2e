"""Issue 22 finding 1: grip holds are short in all training data, and the executor settles the
fingers itself with a done rule that needs consecutive still chunks outside a settle."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import demos, executor, protocol, pseudo
from radar_mjx.policy.protocol import ExecObs

TASKDATA = Path(__file__).resolve().parents[2] / "policy" / "assets" / "taskdata.npz"


def _hold_frac(demo_set):
    m = demos.hold_mask(demo_set)
    L = demo_set["length"]
    return float(np.mean([m[d, :L[d]].mean() for d in range(len(L))]))


def _demo_holds(bank, cfg, pcfg, n_tasks=36):
    """Per demo of n_tasks programs (every family in turn): steps whose EE does not move to the
    next step before the end (a grip hold), and the demo's length."""
    def one(key, kind):
        ids = jax.random.randint(key, (3,), 0, bank["points"].shape[0])
        prog = pseudo.sample_program(key, bank, ids, 3, kind, pcfg)
        demo = pseudo.make_demo(jax.random.fold_in(key, 1), bank, ids, jnp.ones(3, bool), prog, cfg, pcfg)
        T, _ = pseudo.dense_track(demo, pcfg.t_max)
        still = jax.vmap(pseudo.still_step)(T[:-1], T[1:]) & (jnp.arange(pcfg.t_max - 1) < demo["length"] - 1)
        return jnp.sum(still), demo["length"]

    keys = jax.random.split(jax.random.PRNGKey(4), n_tasks)
    return jax.jit(jax.vmap(one))(keys, jnp.arange(n_tasks) % 6)


@pytest.mark.slow
def test_pseudo_demos_rarely_sit_in_a_grip_hold(tiny_bank, tiny_cfg):
    """With the default config a live sample (a uniform step of a demo) sits in a hold (the EE
    still to the next step) ~1 step per toggle; the old 25-step holds made it 16-19 %."""
    pcfg = pseudo.PseudoConfig(t_max=128)
    holds, length = (np.asarray(x) for x in _demo_holds(tiny_bank, tiny_cfg, pcfg))
    frac = float(np.mean(holds / length))
    assert frac < 0.04, frac
    assert holds.sum() > 0           # the toggles themselves are still there


def test_real_demo_waits_shrink_to_the_toggle():
    """The task data's waits at grip toggles (~10 slow steps each, 9 % of steps) keep 1-2 steps:
    same toggles, same ends, no step over 1 cm / 3 deg."""
    d = demos.load(TASKDATA)
    c = demos.compress_waits(d)
    assert _hold_frac(d) > 0.05 and _hold_frac(c) < 0.02
    for i in range(len(d["length"])):
        n, m = int(d["length"][i]), int(c["length"][i])
        assert m < n or len(demos.toggles(d["grips"][i, :n])) == 0
        np.testing.assert_array_equal(d["grips"][i, demos.toggles(d["grips"][i, :n])],
                                      c["grips"][i, demos.toggles(c["grips"][i, :m])])
        np.testing.assert_allclose(c["poses"][i, [0, m - 1]], d["poses"][i, [0, n - 1]])
        assert demos.step_sizes(c["poses"][i, :m].astype(np.float64)).max() <= 1.0 + 1e-6
        runs = demos.wait_runs(c["poses"][i, :m], c["grips"][i, :m])
        assert all(b - a <= 2 for a, b in runs), runs


def _chunk(W, H, moving=True):
    T = np.tile(np.eye(4, dtype=np.float32), (W, H, 1, 1))
    if moving:
        T[:, :, 0, 3] = 0.01 * np.arange(1, H + 1)
    return jnp.asarray(T)


def test_a_toggle_cuts_the_chunk_and_the_settle_holds_until_the_fingers_are_done():
    """A chunk that closes at step 3 holds the step-3 pose from there; the next chunks hold it
    (whatever the policy says) until 25 control steps have passed; a still chunk during the settle
    never counts towards done, and done then needs two still chunks in a row."""
    W, H = 1, 8
    T = _chunk(W, H)
    g = jnp.asarray([[1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, -1.0]])
    z = jnp.zeros(W, jnp.int32)
    kw = dict(settle_steps=25, done_chunks=2)
    out, grip, settle, count, hold_T, done = executor.settle_and_done(
        T, g, jnp.zeros(W, bool), jnp.ones(W), z, z, jnp.tile(jnp.eye(4), (W, 1, 1)), **kw)
    np.testing.assert_allclose(out[0, 3:], np.broadcast_to(T[0, 3], (5, 4, 4)))
    np.testing.assert_allclose(out[0, :3], T[0, :3])
    assert int(settle[0]) == 25 - 5 and not bool(done[0])
    np.testing.assert_allclose(hold_T[0], T[0, 3])
    # The policy now claims stillness every chunk (the old one-shot rule would fire at once).
    prev, dones, settling = grip[:, -1], [], []
    for _ in range(6):
        settling.append(int(settle[0]) > 0)
        out, grip, settle, count, hold_T, done = executor.settle_and_done(
            _chunk(W, H), jnp.full((W, H), -1.0), jnp.ones(W, bool), prev, settle, count, hold_T, **kw)
        if settling[-1]:
            np.testing.assert_allclose(out[0], np.broadcast_to(T[0, 3], (H, 4, 4)))
            np.testing.assert_allclose(grip[0], -1.0)
        prev = grip[:, -1]
        dones.append(bool(done[0]))
    assert settling == [True, True, True, False, False, False]
    assert dones == [False, False, False, False, True, True]


def test_done_counts_only_consecutive_still_chunks():
    W, H = 3, 8
    z = jnp.zeros(W, jnp.int32)
    hold = jnp.tile(jnp.eye(4), (W, 1, 1))
    still_seq = [[True, True, False], [False, True, True], [True, True, True]]
    count, fired = z, []
    for s in still_seq:
        _, _, _, count, _, done = executor.settle_and_done(_chunk(W, H), jnp.ones((W, H)), jnp.asarray(s),
                                                           jnp.ones(W), z, count, hold, settle_steps=25,
                                                           done_chunks=2)
        fired.append(np.asarray(done).tolist())
    assert fired == [[False, False, False], [False, True, False], [False, True, True]]


class _StillPolicy(executor.GNNPolicy):
    """A policy whose every chunk stands still with the gripper closed (a stub for the model)."""

    def act_world(self, params, cache, obs, key):
        H = self.cfg.horizon
        g = jnp.full((H,), -1.0)
        still = jnp.all(jnp.abs(g - obs["grip"]) < 0.25)
        return jnp.broadcast_to(obs["ee_pose"], (H, 4, 4)), g, still


@pytest.mark.slow
def test_gnn_executor_never_reports_done_while_the_fingers_settle(tiny_params, tiny_cfg):
    """Through the executor (begin / act, jitted): a close, then still chunks; done stays False
    for every chunk of the 25-step settle and comes after done_chunks still chunks; a world not
    running keeps its settle state."""
    W = 2
    pol = _StillPolicy(params=tiny_params, cfg=tiny_cfg, settle_steps=25, done_chunks=2)
    ex = protocol.make("gnn", horizon=tiny_cfg.horizon, policy=pol)
    begin, act = jax.jit(ex.begin), jax.jit(ex.act)
    P = tiny_cfg.n_points
    ee = jnp.tile(jnp.eye(4), (W, 1, 1)).at[:, :3, 3].set(jnp.array([0.5, 0.0, 0.2]))
    obs = ExecObs(points=jnp.full((W, P, 3), 0.5), object_id=jnp.ones((W, P), jnp.int32), valid=jnp.ones((W, P), bool),
                  ee=ee, grip=jnp.ones(W), obj_id=jnp.ones(W, jnp.int32), dest_id=jnp.full(W, 2, jnp.int32),
                  anchor_pts=jnp.zeros((W, 8, 3)), anchor_ok=jnp.zeros((W, 8), bool))
    state = begin(ex.params, ex.init(W), jnp.ones(W, bool), obs)
    running = jnp.array([True, False])
    dones, settles = [], []
    for i in range(7):
        state, T, g, done = act(ex.params, state, obs, running, jax.random.PRNGKey(i))
        dones.append(bool(done[0]))
        settles.append(int(state.settle[0]))
        assert not bool(done[1])
        np.testing.assert_allclose(np.asarray(T[0]), np.broadcast_to(np.asarray(ee[0]), T.shape[1:]), atol=1e-6)
    assert settles[:4] == [17, 9, 1, 0]
    assert dones == [False, False, False, False, False, True, True]
    assert int(state.settle[1]) == 0 and float(state.grip[1]) == 1.0


def test_policy_refuses_a_done_rule_that_never_waits(tiny_params, tiny_cfg):
    with pytest.raises(ValueError, match="done_chunks"):
        executor.GNNPolicy(params=tiny_params, cfg=tiny_cfg, done_chunks=0)
