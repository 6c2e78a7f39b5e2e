"""Read-outs and batched success predicates.

`readout(info, sensordata)` slices the scene's sensors into a `Readout` (works on numpy and
jax arrays, any leading world axis). Predicates are instantaneous geometric tests on a
Readout; `settled` adds the conditions a success must meet to count (objects at rest,
nothing in the hand), and `HoldCounter` turns "holds now" into "held for HOLD_STEPS control
steps in a row", so a success is never latched from one frame.

Thresholds (m, rad, m/s) are module constants, documented in envs/README.md.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs import objects as objs
from radar_mjx.envs.scene import SceneInfo
from radar_mjx.envs.tasks import INITIAL, Subtask, TaskSpec

HOLD_STEPS = 20              # 0.4 s at 50 Hz
SPEED_MAX = 0.02             # m/s, every movable object
LID_SPEED_MAX = 0.2          # rad/s
RETURN_TOL_XY = 0.03         # back-to-initial tolerance (m)
RETURN_TOL_Z = 0.012
TARGET_TOL_XY = 0.033        # block centre on the push target (RLBench: 0.0331)
STACK_TOL_XY = 0.02
STACK_Z = (0.044, 0.058)     # top-cube bottom above bottom-cube bottom (m)
LID_CLOSED_MAX = 0.1         # rad
LID_OPEN_MIN = math.pi / 2
UPRIGHT_COS = math.cos(math.radians(30))
FREE_HAND_DIST = 0.07        # TCP this far from every object (or fingers open) = nothing grasped
OPEN_FINGERS = 0.07          # finger opening (m) that counts as released


@dataclasses.dataclass(frozen=True)
class Readout:
    """Per-world state read from sensors (world frame).

    tcp_pos [...,3] m, tcp_quat [...,4] (w,x,y,z), q_arm [...,7] rad, finger [...] opening (m),
    obj_pos [...,K,3] body origin (bottom centre), obj_quat [...,K,4], obj_vel [...,K,3] m/s
    (0 for fixtures), lid [...,K] hinge angle rad (0 where no lid), lid_vel [...,K],
    knob [...,K,3] knob centre (0 where no lid).
    """

    tcp_pos: jax.Array
    tcp_quat: jax.Array
    q_arm: jax.Array
    finger: jax.Array
    obj_pos: jax.Array
    obj_quat: jax.Array
    obj_vel: jax.Array
    lid: jax.Array
    lid_vel: jax.Array
    knob: jax.Array


jax.tree_util.register_dataclass(Readout, data_fields=[f.name for f in dataclasses.fields(Readout)],
                                 meta_fields=[])


def readout(info: SceneInfo, sd) -> Readout:
    """Slice sensordata [..., nsensordata] into a Readout (numpy in -> numpy out)."""
    xp = jnp if isinstance(sd, jax.Array) else np
    s = lambda n: info.sensor(sd, n)  # noqa: E731
    lead = sd.shape[:-1]
    zeros3 = xp.zeros(lead + (3,), sd.dtype)
    zero = xp.zeros(lead, sd.dtype)
    pos, quat, vel, lid, lidv, knob = [], [], [], [], [], []
    for o in info.objects:
        pos.append(s(f"{o.name}_pos"))
        quat.append(s(f"{o.name}_quat"))
        vel.append(s(f"{o.name}_linvel") if o.movable else zeros3)
        if o.kind == "box":
            lid.append(s(f"{o.name}_hinge_q")[..., 0])
            lidv.append(s(f"{o.name}_hinge_qd")[..., 0])
            knob.append(s(f"{o.name}_knob_pos"))
        else:
            lid.append(zero)
            lidv.append(zero)
            knob.append(zeros3)
    q = xp.concatenate([s(f"q_joint{i}") for i in range(1, 8)], -1)
    finger = s("q_finger_joint1")[..., 0] + s("q_finger_joint2")[..., 0]
    return Readout(tcp_pos=s("tcp_pos"), tcp_quat=s("tcp_quat"), q_arm=q, finger=finger,
                   obj_pos=xp.stack(pos, -2), obj_quat=xp.stack(quat, -2), obj_vel=xp.stack(vel, -2),
                   lid=xp.stack(lid, -1), lid_vel=xp.stack(lidv, -1), knob=xp.stack(knob, -2))


def quat_yaw(q):
    """Yaw (rad) of quaternions [..., 4] (w,x,y,z) about world z."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _local_xy(p, origin, quat):
    """xy of points p [...,3] in the yaw frame of (origin [...,3], quat [...,4])."""
    yaw = quat_yaw(quat)
    d = p - origin
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1), d[..., 2]


def _upright(quat):
    """Body z axis . world z for quats [...,4]."""
    x, y = quat[..., 1], quat[..., 2]
    return 1 - 2 * (x * x + y * y)


def subtask_holds(task: TaskSpec, info: SceneInfo, sub: Subtask, ro: Readout, init: Readout) -> jax.Array:
    """Does subtask `sub`'s goal hold now? [...] bool. `init` holds the poses at plan start."""
    k = info.object_index(sub.obj)
    p = ro.obj_pos[..., k, :]
    if sub.skill == "open_lid":
        return ro.lid[..., k] > LID_OPEN_MIN
    if sub.skill == "close_lid":
        return ro.lid[..., k] < LID_CLOSED_MAX
    up = _upright(ro.obj_quat[..., k, :]) >= UPRIGHT_COS
    if sub.dest == INITIAL:
        p0 = init.obj_pos[..., k, :]
        tol = TARGET_TOL_XY if sub.skill == "push" else RETURN_TOL_XY
        ok = jnp.linalg.norm(p[..., :2] - p0[..., :2], axis=-1) <= tol
        return ok & (jnp.abs(p[..., 2] - p0[..., 2]) <= RETURN_TOL_Z) & up
    j = info.object_index(sub.dest)
    d = info.objects[j]
    xy, z = _local_xy(p, ro.obj_pos[..., j, :], ro.obj_quat[..., j, :])
    if sub.skill == "push":
        return jnp.all(jnp.abs(xy) <= TARGET_TOL_XY, -1) & (z <= 0.01) & up
    if sub.skill == "stack":
        under_ok = _upright(ro.obj_quat[..., j, :]) >= UPRIGHT_COS
        return (jnp.linalg.norm(xy, axis=-1) <= STACK_TOL_XY) & (z >= STACK_Z[0]) & (z <= STACK_Z[1]) & up & under_ok
    # pick_place into a container or tray: body origin inside the floor area, resting on it.
    if d.kind == "container":
        half = np.array([objs.CONTAINER_INNER_HALF] * 2)
        floor = objs.CONTAINER_T
    elif d.kind == "tray":
        half = np.array(objs.TRAY_INNER_HALF)
        floor = objs.TRAY_T
    else:
        raise ValueError(f"pick_place destination must be a container or tray, got {d.kind}")
    margin = 0.01
    inside = jnp.all(jnp.abs(xy) <= half - margin, -1)
    return inside & (z >= floor - 0.006) & (z <= floor + 0.02) & up


def settled(info: SceneInfo, ro: Readout) -> jax.Array:
    """Objects at rest and nothing held: [...] bool."""
    movable = np.array([o.movable for o in info.objects])
    speed = jnp.linalg.norm(ro.obj_vel, axis=-1)
    still = jnp.all(jnp.where(movable, speed < SPEED_MAX, True), -1)
    still &= jnp.all(jnp.abs(ro.lid_vel) < LID_SPEED_MAX, -1)
    centre = ro.obj_pos + np.array([0, 0, 0.02])
    dist = jnp.linalg.norm(centre - ro.tcp_pos[..., None, :], axis=-1)
    far = jnp.all(jnp.where(movable, dist > FREE_HAND_DIST, True), -1)
    has_lid = np.array([o.kind == "box" for o in info.objects])
    kdist = jnp.linalg.norm(ro.knob - ro.tcp_pos[..., None, :], axis=-1)
    far &= jnp.all(jnp.where(has_lid, kdist > 0.035, True), -1)
    released = (ro.finger > OPEN_FINGERS) | far
    return still & released


def final_subtasks(plan: tuple[Subtask, ...]) -> tuple[Subtask, ...]:
    """The subtasks whose goal must still hold at the end: the last one per object."""
    last = {}
    for s in plan:
        last[s.obj] = s
    return tuple(s for s in plan if last[s.obj] is s)


def plan_holds(task: TaskSpec, info: SceneInfo, plan: tuple[Subtask, ...], ro: Readout, init: Readout):
    """Conjunction of the final-state goals of a plan: [...] bool."""
    ok = None
    for s in final_subtasks(plan):
        h = subtask_holds(task, info, s, ro, init)
        ok = h if ok is None else ok & h
    return ok


def hold_update(counter: jax.Array, ok: jax.Array) -> jax.Array:
    """Consecutive-step counter: +1 where ok, reset to 0 elsewhere."""
    return jnp.where(ok, counter + 1, 0)
