"""Issue 13 data fixes, one behaviour per test: demo clouds at their own step, re-spacing that adds
steps, labels clipped like inputs, the continuous (hook) grip, the LIFO reset anchor."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.datasets.library import Library
from radar_mjx.policy import context, demos, diffusion


@pytest.fixture(scope="module")
def lib():
    return Library.load()


def _carry_episode(lib):
    """A pick_place forward demo and a step between two stored clouds where the grasped object
    moves at least 1 cm from the nearest stored cloud's step."""
    for d in lib.list():
        if not d.id.startswith("pick_place") or "forward" not in d.id:
            continue
        ep = lib.episode(d.id)
        obj = ep.meta["subtask"]["obj_id"]
        b = context.object_bodies(ep)[obj][0]
        for t in range(len(ep.time_s)):
            j = int(np.abs(ep.points_step - t).argmin())
            if np.linalg.norm(ep.body_pos[t, b] - ep.body_pos[ep.points_step[j], b]) > 0.01:
                return ep, obj, b, t, j
    pytest.skip("no carrying step found in the library")


def test_demo_cloud_is_the_objects_cloud_at_the_waypoint_step(lib):
    """cloud_at(t) puts a carried object where its body is at t (rigidly moved from the nearest
    stored cloud), not where it was at the stored cloud's step (>= 1 cm away)."""
    ep, obj, b, t, j = _carry_episode(lib)
    s = int(ep.points_step[j])
    pts, ok = context.cloud_at(ep, t, (obj,), 256, np.random.default_rng(0))
    stored = ep.points[j][ep.point_ids[j] == obj].astype(np.float64)
    # Body frame coordinates must agree: R_t^T (p_t - x_t) == R_s^T (p_s - x_s) for the same points.
    Tt, Ts = context.body_poses_at(ep, t)[b], context.body_poses_at(ep, s)[b]
    local_t = (pts[ok] - Tt[:3, 3]) @ Tt[:3, :3]
    local_s = (stored - Ts[:3, 3]) @ Ts[:3, :3]
    np.testing.assert_allclose(np.sort(local_t, 0), np.sort(local_s, 0), atol=1e-3)
    # The nearest stored cloud itself (the old pairing) is off by the object's motion.
    off = np.linalg.norm(stored.mean(0) - pts[ok].mean(0))
    assert off > 0.009, off


def test_respaced_library_demos_never_exceed_one_step(lib):
    """Every library demo, re-spaced with added interpolated steps, has all steps <= 1 cm / 3 deg
    (the raw recordings reach ~2.8 units), keeps both grip states and its first and last pose."""
    worst_raw = 0.0
    for d in lib.list():
        ep = lib.episode(d.id)
        g = context.grip_pm(ep.grip_cmd)
        ts = demos.respace_times(ep.ee_pose, g, ep.time_s)
        P = demos.interp_poses(ep.ee_pose, ts)
        assert demos.step_sizes(P).max() <= 1.0 + 1e-6, d.id
        worst_raw = max(worst_raw, demos.step_sizes(ep.ee_pose).max())
        np.testing.assert_allclose(P[0], ep.ee_pose[0], atol=1e-9)
        np.testing.assert_allclose(P[-1], ep.ee_pose[-1], atol=1e-9)
        assert set(g[np.floor(ts + 1e-9).astype(int)].tolist()) == set(g.tolist())
    assert worst_raw > 1.5   # the fixture really needs interpolation


def test_respacing_adds_steps_to_a_coarse_track():
    """A 3 cm/step straight line becomes <= 1 cm steps (3x the steps); a grip change is kept."""
    n = 11
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = 0.03 * np.arange(n)
    grips = np.where(np.arange(n) < 5, 1.0, -1.0)
    ts = demos.respace_times(poses, grips)
    P = demos.interp_poses(poses, ts)
    assert np.all(np.diff(P[:, 0, 3]) <= 0.01 + 1e-9) and len(ts) >= 3 * (n - 1)
    assert {4.0, 5.0} <= set(ts.tolist())


def test_labels_point_at_the_clipped_target(tiny_cfg):
    """A target beyond the normalisation box gets the labels of its clipped version, which is
    what add_noise noised (at k = 0 the noisy input equals the clipped target: zero flow)."""
    H = tiny_cfg.horizon
    T = np.tile(np.eye(4, dtype=np.float32), (H, 1, 1))
    T[:, 0, 3] = 0.025 * np.arange(1, H + 1)          # 2.5 cm a step: outside the 1 cm (j+1) box
    T_gt = jnp.asarray(T)
    g = jnp.ones(H)
    Tn, _ = diffusion.add_noise(jax.random.PRNGKey(0), T_gt, g, jnp.asarray(0), tiny_cfg)
    lab = diffusion.flow_labels(Tn, diffusion.clip_actions(T_gt, tiny_cfg), g, tiny_cfg)
    assert float(jnp.max(jnp.abs(lab[..., :6]))) < 0.1     # only the small k = 0 noise is left
    raw = diffusion.flow_labels(Tn, T_gt, g, tiny_cfg)    # the unclipped label disagrees with the input
    assert float(jnp.max(jnp.abs(raw[..., :3]))) > 0.5


def test_hook_grip_survives_the_round_trip():
    """The open_lid hook grip (command 0.2) is a partial grip in the policy (-0.6) and comes back
    as 0.2; full commands stay 0 / 1 and near-full policy grips snap to them (numpy and jnp)."""
    cmd = np.array([1.0, 0.0, 0.2, 0.5])
    pm = context.grip_pm(cmd)
    np.testing.assert_allclose(pm, [1.0, -1.0, -0.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(context.grip_cmd(pm), cmd, atol=1e-6)
    np.testing.assert_allclose(context.grip_cmd(jnp.asarray([-0.95, 0.97, -0.6])), [0.0, 1.0, 0.2], atol=1e-6)


def test_library_hook_demo_context_keeps_the_partial_grip(lib, tiny_cfg):
    """An open_lid library demo's context holds its 0.2 grip as -0.6 (it was 'closed' before)."""
    eps = [lib.episode(d.id) for d in lib.list() if d.id.startswith("open_lid")]
    ep = next((e for e in eps if np.any(np.isclose(e.grip_cmd, 0.2))), None)
    if ep is None:
        pytest.skip("no 0.2-grip demo in the library")
    a = context.demo_arrays(ep, tiny_cfg)
    assert np.any(np.isclose(a["grips"], -0.6, atol=1e-6))


def test_anchor_fills_free_slots_only_where_asked():
    """The reset anchor's points land in invalid slots of worlds whose destination is the initial
    place; a full cloud gives up its last slots to it; other worlds are untouched."""
    W, P, A = 3, 12, 5
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(W, P, 3)).astype(np.float32)
    valid = np.zeros((W, P), bool)
    valid[0, :4] = valid[1, :4] = True
    valid[2, :] = True                                    # a full cloud
    ap = 10 + rng.normal(size=(W, A, 3)).astype(np.float32)
    aok = np.array([[1, 1, 0, 1, 0]] * W, bool)           # 3 valid anchor points
    use = np.array([True, False, True])
    p2, v2 = context.add_anchor(pts, valid, ap, aok, use)
    p2, v2 = np.asarray(p2), np.asarray(v2)
    np.testing.assert_array_equal(p2[1], pts[1]) ; np.testing.assert_array_equal(v2[1], valid[1])
    np.testing.assert_array_equal(p2[0, :4], pts[0, :4])
    assert v2[0].sum() == 4 + 3
    got = {tuple(np.round(x, 5)) for x in p2[0][v2[0]][4:]}
    assert got == {tuple(np.round(x, 5)) for x in ap[0][aok[0]]}
    assert v2[2].sum() == P and np.sum(np.all(p2[2] > 5, -1)) == min(3, P // 3)


def test_reverse_demo_context_shows_the_anchor_at_the_initial_place(lib, tiny_cfg):
    """A back-to-initial (reverse) library demo's clouds hold the object's points at its initial
    pose (meta['anchor']) in every waypoint, so demo and factory observation (anchored the same
    way) agree; a forward demo gets no anchor."""
    rev = next(lib.episode(d.id) for d in lib.list() if "reverse" in d.id and lib.episode(d.id).meta.get("anchor"))
    a = context.anchor_cloud(rev, context.relevant_ids(rev), 32)
    assert a is not None and a[1].any()
    centre = a[0][a[1]].mean(0)
    assert np.linalg.norm(centre[:2] - np.asarray(rev.meta["anchor"]["pos"])[:2]) < 0.03
    arr = context.demo_arrays(rev, tiny_cfg)
    anchor = context.anchor_cloud(rev, context.relevant_ids(rev), min(128, tiny_cfg.n_points))[0]
    n_a = len(anchor[np.any(anchor != 0, -1)])
    for i in range(tiny_cfg.n_waypoints):          # full clouds give up P // 3 slots to the anchor
        kept = arr["points"][i][arr["valid"][i]]
        hits = np.sum(np.min(np.linalg.norm(kept[:, None] - anchor[None], axis=-1), 1) < 1e-5)
        assert hits >= min(n_a, tiny_cfg.n_points // 3), (i, hits)
    fwd = next(lib.episode(d.id) for d in lib.list() if "forward" in d.id and d.id.startswith("pick_place"))
    assert context.anchor_cloud(fwd, context.relevant_ids(fwd), 32) is None
