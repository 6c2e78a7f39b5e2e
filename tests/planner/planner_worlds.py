"""Shared scene builders for the planner tests (imported by conftest.py and the tests).

Hand-placed world states for planner tests: poses set directly, sensors from mj_forward.

`place(info, d, sub, p0)` puts the scene into the goal state of one subtask (as an expert
would leave it); `task_worlds(tid, n, seed)` spawns n seeded worlds of a task and walks each
along its forward + reverse plan by a different number of steps, so checks of every subtask
see both outcomes.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")   # before mujoco is imported, for the render test

import dataclasses  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from radar_mjx.envs import objects as objs, predicates as P, scene, spawn, tasks  # noqa: E402
from radar_mjx.envs.tasks import INITIAL, Subtask  # noqa: E402


def _set(info, d, name, xyz, quat=(1.0, 0.0, 0.0, 0.0)):
    a = info.free_qadr[info.object_index(name)]
    d.qpos[a:a + 3] = xyz
    d.qpos[a + 3:a + 7] = quat


def _pose(info, d, name):
    """Body origin and yaw of an object in the current MjData (after mj_forward)."""
    k = info.object_index(name)
    o = info.objects[k]
    if o.movable:
        a = info.free_qadr[k]
        q = d.qpos[a + 3:a + 7]
        return d.qpos[a:a + 3].copy(), np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    mid = info.mocap_id[k]
    q = d.mocap_quat[mid]
    return d.mocap_pos[mid].copy(), np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))


def place(info, d, sub: Subtask, qpos0: np.ndarray, slot: int = 0):
    """Move the scene into the goal state of `sub` (qpos0: the plan-start qpos)."""
    if sub.skill in ("open_lid", "close_lid"):
        d.qpos[info.hinge_qadr[sub.obj]] = 1.9 if sub.skill == "open_lid" else 0.0
        return
    if sub.dest == INITIAL:
        a = info.free_qadr[info.object_index(sub.obj)]
        d.qpos[a:a + 7] = qpos0[a:a + 7]
        return
    p, yaw = _pose(info, d, sub.dest)
    dest = info.objects[info.object_index(sub.dest)]
    if sub.skill == "stack":
        _set(info, d, sub.obj, p + [0, 0, 2 * objs.CUBE_HALF], (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)))
    elif sub.skill == "push":
        _set(info, d, sub.obj, p)
    else:
        off = np.array([0.0, (-0.05, 0.06)[slot % 2] if dest.kind == "tray" else 0.0])
        c, s = np.cos(yaw), np.sin(yaw)
        xy = p[:2] + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
        floor = objs.TRAY_T if dest.kind == "tray" else objs.CONTAINER_T
        _set(info, d, sub.obj, [xy[0], xy[1], floor])


@dataclasses.dataclass
class TaskWorlds:
    """n worlds of one task: ro / init Readouts [n, ...] (numpy), steps applied per world,
    plus the model and the qpos of each world's final state (for rendering)."""

    task: tasks.TaskSpec
    model: mujoco.MjModel
    info: scene.SceneInfo
    ro: P.Readout
    init: P.Readout
    applied: list
    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray


def layouts(t: tasks.TaskSpec, n: int, seed: int) -> spawn.Layout:
    """Quick numpy layouts (no jit): objects on a jittered grid over the workspace, far enough
    apart for every footprint, relative placements ignored. pos [n, K, 2], yaw [n, K]."""
    rng = np.random.default_rng(seed)
    k = len(t.objects)
    cells = np.array([(x, y) for x in (0.40, 0.60) for y in (-0.24, 0.0, 0.24)])
    pos = np.zeros((n, k, 2))
    yaw = rng.uniform(-0.3, 0.3, (n, k))
    for w in range(n):
        pick = rng.permutation(len(cells))[:k]
        pos[w] = cells[pick] + rng.uniform(-0.02, 0.02, (k, 2))
    return spawn.Layout(pos=pos, yaw=yaw, ok=np.ones(n, bool))


def task_worlds(tid: str, n: int, seed: int = 0, walk: bool = True) -> TaskWorlds:
    t = tasks.get_task(tid)
    m, info, _ = scene.build_scene(t.objects)
    qpos, mpos, mquat = spawn.initial_state(t, info, layouts(t, n, seed))
    d = mujoco.MjData(m)
    steps = t.forward + t.reverse
    sd, sd0, applied, qf = [], [], [], []
    for w in range(n):
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[w], mpos[w], mquat[w]
        mujoco.mj_forward(m, d)
        sd0.append(d.sensordata.copy())
        k = w % (len(steps) + 1) if walk else 0
        for j, s in enumerate(steps[:k]):
            place(info, d, s, qpos[w], slot=j)
            mujoco.mj_forward(m, d)
        sd.append(d.sensordata.copy())
        applied.append(steps[:k])
        qf.append(d.qpos.copy())
    return TaskWorlds(t, m, info, P.readout(info, np.stack(sd)), P.readout(info, np.stack(sd0)), applied,
                      np.stack(qf), mpos, mquat)


