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
from radar_mjx.envs.catalog import IN_ABOVE_FLOOR_M
from radar_mjx.envs.scene import SceneInfo
from radar_mjx.envs.tasks import Subtask, TaskSpec, relation

HOLD_STEPS = 20              # 0.4 s at 50 Hz
SPEED_MAX = 0.02             # m/s, every movable object
LID_SPEED_MAX = 0.2          # rad/s
SLIDE_SPEED_MAX = 0.02       # m/s, an imported drawer
RETURN_TOL_XY = 0.03         # back-to-initial tolerance (m)
RETURN_TOL_Z = 0.012
TARGET_TOL_XY = 0.033        # block centre on the push target (RLBench: 0.0331)
STACK_TOL_XY = 0.02
STACK_Z = (0.044, 0.058)     # top-cube bottom above bottom-cube bottom (m)
ON_BELOW, ON_ABOVE = 0.006, 0.008   # other flat tops: the top object's bottom this far below / above it (m)
PLACE_MARGIN = 0.01          # "in" / placed "on": origin this far inside the region's edges (m)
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
    (0 for fixtures), lid [...,K] articulation joint value (the box lid's hinge angle, rad; an
    imported hinge rad or drawer slide m; 0 where none), lid_vel [...,K] its rate,
    knob [...,K,3] handle centre (the box knob, an imported handle site; 0 where none).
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
        if o.articulated:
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


def articulation_holds(o: objs.ObjectSpec, q, want_open: bool):
    """Is articulated object `o` open (want_open) or closed at joint value q [...]? The box: lid
    angle thresholds; imported: within the entry's tolerance of its closed / open set point."""
    if o.kind == "box":
        return q > LID_OPEN_MIN if want_open else q < LID_CLOSED_MAX
    a = o.entry.articulation
    if not want_open:
        return jnp.abs(q - a.closed) <= a.tolerance
    return (q >= a.open - a.tolerance) if a.open >= a.closed else (q <= a.open + a.tolerance)


def stack_z(bottom: objs.ObjectSpec) -> tuple[float, float]:
    """Range (m) of the top object's origin above the bottom object's origin for "on"."""
    if bottom.kind == "cube":
        return STACK_Z
    return (bottom.height - ON_BELOW, bottom.height + ON_ABOVE)


def subtask_holds(task: TaskSpec, info: SceneInfo, sub: Subtask, ro: Readout, init: Readout) -> jax.Array:
    """Does subtask `sub`'s goal hold now? [...] bool. `init` holds the poses at plan start.

    The goal is derived from the subtask's relation (tasks.relation): open / closed (the joint),
    initial (back within RETURN_TOL of the plan-start pose), at (on the push target), on (on a
    flat top: stacked, or placed onto a surface), in (inside a container's region, on its floor).
    """
    k = info.object_index(sub.obj)
    p = ro.obj_pos[..., k, :]
    rel = relation(info.objects, sub)
    if rel in ("open", "closed"):
        return articulation_holds(info.objects[k], ro.lid[..., k], rel == "open")
    up = _upright(ro.obj_quat[..., k, :]) >= UPRIGHT_COS
    if rel == "initial":
        p0 = init.obj_pos[..., k, :]
        tol = TARGET_TOL_XY if sub.skill == "push" else RETURN_TOL_XY
        ok = jnp.linalg.norm(p[..., :2] - p0[..., :2], axis=-1) <= tol
        return ok & (jnp.abs(p[..., 2] - p0[..., 2]) <= RETURN_TOL_Z) & up
    j = info.object_index(sub.dest)
    d = info.objects[j]
    xy, z = _local_xy(p, ro.obj_pos[..., j, :], ro.obj_quat[..., j, :])
    if rel == "at":
        return jnp.all(jnp.abs(xy) <= TARGET_TOL_XY, -1) & (z <= 0.01) & up
    if rel == "on":
        lo, hi = stack_z(d)
        under_ok = _upright(ro.obj_quat[..., j, :]) >= UPRIGHT_COS
        if sub.skill == "stack":
            near = jnp.linalg.norm(xy, axis=-1) <= STACK_TOL_XY
        else:   # placed onto a surface: the origin anywhere on the top, a margin in from its edges
            near = jnp.all(jnp.abs(xy) <= d.top()[0] - PLACE_MARGIN, -1)
        return near & (z >= lo) & (z <= hi) & up & under_ok
    # in: body origin inside the container's floor area (shrunk by a margin), resting on the floor.
    half, floor = d.region()
    inside = jnp.all(jnp.abs(xy) <= half - PLACE_MARGIN, -1)
    return inside & (z >= floor - 0.006) & (z <= floor + IN_ABOVE_FLOOR_M) & up


def settled(info: SceneInfo, ro: Readout) -> jax.Array:
    """Objects at rest and nothing held: [...] bool."""
    movable = np.array([o.movable for o in info.objects])
    speed = jnp.linalg.norm(ro.obj_vel, axis=-1)
    still = jnp.all(jnp.where(movable, speed < SPEED_MAX, True), -1)
    slides = np.array([o.imported and o.articulated and o.entry.articulation.kind == "slide" for o in info.objects])
    if slides.any():
        still &= jnp.all(jnp.abs(ro.lid_vel) < np.where(slides, SLIDE_SPEED_MAX, LID_SPEED_MAX), -1)
    else:
        still &= jnp.all(jnp.abs(ro.lid_vel) < LID_SPEED_MAX, -1)
    centre = ro.obj_pos + np.array([0, 0, 0.02])
    dist = jnp.linalg.norm(centre - ro.tcp_pos[..., None, :], axis=-1)
    far = jnp.all(jnp.where(movable, dist > FREE_HAND_DIST, True), -1)
    has_lid = np.array([o.articulated for o in info.objects])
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
