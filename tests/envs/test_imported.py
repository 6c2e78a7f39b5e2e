"""Imported catalog entries in scenes: MJCF by role, MJX compatibility, resting, point-cloud samples,
derived predicates, and the open/close expert on an imported drawer."""

import dataclasses

import mujoco
import numpy as np
import pytest
from catalog_entries import bin_entry, brick_entry, can_entry, drawer_entry
from mujoco import mjx

from radar_mjx.envs import predicates as P, runner, scene, scene_file, spawn
from radar_mjx.envs.tasks import Subtask

# Spawn ranges far enough apart that every world finds a layout (the scene checks refuse tighter ones).
SCENE = """
[scene]
id = "imported"

[[object]]
name = "can"
catalog = "can"
x_m = [0.36, 0.44]
y_m = [-0.30, -0.20]

[[object]]
name = "brick"
catalog = "brick"
color = "yellow"
x_m = [0.36, 0.44]
y_m = [-0.06, 0.0]

[[object]]
name = "bin"
catalog = "bin"
x_m = [0.56, 0.62]
y_m = [-0.22, -0.14]
yaw_deg = [-20, 20]

[[object]]
name = "cabinet"
catalog = "cabinet"
x_m = [0.48, 0.56]
y_m = [0.16, 0.24]
yaw_deg = [-10, 10]
state = "closed"
"""


@pytest.fixture(scope="module")
def imported_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    for make in (can_entry, brick_entry, bin_entry, drawer_entry):
        make(root / "objects")               # <scene folder>/objects/<name> is searched first
    path = root / "imported.toml"
    path.write_text(SCENE)
    return scene_file.load(path)


def test_roles_become_free_bodies_mocap_fixtures_and_welded_articulations(imported_scene):
    base = imported_scene.base
    m, info, xml = scene.build_scene(base.objects)
    mjx.put_model(m)                           # MJX accepts every geom (convex parts, boxes)
    k = {o.name: i for i, o in enumerate(base.objects)}
    assert info.free_qadr[k["can"]] >= 0 and info.free_qadr[k["brick"]] >= 0
    assert info.mocap_id[k["bin"]] >= 0 and info.free_qadr[k["bin"]] < 0
    assert info.weld_qadr[k["cabinet"]] >= 0 and "cabinet" in info.hinge_qadr
    assert info.object_bodies()[k["cabinet"] + 1] == ["cabinet", "cabinet_drawer"]
    assert 'file=' not in xml                   # meshes inline: the episode's scene.xml is self-contained
    assert {m.geom(g).name for g in range(m.ngeom) if m.geom_contype[g] == 2} >= {"can_part0", "can_foot",
                                                                                   "brick_part0"}


def test_imported_objects_rest_and_their_cloud_comes_from_the_entry_samples(imported_scene):
    base = imported_scene.base
    m, info, _ = scene.build_scene(base.objects)
    qpos, mpos, mquat = spawn.initial_state(base, info, spawn.sample_layouts(base, spawn.world_keys(1, 1)))
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[0], mpos[0], mquat[0]
    d.ctrl[:7], d.ctrl[7] = scene.Q_HOME, scene.GRIPPER_OPEN
    for _ in range(300):
        mujoco.mj_step(m, d)
    ro = P.readout(info, d.sensordata.copy())
    for name in ("can", "brick"):
        i = info.object_index(name)
        assert abs(ro.obj_pos[i, 2]) < 0.004 and np.linalg.norm(ro.obj_vel[i]) < 0.01, name
    assert d.ncon <= info.max_contact_points and ro.lid[info.object_index("cabinet")] < 0.005
    spec = scene.cloud_spec(m, info, samples_per_object=256)
    can = spec.local_points[spec.object_id == info.object_index("can") + 1]
    assert can.shape == (256, 3) and np.all(np.abs(can[:, :2]) <= 0.0281) and can[:, 2].max() <= 0.0901


def test_goals_are_derived_from_the_relation(imported_scene):
    """in: the entry's container region; on: the brick's flat top; open / closed: the drawer joint
    against the entry's set points."""
    base = imported_scene.base
    m, info, _ = scene.build_scene(base.objects)
    qpos, mpos, mquat = spawn.initial_state(base, info, spawn.sample_layouts(base, spawn.world_keys(1, 1)))
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[0], mpos[0], mquat[0]
    can, brick = (info.free_qadr[info.object_index(n)] for n in ("can", "brick"))
    bin_ = info.mocap_id[info.object_index("bin")]
    d.qpos[can:can + 3] = d.mocap_pos[bin_] + [0.01, 0.0, 0.01]          # on the bin's floor
    d.qpos[info.hinge_qadr["cabinet"]] = 0.075                          # drawer pulled out
    mujoco.mj_forward(m, d)
    ro = P.readout(info, d.sensordata.copy())
    holds = lambda s: bool(P.subtask_holds(base, info, s, ro, ro))  # noqa: E731
    assert holds(Subtask("pick_place", "can", "bin")) and not holds(Subtask("stack", "can", "brick"))
    assert holds(Subtask("open_lid", "cabinet")) and not holds(Subtask("close_lid", "cabinet"))
    d.qpos[can:can + 3] = d.qpos[brick:brick + 3] + [0.0, 0.0, 0.04]    # on the brick's top
    d.qpos[info.hinge_qadr["cabinet"]] = 0.004
    mujoco.mj_forward(m, d)
    ro = P.readout(info, d.sensordata.copy())
    assert holds(Subtask("stack", "can", "brick")) and not holds(Subtask("pick_place", "can", "bin"))
    assert holds(Subtask("close_lid", "cabinet")) and not holds(Subtask("open_lid", "cabinet"))


@pytest.mark.slow
def test_expert_opens_and_closes_an_imported_drawer(imported_scene):
    """open (pinch the handle, pull it along the slide), then the LIFO reverse close, on MuJoCo C."""
    t = dataclasses.replace(imported_scene.base, id="open_cabinet", forward=(Subtask("open_lid", "cabinet"),))
    res = runner.run_experts(t, worlds=1, seed=0, engine="cpu")
    assert res.forward.all() and res.reverse.all(), res.summary()


@pytest.mark.slow
def test_expert_pinches_the_example_drawers_bar_handle():
    """The example cabinet's handle is a bar 8 cm long and 1 cm thick (JointFrame.handle_half): the
    expert closes the fingers across its thickness from a partial opening, pulls the drawer open and
    pushes it shut again with the bar between the pads (the opening stays ~ the bar's thickness), pressing
    it against its stop (experts.PRESS_M): after the release and lift it is still shut to within 2 mm
    (without the press the lift left it 3-8 mm out, inside the 1 cm tolerance by as little as 2 mm)."""
    import os
    path = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "scenes", "drawer_and_block.toml")
    sc = scene_file.load(path)
    t = {p.id: p for p in sc.proposals}["open_lid.cabinet"]
    m, info, _ = scene.build_scene(t.objects)
    np.testing.assert_allclose(info.joints["cabinet"].handle_half, [0.0052, 0.04, 0.006], atol=2e-4)
    res = runner.run_experts(t, worlds=3, seed=1, engine="cpu", record=True)
    assert res.forward.all() and res.reverse.all(), res.summary()
    k = info.object_index("cabinet")
    for plan in ("forward", "reverse"):
        ro = P.readout(info, np.stack(res.recordings[plan].sensordata))       # [T, W, ...]
        q = ro.lid[..., k]
        moving = (q > 0.02) & (q < 0.10)                                     # mid-travel, both ways
        assert moving.any(axis=0).all(), plan
        assert np.all((ro.finger[moving] > 0.008) & (ro.finger[moving] < 0.014)), (plan, ro.finger[moving].min(),
                                                                                 ro.finger[moving].max())
    assert np.all(np.abs(q[-1]) < 0.002), q[-1]                             # the reverse: shut
