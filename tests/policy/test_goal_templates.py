"""Issue 22 findings 2 and 3: push and place templates aim at a goal object of the scene, and the
first rotation of a demo is the scene's (the nearer of the gripper's two symmetric variants, from
a start yaw near home), not a coin flip."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import geometry as geo, programs, pseudo

N_DEMOS = 3
N_TASKS = 20        # every call the same size: one compile for the module


@pytest.fixture(scope="module")
def gen(tiny_bank, tiny_cfg):
    """N_DEMOS demos (each its own layout) of one program per (key, family): first-move poses,
    start / final object poses, the program; one compile for the module."""
    pcfg = pseudo.PseudoConfig(t_max=160, wp_noise_m=0.0, wp_noise_deg=0.0)

    def task(key, kind):
        k_ids, k_prog, k_demo = jax.random.split(key, 3)
        ids = jax.random.choice(k_ids, tiny_bank["points"].shape[0], (3,), replace=False)
        present = jnp.ones(3, bool)
        prog = pseudo.sample_program(k_prog, tiny_bank, ids, 3, kind, pcfg)
        demos = jax.vmap(lambda k: pseudo.make_demo(k, tiny_bank, ids, present, prog, tiny_cfg, pcfg))(
            jax.random.split(k_demo, N_DEMOS))
        final = jax.vmap(lambda d: pseudo.state_at(d, d["length"] - 1)[2])(demos)
        return {"ids": ids, "prog": prog, "T0": demos["T0"][:, 0], "T1": demos["T1"][:, 0], "objs0": demos["objs0"],
                "wp": demos["T1"][:, ::2], "final": final, "fits": demos["fits"]}

    run = jax.jit(jax.vmap(task))

    def call(kinds, seed=0):
        assert len(kinds) == N_TASKS
        kinds = jnp.asarray(kinds, jnp.int32)
        return jax.device_get(run(jax.random.split(jax.random.PRNGKey(seed), kinds.shape[0]), kinds))

    return call, pcfg


def _support(T, e, d):
    local = T[:2, :2].T @ d
    return abs(e[0] / 2 * local[0]) + abs(e[1] / 2 * local[1])


@pytest.mark.slow
def test_push_drives_the_part_straight_at_the_goal_until_it_touches(gen, tiny_bank):
    """Every push demo moves the part along the part -> goal direction of its own layout and
    stops with 0-2 cm of free gap to the goal (a random-direction push fails this)."""
    call, _ = gen
    out = call([programs.PUSH] * N_TASKS)
    ext = np.asarray(tiny_bank["extents"])
    cos, gaps = [], []
    for b in range(N_TASKS):
        for d in range(N_DEMOS):
            if not out["fits"][b, d]:
                continue
            p0, g0 = out["objs0"][b, d, 0], out["objs0"][b, d, 1]
            p1 = out["final"][b, d, 0]
            u = (g0[:2, 3] - p0[:2, 3]) / np.linalg.norm(g0[:2, 3] - p0[:2, 3])
            move = p1[:2, 3] - p0[:2, 3]
            assert np.linalg.norm(move) > 0.01
            cos.append(move @ u / np.linalg.norm(move))
            e0, e1 = ext[out["ids"][b, 0]], ext[out["ids"][b, 1]]
            gaps.append(np.linalg.norm(g0[:2, 3] - p1[:2, 3]) - _support(p1, e0, u) - _support(g0, e1, u))
            np.testing.assert_allclose(out["final"][b, d, 1], g0, atol=1e-6)        # the goal stays put
    assert len(cos) >= 30
    assert min(cos) > 0.999, min(cos)
    assert -1e-3 <= min(gaps) and max(gaps) <= 0.02 + 1e-3, (min(gaps), max(gaps))


@pytest.mark.slow
def test_place_pose_is_the_same_in_the_goal_marker_frame_across_layouts(gen, tiny_bank):
    """Pick-place: the EE places the part at one pose (position, and yaw up to the gripper's
    180-deg symmetry) in the frame the goal and the marker define (x from the goal towards the
    marker) in every demo of a task, while the layouts, and so the world poses, differ."""
    call, _ = gen
    out = call([programs.PICK_PLACE] * N_TASKS, seed=1)
    ext = np.asarray(tiny_bank["extents"])
    for b in range(N_TASKS):
        local, world = [], []
        for d in range(N_DEMOS):
            F, _, _ = programs.aimed_frame(jnp.asarray(out["objs0"][b, d]), jnp.asarray(ext[out["ids"][b]]), 1, 2)
            local.append(np.asarray(geo.relative(F, jnp.asarray(out["wp"][b, d, 4]))))     # waypoint 4: place
            world.append(out["wp"][b, d, 4][:3, 3])
        local = np.asarray(local)
        assert np.ptp(local[:, :3, 3], 0).max() < 1e-4, local[:, :3, 3]
        fingers = local[:, :2, 1]                         # the finger axis in F, sign-free
        assert np.all(np.abs(np.sum(fingers * fingers[:1], -1)) > 1 - 1e-4)
        assert np.ptp(np.asarray(world)[:, :2], 0).max() > 0.02


@pytest.mark.slow
def test_first_moves_turn_less_than_90_deg_the_nearer_way(gen):
    """Over the template families: the first move (start -> first waypoint) turns < 60 deg on
    average and rarely > 90 deg (the probe: 48.6 deg and 3.9 % now, 96.2 deg and 54 % before);
    each symmetric first waypoint is the nearer of its two 180-deg variants."""
    call, _ = gen
    out = call([0, 1, 2, 3, 4] * (N_TASKS // 5), seed=2)
    R0, R1 = out["T0"][..., :3, :3], out["T1"][..., :3, :3]
    ang = np.rad2deg(np.asarray(geo.rot_angle(jnp.swapaxes(R0, -1, -2) @ R1))).ravel()
    flipped = np.rad2deg(np.asarray(geo.rot_angle(jnp.swapaxes(R0, -1, -2) @ R1 @ programs.FLIP[:3, :3]))).ravel()
    assert ang.mean() < 60, ang.mean()
    assert (ang > 90).mean() < 0.1, (ang > 90).mean()     # lid tasks start on a tilted lid
    assert np.all(ang <= flipped + 1e-3)


def test_start_yaw_stays_near_home(tiny_bank):
    pcfg = pseudo.PseudoConfig(start_yaw_deg=30.0, start_tilt_deg=0.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 64)
    T = jax.jit(jax.vmap(lambda k: programs.start_pose(programs.Rand(k), pcfg)))(keys)
    y = np.asarray(T[:, :3, 1])                        # the finger axis, world frame
    yaw = np.rad2deg(np.arctan2(y[:, 1], y[:, 0]))
    assert np.abs(yaw).max() <= 30.0 + 1e-3 and np.abs(yaw).max() > 20.0
    np.testing.assert_allclose(T[:, :3, 2], np.broadcast_to([0, 0, -1.0], (64, 3)), atol=1e-6)


def test_goal_templates_keep_the_generator_fixed_shape(tiny_bank, tiny_cfg, tiny_batch):
    """sample_batch still jits and vmaps to the documented layout with the new program fields."""
    _, b = tiny_batch
    assert b["T_gt"].shape[:2] == (2, 2) and b["hold"].shape == (2, 2)
    prog = pseudo.sample_program(jax.random.PRNGKey(0), tiny_bank, jnp.arange(3), 3, programs.PUSH,
                                 dataclasses.replace(pseudo.PseudoConfig()))
    assert prog["aim"].shape == prog["sup"].shape == prog["reach"].shape == prog["flip"].shape == (6,)
