"""Success predicates on hand-placed scenes (poses set directly, sensors from mj_forward)."""

import mujoco
import numpy as np
import pytest

from radar_mjx.envs import predicates as P, scene, spawn, tasks
from radar_mjx.envs.tasks import INITIAL, Subtask


def _scene(tid):
    t = tasks.get_task(tid)
    m, info, _ = scene.build_scene(t.objects)
    qpos, mpos, mquat = spawn.initial_state(t, info, spawn.sample_layouts(t, spawn.world_keys(0, 1)))
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[0], mpos[0], mquat[0]
    mujoco.mj_forward(m, d)
    return t, m, info, d


def _ro(m, info, d):
    mujoco.mj_forward(m, d)
    return P.readout(info, d.sensordata[None].copy())


def _put(info, d, name, xyz, yaw=0.0):
    a = info.free_qadr[info.object_index(name)]
    d.qpos[a:a + 3] = xyz
    d.qpos[a + 3:a + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]


def test_cube_in_container_holds_only_inside_on_the_floor():
    """pick_place into the container: inside the floor area and resting on it."""
    t, m, info, d = _scene("container_block")
    init = _ro(m, info, d)
    sub = Subtask("pick_place", "red_cube", "container")
    c = d.mocap_pos[info.mocap_id[info.object_index("container")]]
    _put(info, d, "red_cube", [c[0], c[1], 0.01])
    assert P.subtask_holds(t, info, sub, _ro(m, info, d), init)[0]
    _put(info, d, "red_cube", [c[0], c[1], 0.08])          # held above the container
    assert not P.subtask_holds(t, info, sub, _ro(m, info, d), init)[0]
    _put(info, d, "red_cube", [c[0] + 0.3, c[1], 0.0])     # on the table beside it
    assert not P.subtask_holds(t, info, sub, _ro(m, info, d), init)[0]


def test_back_to_initial_uses_the_start_pose():
    """pick_place(o, initial) holds within 3 cm of the pose at plan start."""
    t, m, info, d = _scene("container_block")
    init = _ro(m, info, d)
    sub = Subtask("pick_place", "red_cube", INITIAL)
    assert P.subtask_holds(t, info, sub, _ro(m, info, d), init)[0]
    p0 = d.qpos[info.free_qadr[0]:info.free_qadr[0] + 3].copy()
    _put(info, d, "red_cube", p0 + [0.02, 0.0, 0.0])
    assert P.subtask_holds(t, info, sub, _ro(m, info, d), init)[0]
    _put(info, d, "red_cube", p0 + [0.05, 0.0, 0.0])
    assert not P.subtask_holds(t, info, sub, _ro(m, info, d), init)[0]


def test_push_target_and_stack_geometry():
    """push: block centre within 3.3 cm of the target centre; stack: top cube resting on the bottom one."""
    t, m, info, d = _scene("push_stack_blocks")
    init = _ro(m, info, d)
    tgt = d.mocap_pos[info.mocap_id[info.object_index("target")]].copy()
    _put(info, d, "red_cube", [tgt[0] + 0.02, tgt[1], 0.0], yaw=0.3)
    _put(info, d, "blue_cube", [tgt[0] + 0.025, tgt[1] + 0.005, 0.05], yaw=0.1)
    ro = _ro(m, info, d)
    assert P.subtask_holds(t, info, Subtask("push", "red_cube", "target"), ro, init)[0]
    assert P.subtask_holds(t, info, Subtask("stack", "blue_cube", "red_cube"), ro, init)[0]
    assert P.plan_holds(t, info, t.forward, ro, init)[0]
    _put(info, d, "red_cube", [tgt[0] + 0.05, tgt[1], 0.0])
    _put(info, d, "blue_cube", [tgt[0] + 0.2, tgt[1], 0.0])
    ro = _ro(m, info, d)
    assert not P.subtask_holds(t, info, Subtask("push", "red_cube", "target"), ro, init)[0]
    assert not P.subtask_holds(t, info, Subtask("stack", "blue_cube", "red_cube"), ro, init)[0]


@pytest.mark.parametrize("angle,closed,open_", [(0.0, True, False), (0.5, False, False), (1.9, False, True)])
def test_lid_predicates(angle, closed, open_):
    """close_lid below 0.1 rad, open_lid above pi/2."""
    t, m, info, d = _scene("open_box")
    init = _ro(m, info, d)
    d.qpos[info.hinge_qadr["box"]] = angle
    ro = _ro(m, info, d)
    assert bool(P.subtask_holds(t, info, Subtask("close_lid", "box"), ro, init)[0]) == closed
    assert bool(P.subtask_holds(t, info, Subtask("open_lid", "box"), ro, init)[0]) == open_


def test_settled_needs_rest_and_an_empty_hand():
    """A moving object, or the closed hand at an object, is not settled."""
    t, m, info, d = _scene("stack_block")
    assert P.settled(info, _ro(m, info, d))[0]
    dof = m.jnt_dofadr[m.joint("red_cube_joint").id]
    d.qvel[dof] = 0.1
    assert not P.settled(info, _ro(m, info, d))[0]
    d.qvel[:] = 0
    d.qpos[info.finger_qadr] = 0.02                       # fingers half closed ...
    ro = _ro(m, info, d)
    cube = ro.obj_pos[0, 0] + [0, 0, 0.02]
    fake = P.Readout(**{**ro.__dict__, "tcp_pos": cube[None]})   # ... at the cube
    assert not P.settled(info, fake)[0]


def test_hold_counter_resets_on_a_single_miss():
    """Success must hold for consecutive steps; one miss restarts the count."""
    c = np.zeros(1, np.int32)
    for ok in [1] * 10 + [0] + [1] * 5:
        c = P.hold_update(c, np.array([bool(ok)]))
    assert int(c[0]) == 5


def test_final_subtasks_keep_last_goal_per_object():
    """close then open: only the open goal must hold at the end."""
    plan = tasks.get_task("close_open_box").forward
    assert P.final_subtasks(plan) == (Subtask("open_lid", "box"),)
    assert P.final_subtasks(tasks.get_task("push_stack_blocks").forward) == tasks.get_task("push_stack_blocks").forward
