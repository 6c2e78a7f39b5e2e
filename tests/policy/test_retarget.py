"""Retargeting: cloud registration recovers a known rigid transform; the executor maps waypoints."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import retarget as rt

_BEGIN = jax.jit(jax.vmap(rt._world_begin))
_ACT = jax.jit(functools.partial(rt.batched_act, horizon=8, dt=0.02))


def _clouds(cloud, obj_id, dest_id, n=128):
    """(object cloud, ok, destination cloud, ok) [W, n] of a (points, ids, valid) cloud, as the executor selects them."""
    sel = jax.vmap(lambda p, i, v, o: rt._select_cloud(p, i, v, o, n))
    return (*sel(*cloud, obj_id), *sel(*cloud, dest_id))


def _slab_cloud(n=200, half=(0.075, 0.0325, 0.015), seed=0):
    """Points on the top and side faces of a laptop-sized slab (a depth camera sees these)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, 3)) * np.array(half)
    face = rng.integers(0, 3, n)
    u[face == 0, 2] = 2 * half[2]                        # top face (origin on the bottom face)
    u[face != 0, 2] = (u[face != 0, 2] + half[2])
    u[face == 1, 0] = half[0]
    u[face == 2, 1] = half[1]
    return u.astype(np.float32)


def _T(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4, dtype=np.float32)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = t
    return T


@pytest.mark.slow
def test_register_recovers_known_transform():
    """A demo cloud moved by a known yaw + translation is registered within 5 mm and 3 degrees."""
    src = _slab_cloud() + np.array([0.5, 0.1, 0.0], np.float32)
    for yaw, t in [(0.7, (0.08, -0.05, 0.0)), (-1.1, (-0.12, 0.03, 0.0)), (0.2, (0.0, 0.15, 0.0))]:
        T = _T(yaw, t)
        dst = (src @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        dst = dst[np.random.default_rng(1).permutation(len(dst))][:150]   # other samples, fewer points
        est = np.asarray(rt.register(jnp.asarray(src), jnp.ones(len(src), bool), jnp.asarray(dst),
                                     jnp.ones(len(dst), bool)))
        # Compare the motion of the object's points, not raw matrices (translation depends on yaw).
        moved_true = src @ T[:3, :3].T + T[:3, 3]
        moved_est = src @ est[:3, :3].T + est[:3, 3]
        assert np.abs(moved_true - moved_est).max() < 0.005 + 0.08 * np.deg2rad(3)
        dyaw = np.arctan2(est[1, 0], est[0, 0]) - yaw
        dyaw = (dyaw + np.pi / 2) % np.pi - np.pi / 2         # the slab is symmetric under 180 deg
        assert abs(np.rad2deg(dyaw)) < 3.0
        c_err = np.linalg.norm(moved_true.mean(0) - moved_est.mean(0))
        assert c_err < 0.005


def test_register_with_empty_cloud_is_identity():
    src = jnp.asarray(_slab_cloud())
    est = rt.register(src, jnp.ones(len(src), bool), src, jnp.zeros(len(src), bool))
    np.testing.assert_allclose(np.asarray(est), np.eye(4), atol=1e-6)


@pytest.mark.slow
def test_executor_maps_demo_waypoints_into_the_scene():
    """With the object moved by T, the executor's targets are the demo waypoints moved by T."""
    W, L, Pd = 2, 4, 128
    obj = _slab_cloud(Pd) + np.array([0.5, 0.0, 0.0], np.float32)
    wp = np.tile(np.eye(4, dtype=np.float32), (L, 1, 1))
    wp[:, :3, 3] = [[0.5, 0.0, 0.3], [0.5, 0.0, 0.1], [0.5, 0.0, 0.05], [0.5, 0.0, 0.2]]
    wp[:, :3, :3] = np.diag([1, -1, -1])
    tile = lambda a: jnp.asarray(np.broadcast_to(a, (W,) + a.shape))  # noqa: E731
    demo = rt.DemoContext(T=tile(wp), grip=tile(np.array([1, 1, 0, 0], np.float32)),
                          t=tile(np.array([0, 1, 2, 3], np.float32)), ref=tile(np.zeros(L, np.int32)),
                          reest=tile(np.array([1, 0, 0, 0], bool)), obj_pts=tile(np.stack([obj] * L)),
                          obj_ok=tile(np.ones((L, Pd), bool)), dest_pts=tile(np.stack([obj] * L)),
                          dest_ok=tile(np.ones((L, Pd), bool)))
    T = _T(0.5, (0.05, 0.1, 0.0))
    cur = obj @ T[:3, :3].T + T[:3, 3]
    P = 300
    pts = np.zeros((W, P, 3), np.float32)
    pts[:, :Pd] = cur
    ids = np.zeros((W, P), np.int32)
    ids[:, :Pd] = 3
    cloud = (jnp.asarray(pts), jnp.asarray(ids), jnp.asarray(ids > 0))
    ee = jnp.asarray(np.broadcast_to(wp[0], (W, 4, 4)))
    oid = jnp.full(W, 3, jnp.int32)
    clouds = _clouds(cloud, oid, oid)
    st = _BEGIN(demo, ee, *clouds)
    targets = []
    for _ in range(30):
        st, tg, g, done = _ACT(st, ee, *clouds)
        targets.append(np.asarray(tg))
    final = targets[-1][:, -1]
    expect = T @ wp[-1]
    assert np.asarray(done).all()
    np.testing.assert_allclose(final[:, :3, 3], np.broadcast_to(expect[:3, 3], (W, 3)), atol=0.006)
    np.testing.assert_allclose(final[:, :3, :3], np.broadcast_to(expect[:3, :3], (W, 3, 3)), atol=0.05)
    # Timing: the demo lasts 3 s, so 30 calls x 8 steps x 20 ms cover it.
    assert np.isfinite(np.stack(targets)).all()


def test_demo_refs_by_skill():
    """Grasp + straight lift follow the object, the carry the destination; pushes the pair."""
    g = np.array([1, 1, 1, 0, 0, 0, 0, 1], float)
    tcp = np.array([[0.3, 0, .3], [.5, 0, .1], [.5, 0, .02], [.5, 0, .02], [.5, 0, .2], [.5, .2, .2],
                    [.5, .3, .05], [.5, .3, .05]])
    ref, reest = rt.demo_refs("pick_place", g, tcp)
    assert ref.tolist() == [0, 0, 0, 0, 0, 1, 1, 1] and reest.tolist() == [1, 0, 0, 0, 1, 0, 0, 0]
    z = np.array([0.2, 0.02, 0.02, 0.2, 0.02])
    ref, reest = rt.demo_refs("push", np.zeros(5), np.stack([z * 0, z * 0, z], -1))
    assert (ref == rt.REF_PAIR).all() and reest.tolist() == [True, False, False, True, False]
    ref, reest = rt.demo_refs("open_lid", g, np.zeros((8, 3)))
    assert (ref == 0).all() and reest.sum() == 1


def _push_demo(W=1, L=4, Pd=64):
    """A push demo: object cloud at (0.5, 0, 0), destination 0.2 m along +x, hand yaw 0."""
    rng = np.random.default_rng(0)
    obj = (rng.uniform(-0.02, 0.02, (Pd, 3)) + [0.5, 0.0, 0.02]).astype(np.float32)
    dest = (rng.uniform(-0.03, 0.03, (Pd, 3)) * [1, 1, 0] + [0.7, 0.0, 0.0]).astype(np.float32)
    wp = np.tile(np.eye(4, dtype=np.float32), (L, 1, 1))
    wp[:, :3, :3] = np.diag([1, -1, -1])
    wp[:, :3, 3] = [[0.3, 0.0, 0.4], [0.45, 0.0, 0.12], [0.45, 0.0, 0.02], [0.6, 0.0, 0.02]]
    tile = lambda a: jnp.asarray(np.broadcast_to(a, (W,) + a.shape))  # noqa: E731
    demo = rt.DemoContext(T=tile(wp), grip=tile(np.zeros(L, np.float32)), t=tile(np.arange(L, dtype=np.float32)),
                          ref=tile(np.full(L, rt.REF_PAIR, np.int32)), reest=tile(np.array([1, 0, 0, 0], bool)),
                          obj_pts=tile(np.stack([obj] * L)), obj_ok=tile(np.ones((L, Pd), bool)),
                          dest_pts=tile(np.stack([dest] * L)), dest_ok=tile(np.ones((L, Pd), bool)))
    return demo, wp, obj, dest


def test_pair_transform_keeps_rotation_when_object_is_at_destination():
    """Object and destination 1 cm apart: no push direction, so the previous rotation stays."""
    _, _, obj, dest = _push_demo()
    ok = jnp.ones(len(obj), bool)
    R_prev = jnp.asarray(_T(0.8, (0, 0, 0))[:3, :3])
    near = obj + np.float32([0.01, 0.0, 0.0]) - obj.mean(0) + dest.mean(0) * [1, 1, 0]
    shift = np.float32([0.05, -0.02, 0.0])
    T = np.asarray(rt.pair_transform(jnp.asarray(near), ok, jnp.asarray(dest), ok, jnp.asarray(near + shift), ok,
                                     jnp.asarray(dest + shift), ok, R_prev=R_prev))
    np.testing.assert_allclose(T[:3, :3], np.asarray(R_prev), atol=1e-6)
    c = near.mean(0)
    np.testing.assert_allclose(T[:3, :3] @ c + T[:3, 3], c + shift, atol=1e-5)   # follows the object
    # Far apart, the direction decides (destination turned by 90 deg about the object).
    c0 = obj.mean(0)
    rot = _T(np.pi / 2, (0, 0, 0))[:3, :3]
    dest90 = (dest - c0) @ rot.T + c0
    T = np.asarray(rt.pair_transform(jnp.asarray(obj), ok, jnp.asarray(dest), ok, jnp.asarray(obj), ok,
                                     jnp.asarray(dest90), ok, R_prev=R_prev))
    np.testing.assert_allclose(T[:3, :3], rot, atol=1e-5)


@pytest.mark.slow
def test_executor_uses_gripper_symmetry():
    """With the hand turned 170 deg from the demo's, the demo is mapped half a turn about the
    TCP z axis (an equivalent grasp for a parallel gripper), so the wrist turns 10 deg, not 170."""
    W = 2
    demo, wp, obj, dest = _push_demo(W)
    P = 256
    pts = np.zeros((W, P, 3), np.float32)
    ids = np.zeros((W, P), np.int32)
    pts[:, :64], ids[:, :64] = obj, 1
    pts[:, 64:128], ids[:, 64:128] = dest, 2
    cloud = (jnp.asarray(pts), jnp.asarray(ids), jnp.asarray(ids > 0))
    ee = np.tile(np.eye(4, dtype=np.float32), (W, 1, 1))
    ee[:, :3, 3] = [0.35, 0.1, 0.3]
    ee[0, :3, :3] = wp[0, :3, :3]                                       # world 0: the demo's hand
    ee[1, :3, :3] = _T(np.deg2rad(170), (0, 0, 0))[:3, :3] @ wp[0, :3, :3]   # world 1: turned 170 deg
    one, two = jnp.ones(W, jnp.int32), jnp.full(W, 2, jnp.int32)
    clouds = _clouds(cloud, one, two)
    st = _BEGIN(demo, jnp.asarray(ee), *clouds)
    assert np.asarray(st.flip).tolist() == [False, True]
    for _ in range(30):
        st, tg, _, _ = _ACT(st, jnp.asarray(ee), *clouds)
    final = np.asarray(tg)[:, -1]
    np.testing.assert_allclose(final[:, :3, 3], np.broadcast_to(wp[-1, :3, 3], (W, 3)), atol=2e-3)
    np.testing.assert_allclose(final[0, :3, :3], wp[-1, :3, :3], atol=1e-4)
    np.testing.assert_allclose(final[1, :3, :3], wp[-1, :3, :3] @ np.diag([-1, -1, 1]), atol=1e-4)
