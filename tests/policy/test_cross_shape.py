"""Cross-shape retargeting: a demo of the nearest shape imitated from the geometry (retarget.Adapt)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import cross_shape
from radar_mjx.datasets.library import Library
from radar_mjx.envs import scene_file, tasks
from radar_mjx.policy.retarget_executor import RetargetExecutor
from radar_mjx.policy import retarget as rt

CUBE_DEMO = "pick_place-container_block-forward0-s100w0"


def _slab(yaw, n=128, half=(0.07, 0.02, 0.015), seed=0):
    """Points [n, 3] on the surface of a box of half-sizes `half` turned by yaw (rad), resting on z = 0."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (n, 3)) * half
    face = rng.integers(0, 3, n)
    p[np.arange(n), face] = np.sign(rng.uniform(-1, 1, n)) * np.asarray(half)[face]
    c, s = np.cos(yaw), np.sin(yaw)
    p = p @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [0.5, 0.0, half[2]]
    return jnp.asarray(p, jnp.float32), jnp.ones(n, bool)


@pytest.mark.parametrize("yaw", [0.0, 0.5, -1.2])
def test_fingers_close_across_the_narrowest_width(yaw):
    """The closing axis is perpendicular to a slab's long side (mod pi), whatever the prior."""
    p, ok = _slab(yaw)
    a = float(rt.narrow_axis(p, ok, jnp.asarray(0.3)))
    want = yaw + np.pi / 2
    assert abs((a - want + np.pi / 2) % np.pi - np.pi / 2) < np.radians(6)


def test_round_footprints_keep_the_demos_axis():
    ang = np.linspace(0, 2 * np.pi, 128, endpoint=False)
    p = jnp.asarray(np.stack([0.03 * np.cos(ang), 0.03 * np.sin(ang), np.full(128, 0.04)], 1), jnp.float32)
    assert abs(float(rt.narrow_axis(p, jnp.ones(128, bool), jnp.asarray(1.0))) - 1.0) < np.radians(6)


def test_grasp_height_comes_from_the_object_not_the_registration():
    """The cross transform lifts the demo's waypoints by obj_dz above the lowest current point."""
    src, ok = _slab(0.0, half=(0.025, 0.025, 0.025))
    dst, _ = _slab(0.0, half=(0.03, 0.03, 0.045))
    ad = rt.Adapt(*(jnp.asarray(v) for v in (True, False, 0.023, 0.0, 0.0, False, 0.0)))
    T = rt._cross_obj(src, ok, dst, ok, ad)
    assert float(T[2, 3]) == pytest.approx(0.023, abs=1e-6)
    np.testing.assert_allclose(np.asarray(T[:2, 3]), 0.0, atol=2e-3)


def test_flags_off_gives_the_plain_registration():
    """With an Adapt whose flags are off, every transform is the plain registration's."""
    demo = jax.tree.map(jnp.asarray, RetargetExecutor().context(Library.load(), (CUBE_DEMO,), None, None).ctx)
    co, co_ok = demo.obj_pts[0] + jnp.array([0.02, -0.03, 0.0]), demo.obj_ok[0]
    cd, cd_ok = demo.dest_pts[0] + jnp.array([-0.01, 0.02, 0.0]), demo.dest_ok[0]
    off = jax.tree.map(lambda a: a[0], rt.Adapt.none(1))
    est = jax.jit(lambda ref, ad: rt._estimate(demo, 0, ref, co, co_ok, cd, cd_ok, None, ad))
    for ref in (rt.REF_OBJ, rt.REF_DEST):
        np.testing.assert_allclose(np.asarray(est(ref, off)), np.asarray(est(ref, None)), atol=1e-6)


def test_adapt_rows_flag_only_other_shapes():
    lib = Library.load()
    geo = cross_shape.demo_geometry(lib.episode(CUBE_DEMO), lib.path(CUBE_DEMO))
    assert geo.grasp_h == pytest.approx(0.022, abs=0.004) and geo.support_h == pytest.approx(0.01, abs=0.003)
    t = tasks.TASKS["container_block"]
    row = cross_shape.adapt_row(t, t.forward[0], geo)
    assert not row["cross_obj"] and not row["cross_dest"] and row["obj_dz"] == 0.0
    s = scene_file.parse(open(scene_file.os.path.join(scene_file.SCENES_DIR, "container_cup.toml")).read())
    cup = s.tasks[0]
    row = cross_shape.adapt_row(cup, cup.forward[0], geo)          # a cup imitating the cube's demo
    assert row["cross_obj"] and row["obj_dz"] == pytest.approx(0.05 - geo.grasp_h)


def test_the_ten_tasks_never_need_cross_shape_imitation():
    """Every step of the ten tasks, with its best demo, is same-shape (SAME_SHAPE absorbs the
    sampling noise between a demo's scene.xml and today's scene: the recorded cup has no foot)."""
    from radar_mjx.planner.oracle import dest_kind, rank_demos
    from radar_mjx.planner.validate import as_catalog

    lib = Library.load()
    cat = as_catalog(lib)
    for t in tasks.TASKS.values():
        for s in t.forward + t.reverse:
            best = rank_demos(cat, s.skill, t.object(s.obj), dest_kind(t.objects, s))[0]
            row = cross_shape.adapt_row(t, s, cross_shape.demo_geometry(lib.episode(best), lib.path(best)))
            assert not row["cross_obj"] and not row["cross_dest"], (t.id, s, best)
