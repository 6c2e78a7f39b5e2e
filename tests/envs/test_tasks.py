"""Task registry, LIFO reverse plans, scene compilation and spawn randomisation."""

import math

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from radar_mjx.envs import scene, spawn, tasks
from radar_mjx.envs.tasks import INITIAL, Subtask


def test_ten_tasks_with_paper_ids():
    """The registry holds exactly the ten RADAR tasks under their ids."""
    assert set(tasks.TASK_IDS) == {
        "container_cup", "container_block", "container_laptop", "push_block", "stack_block", "close_box",
        "open_box", "laptop_cup_tray", "push_stack_blocks", "close_open_box"}
    assert sum(t.atomic for t in tasks.TASKS.values()) == 7


def test_unknown_task_lists_known_tasks():
    """An unknown task id fails with the list of known ids."""
    with pytest.raises(KeyError) as e:
        tasks.get_task("pour_water")
    for tid in tasks.TASK_IDS:
        assert tid in str(e.value)


@pytest.mark.parametrize("forward,expected", [
    ((Subtask("pick_place", "a", "c"),), (Subtask("pick_place", "a", INITIAL),)),
    ((Subtask("push", "a", "t"), Subtask("stack", "b", "a")),
     (Subtask("pick_place", "b", INITIAL), Subtask("push", "a", INITIAL))),
    ((Subtask("close_lid", "box"), Subtask("open_lid", "box")),
     (Subtask("close_lid", "box"), Subtask("open_lid", "box"))),
    ((Subtask("open_lid", "box"),), (Subtask("close_lid", "box"),)),
])
def test_lifo_reverse_undoes_last_step_first(forward, expected):
    """Reverse step j undoes forward step N-j+1."""
    assert tasks.lifo_reverse(forward) == expected


@pytest.mark.parametrize("tid", tasks.TASK_IDS)
def test_scene_compiles_for_mjx_and_rests_finite(tid):
    """Every scene goes through mjx.put_model and runs 2 s on MuJoCo C with finite state."""
    t = tasks.get_task(tid)
    m, info, _ = scene.build_scene(t.objects)
    mjx.put_model(m)
    qpos, mpos, mquat = spawn.initial_state(t, info, spawn.sample_layouts(t, spawn.world_keys(3, 1)))
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[0], mpos[0], mquat[0]
    d.ctrl[:7], d.ctrl[7] = scene.Q_HOME, scene.GRIPPER_OPEN
    for _ in range(int(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    # Objects stay on the table (no launch, no sinking): every free body within 2 cm of rest height.
    for k, o in enumerate(info.objects):
        if o.movable:
            z = d.qpos[info.free_qadr[k] + 2]
            assert -0.005 < z < 0.03, (o.name, z)
    assert d.ncon <= info.max_contact_points


def test_contact_cap_keeps_gripper_contacts_with_all_objects_resting():
    """The cap covers 4 contacts per resting object plus 8 for the gripper."""
    t = tasks.get_task("stack_block")
    _, info, _ = scene.build_scene(t.objects)
    assert info.max_contact_points >= 4 * sum(o.movable for o in info.objects) + 8


def test_spawn_is_seeded_and_per_world():
    """Same seed -> same layouts; worlds differ; layouts do not depend on the world count."""
    t = tasks.get_task("container_block")
    a = spawn.sample_layouts(t, spawn.world_keys(7, 16))
    b = spawn.sample_layouts(t, spawn.world_keys(7, 16))
    c = spawn.sample_layouts(t, spawn.world_keys(7, 4))
    np.testing.assert_array_equal(np.asarray(a.pos), np.asarray(b.pos))
    np.testing.assert_allclose(np.asarray(a.pos)[:4], np.asarray(c.pos), atol=1e-6)
    assert len({tuple(np.round(p, 5).ravel()) for p in np.asarray(a.pos)}) == 16


def test_spawn_same_key_everywhere_gives_one_layout():
    """Isolate randomisation: all worlds with one key spawn identically."""
    t = tasks.get_task("push_block")
    keys = jax.numpy.stack([jax.random.PRNGKey(5)] * 8)
    lay = spawn.sample_layouts(t, keys)
    assert np.unique(np.round(np.asarray(lay.pos), 6), axis=0).shape[0] == 1


@pytest.mark.parametrize("tid", tasks.TASK_IDS)
def test_spawn_respects_spacing_and_workspace(tid):
    """Footprints never overlap; push targets are 0.175 m from the block inside the workspace."""
    t = tasks.get_task(tid)
    lay = spawn.sample_layouts(t, spawn.world_keys(11, 64))
    assert np.asarray(lay.ok).all()
    pos = np.asarray(lay.pos)
    r = np.array([o.footprint_radius for o in t.objects])
    for i in range(len(r)):
        for j in range(i + 1, len(r)):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=-1)
            assert (d >= r[i] + r[j] + t.spawn_gap - 1e-6).all(), (tid, t.objects[i].name, t.objects[j].name)
    for p in t.placements:
        if p.relative_to:
            i, j = [o.name for o in t.objects].index(p.obj), [o.name for o in t.objects].index(p.relative_to)
            np.testing.assert_allclose(np.linalg.norm(pos[:, i] - pos[:, j], axis=-1), p.distance, atol=1e-5)
            assert (pos[:, i, 0] >= spawn.REL_BOUNDS_X[0] - 1e-6).all() and (pos[:, i, 0] <= spawn.REL_BOUNDS_X[1] + 1e-6).all()


def test_box_tasks_start_with_the_right_lid_angle():
    """Close tasks start open (115 deg), open tasks closed."""
    assert tasks.get_task("close_box").lid_init == pytest.approx(2.0)
    assert tasks.get_task("open_box").lid_init == 0.0
    assert tasks.get_task("close_open_box").lid_init > math.pi / 2


def test_no_mocap_body_has_children_in_any_task_scene():
    """MJX places the children of a mocap body from the model's body_pos, not the mocap pose, so
    a hinged lid under a mocap box sat at the world origin on MJX. Fixtures with moving parts are
    welded to a mocap anchor instead; this keeps every scene in the shape both engines agree on."""
    for tid in tasks.TASK_IDS:
        m, info, _ = scene.build_scene(tasks.get_task(tid).objects)
        for b in range(1, m.nbody):
            parent = m.body_parentid[b]
            assert m.body_mocapid[parent] < 0, (tid, m.body(b).name, "is a child of mocap", m.body(parent).name)
        for k, o in enumerate(info.objects):
            if info.weld_qadr[k] >= 0:
                assert info.mocap_id[k] >= 0 and m.body(f"{o.name}_anchor").mocapid[0] == info.mocap_id[k]


def test_welded_box_starts_on_its_anchor_and_stays_there():
    """The box body spawns on its anchor and a 2 s rest leaves it within 1 mm and its lid where it was."""
    t = tasks.get_task("open_box")
    m, info, _ = scene.build_scene(t.objects)
    qpos, mpos, mquat = spawn.initial_state(t, info, spawn.sample_layouts(t, spawn.world_keys(3, 1)))
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[0], mpos[0], mquat[0]
    mujoco.mj_forward(m, d)
    k = info.object_index("box")
    b = m.body("box").id
    np.testing.assert_allclose(d.xpos[b], mpos[0, info.mocap_id[k]], atol=1e-9)
    lid0 = d.xpos[m.body("box_lid").id].copy()
    for _ in range(int(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert np.linalg.norm(d.xpos[b] - mpos[0, info.mocap_id[k]]) < 1e-3
    assert np.linalg.norm(d.xpos[m.body("box_lid").id] - lid0) < 1e-3


def test_every_movable_object_rests_on_a_box_not_a_mesh():
    """On MJX a convex mesh resting on a box or plane chattered (the cup's speed at rest reached
    1.6 cm/s, so the settled-goal window failed); each movable object's lowest collision geom
    must be a box, as the cup's foot is."""
    for tid in tasks.TASK_IDS:
        m, info, _ = scene.build_scene(tasks.get_task(tid).objects)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        for o in info.objects:
            if not o.movable:
                continue
            b = m.body(o.name).id
            geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and m.geom_contype[g]]
            low = min(geoms, key=lambda g: d.geom_xpos[g, 2] - (m.geom_size[g, 2] if m.geom_type[g] == 6 else 0.0))
            assert m.geom_type[low] == mujoco.mjtGeom.mjGEOM_BOX, (tid, o.name, m.geom(low).name)
