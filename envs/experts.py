"""Scripted experts: privileged waypoint programs for every skill, and their time tracking.

A `Program` is a short list of TCP waypoints (position, gripper yaw, gripper command,
segment duration) computed from the privileged object poses at the start of a program
phase. The gripper always points down (hand z = -world z); `yaw` turns the finger-closing
axis (hand y) in the table plane. Motion between waypoints uses a minimum-jerk time law, so
a program looks like a person's demonstration: few waypoints, smooth, slow near contact.
Grasps are physical (friction between the finger pads and the object; no welding).

Skills and their phases (each phase is re-planned from the state it starts in, which makes
pushing closed-loop):
  pick_place(o, dest) / stack(o, bottom): 1 phase  approach, grasp, lift, carry, place, release
  push(o, dest):                           2 phases push 65 % of the way, re-aim, finish
  open_lid(box) / close_lid(box):          1 phase  pinch the knob, follow the hinge arc, release
All arrays carry a leading world axis W; yaw angles are unwrapped next to the current yaw.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs import objects as objs
from radar_mjx.envs.math import min_jerk
from radar_mjx.envs.predicates import Readout, quat_yaw
from radar_mjx.envs.scene import GRIPPER_OPEN, SceneInfo
from radar_mjx.envs.tasks import INITIAL, Subtask

OPEN, CLOSED = 1.0, 0.0
HOOK = 0.2                 # grip command for the hook: 1.6 cm finger gap, traps the 2.4 cm knob
HOOK_BELOW = 0.026         # pad centre this far below the knob centre, along the knob stalk (m)
HOOK_SIDE = 0.07           # side offset along the hinge axis for sliding the hook in and out (m)
SAFE_Z = 0.20              # carry height of the TCP (m)
APPROACH_DZ = 0.10         # pre-grasp height above the grasp point (m)
SPEED = 0.35               # free-space TCP speed (m/s)
PUSH_SPEED = 0.08          # m/s while in contact
PUSH_Z = 0.02              # TCP height while pushing (pads 1 cm above the table)
PAD_HALF_X = 0.0095        # pad half-thickness along the push direction (hand x)
ARC_STEPS = 14
SETTLE_S = 0.9             # time after a program for the scene to settle and the hold window
PINCH_S = 1.2              # imported handles: time to close on the handle before pulling (the fingers close slowly)
HOVER_DZ = 0.03            # imported handles: the hand stops this high above the handle before the last descent (m)
BAR_RATIO = 2.0            # a handle this many times longer than thick (horizontally) is a bar, pinched across
BAR_CLEAR_M = 0.007        # pad clearance on each side of a bar while the fingers go down around it (m)
PRESS_M = 0.01             # imported slides: the handle is carried this far past a set point at the range end (m)


@dataclasses.dataclass(frozen=True)
class Program:
    """Waypoints [W, K]: pos [W,K,3] m, yaw [W,K] rad, grip [W,K] (1 open, 0 closed),
    dur [W,K] s (time to reach waypoint k from k-1; dur[:,0] = 0, waypoint 0 = start)."""

    pos: jax.Array
    yaw: jax.Array
    grip: jax.Array
    dur: jax.Array

    @property
    def duration(self) -> float:
        return float(np.max(np.sum(np.asarray(self.dur), -1)))


jax.tree_util.register_dataclass(Program, data_fields=["pos", "yaw", "grip", "dur"], meta_fields=[])


PUSH_FRACTIONS = (0.65, 1.0)   # a push is re-aimed from the block's new pose once on the way


def n_phases(sub: Subtask) -> int:
    return len(PUSH_FRACTIONS) if sub.skill == "push" else 1


def _near_yaw(yaw, ref, period):
    """yaw + n*period closest to ref (the gripper is symmetric under `period`)."""
    return yaw - period * jnp.round((yaw - ref) / period)


def _travel(a, b, speed=SPEED, min_s=0.5):
    return jnp.maximum(jnp.linalg.norm(b - a, axis=-1) / speed, min_s)


def _stack(wps):
    pos = jnp.stack([w[0] for w in wps], 1)
    yaw = jnp.stack([jnp.broadcast_to(w[1], pos.shape[:1]) for w in wps], 1)
    grip = jnp.stack([jnp.broadcast_to(jnp.asarray(w[2], pos.dtype), pos.shape[:1]) for w in wps], 1)
    dur = jnp.stack([jnp.broadcast_to(jnp.asarray(w[3], pos.dtype), pos.shape[:1]) for w in wps], 1)
    return Program(pos=pos, yaw=yaw, grip=grip, dur=dur)


def _grasp_params(o: objs.ObjectSpec, obj_yaw, ref_yaw):
    """Grasp TCP height above the object origin (m) and gripper yaw (rad), from the object's
    geometry (objects.ObjectSpec.grasp_height / grasp_axis)."""
    zg, axis = o.grasp_height, o.grasp_axis
    if axis == "square":
        return zg, _near_yaw(obj_yaw, ref_yaw, math.pi / 2)
    if axis == "y":  # close across the short (local y) side
        return zg, _near_yaw(obj_yaw + math.pi / 2, ref_yaw, math.pi)
    if axis == "x":
        return zg, _near_yaw(obj_yaw, ref_yaw, math.pi)
    return zg, ref_yaw


def _z(xy, z):
    return jnp.concatenate([xy, jnp.broadcast_to(jnp.asarray(z, xy.dtype), xy.shape[:-1] + (1,))], -1)


def _place_xy(info: SceneInfo, sub: Subtask, ro: Readout, init: Readout, k: int):
    """Where (xy) and at what height (m, of the object origin) the object is put down."""
    if sub.dest == INITIAL:
        return init.obj_pos[:, k, :2], init.obj_pos[:, k, 2]
    j = info.object_index(sub.dest)
    d = info.objects[j]
    c = ro.obj_pos[:, j]
    if d.kind == "tray":
        # Two slots along the tray's x axis: laptops left, everything else right.
        off = objs.tray_slot(info.objects[k])
        yaw = quat_yaw(ro.obj_quat[:, j])
        xy = c[:, :2] + off * jnp.stack([jnp.cos(yaw), jnp.sin(yaw)], -1)
        return xy, c[:, 2] + objs.TRAY_T
    if d.region() is not None:   # a container: its floor, at the centre
        return c[:, :2], c[:, 2] + d.region()[1]
    if d.top() is not None:      # stack / place onto a flat top
        return c[:, :2], c[:, 2] + d.top()[1]
    raise ValueError(f"cannot place onto a {d.type_name}")


def pick_place(info: SceneInfo, sub: Subtask, ro: Readout, init: Readout, start_pos, start_yaw) -> Program:
    k = info.object_index(sub.obj)
    o = info.objects[k]
    p = ro.obj_pos[:, k]
    zg, yaw = _grasp_params(o, quat_yaw(ro.obj_quat[:, k]), start_yaw)
    dest_xy, dest_z = _place_xy(info, sub, ro, init, k)
    grasp = _z(p[:, :2], 0).at[:, 2].set(p[:, 2] + zg)
    pre = grasp.at[:, 2].add(APPROACH_DZ)
    lift = grasp.at[:, 2].set(SAFE_Z)
    place = _z(dest_xy, 0).at[:, 2].set(dest_z + zg + 0.004)
    above = place.at[:, 2].set(SAFE_Z)
    up = place.at[:, 2].add(0.12)
    return _stack([
        (start_pos, start_yaw, OPEN, 0.0),
        (pre, yaw, OPEN, _travel(start_pos, pre)),
        (grasp, yaw, OPEN, 0.7),
        (grasp, yaw, CLOSED, 0.5),
        (lift, yaw, CLOSED, 0.7),
        (above, yaw, CLOSED, _travel(lift, above, SPEED * 0.8)),
        (place, yaw, CLOSED, 0.8),
        (place, yaw, OPEN, 0.4),
        (up, yaw, OPEN, 0.6),
    ])


def push(info: SceneInfo, sub: Subtask, ro: Readout, init: Readout, start_pos, start_yaw, phase: int) -> Program:
    k = info.object_index(sub.obj)
    p = ro.obj_pos[:, k, :2]
    if sub.dest == INITIAL:
        goal = init.obj_pos[:, k, :2]
    else:
        goal = ro.obj_pos[:, info.object_index(sub.dest), :2]
    d = goal - p
    dist = jnp.linalg.norm(d, axis=-1, keepdims=True)
    n = d / jnp.maximum(dist, 1e-6)
    # Pushing face is the pads' x face: hand x = (-sin yaw, cos yaw) = n.
    yaw = _near_yaw(jnp.arctan2(-n[:, 0], n[:, 1]), start_yaw, math.pi)
    contact = info.objects[k].push_half + PAD_HALF_X
    frac = PUSH_FRACTIONS[phase]
    behind = _z(p - (contact + 0.035) * n, PUSH_Z)
    end = _z(p + frac * d - contact * n, PUSH_Z)
    back = _z(p + frac * d - (contact + 0.04) * n, PUSH_Z)
    pre = behind.at[:, 2].set(0.12)
    lift = back.at[:, 2].set(0.12)
    return _stack([
        (start_pos, start_yaw, CLOSED, 0.0),
        (pre, yaw, CLOSED, _travel(start_pos, pre)),
        (behind, yaw, CLOSED, 0.7),
        (end, yaw, CLOSED, jnp.maximum(jnp.linalg.norm(end - behind, axis=-1) / PUSH_SPEED, 0.5)),
        (back, yaw, CLOSED, 0.4),
        (lift, yaw, CLOSED, 0.5),
    ])


def knob_position(box_pos, box_quat, theta):
    """World knob centre [...,3] of a box at lid angle theta [...] (rad)."""
    hy, hz = objs.BOX_OUTER_HALF[1], objs.BOX_H
    ky, kz = objs.KNOB_AT, 2 * objs.LID_HALF[2] + objs.KNOB_STALK
    ly = -hy + ky * jnp.cos(theta) - kz * jnp.sin(theta)
    lz = hz + ky * jnp.sin(theta) + kz * jnp.cos(theta)
    yaw = quat_yaw(box_quat)
    return box_pos + jnp.stack([-jnp.sin(yaw) * ly, jnp.cos(yaw) * ly, lz], -1)


def _stalk_dir(box_quat, theta):
    """World unit vector [...,3] along the knob stalk (out of the lid) at lid angle theta."""
    yaw = quat_yaw(box_quat)
    ly, lz = -jnp.sin(theta), jnp.cos(theta)
    return jnp.stack([-jnp.sin(yaw) * ly, jnp.cos(yaw) * ly, lz], -1)


def _hinge_dir(box_quat):
    yaw = quat_yaw(box_quat)
    return jnp.stack([jnp.cos(yaw), jnp.sin(yaw), 0 * yaw], -1)


def lid(info: SceneInfo, sub: Subtask, ro: Readout, init: Readout, start_pos, start_yaw) -> Program:
    """open_lid: hook the knob from the lid side (fingers straddle the stalk, the 2.4 cm knob
    cannot pass the 1.6 cm gap) and pull it along the hinge arc past vertical; the lid then
    falls onto its open stop. close_lid: pinch the knob and carry it along the arc to flat."""
    k = info.object_index(sub.obj)
    theta0 = ro.lid[:, k]
    bp, bq = ro.obj_pos[:, k], ro.obj_quat[:, k]
    yaw = _near_yaw(quat_yaw(bq), start_yaw, math.pi)  # hand y along the hinge axis
    if sub.skill == "open_lid":
        theta1 = jnp.full_like(theta0, 1.85)
        grip = HOOK
        at = lambda th: knob_position(bp, bq, th) - HOOK_BELOW * _stalk_dir(bq, th)  # noqa: E731
        side = HOOK_SIDE * _hinge_dir(bq)
        first = at(theta0)
        wps = [(start_pos, start_yaw, HOOK, 0.0),
               ((first + side).at[:, 2].add(APPROACH_DZ), yaw, HOOK, _travel(start_pos, first + side)),
               (first + side, yaw, HOOK, 0.7), (first, yaw, HOOK, 0.7)]
    else:
        theta1 = jnp.full_like(theta0, 0.0)
        grip = CLOSED
        at = lambda th: knob_position(bp, bq, th)  # noqa: E731
        first = at(theta0)
        pre = first.at[:, 2].add(APPROACH_DZ)
        wps = [(start_pos, start_yaw, OPEN, 0.0), (pre, yaw, OPEN, _travel(start_pos, pre)),
               (first, yaw, OPEN, 0.8), (first, yaw, CLOSED, 0.5)]
    for i in range(1, ARC_STEPS + 1):
        wps.append((at(theta0 + (theta1 - theta0) * i / ARC_STEPS), yaw, grip, 0.25))
    last = wps[-1][0]
    if sub.skill == "open_lid":
        out = last + HOOK_SIDE * _hinge_dir(bq)
        wps += [(out, yaw, HOOK, 0.7), (out.at[:, 2].add(0.10), yaw, OPEN, 0.6)]
    else:
        wps += [(last, yaw, OPEN, 0.4), (last.at[:, 2].add(0.10), yaw, OPEN, 0.6)]
    return _stack(wps)


def handle_position(jf, base_pos, base_quat, q):
    """World handle position [...,3] of an imported articulation (scene.JointFrame jf) with its base
    at (base_pos [...,3], base_quat [...,4]; yaw only) and joint value q [...] (rad or m)."""
    dq = q - jf.q0
    if jf.kind == "slide":
        local = jnp.asarray(jf.handle) + dq[..., None] * jnp.asarray(jf.axis)
    else:   # Rodrigues: the handle turned about the hinge axis through its anchor
        a, r = jnp.asarray(jf.axis), jnp.asarray(jf.handle - jf.anchor)
        c, s = jnp.cos(dq)[..., None], jnp.sin(dq)[..., None]
        local = jnp.asarray(jf.anchor) + r * c + jnp.cross(a, r) * s + a * jnp.dot(a, r) * (1 - c)
    yaw = quat_yaw(base_quat)
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    return base_pos + jnp.stack([cy * local[..., 0] - sy * local[..., 1], sy * local[..., 0] + cy * local[..., 1],
                                 local[..., 2]], -1)


def articulation(info: SceneInfo, sub: Subtask, ro: Readout, init: Readout, start_pos, start_yaw) -> Program:
    """open_lid / close_lid of an imported hinge or drawer: pinch the handle site, carry it along
    the joint's arc or line to the open / closed set point, release, lift. A bar handle (its
    horizontal bounding box BAR_RATIO times longer than thick) is pinched across its thickness,
    the fingers opened only BAR_CLEAR_M beyond it, so the inner pad fits between the bar and the
    front it stands off from; a knob is pinched across the motion (along a hinge's axis, across a
    drawer's slide) from fully open fingers. A slide whose set point is the end of its range (a
    drawer shut against its stop) is carried PRESS_M past it: the stop ends the motion there, and an
    imitation of the demo that lands a few mm short of the demo's hand (cloud registration) still
    reaches the set point instead of stopping that far short of it."""
    k = info.object_index(sub.obj)
    o, jf = info.objects[k], info.joints[info.objects[k].name]
    a = o.entry.articulation
    q0 = ro.lid[:, k]
    q_set = a.open if sub.skill == "open_lid" else a.closed
    q1 = jnp.full_like(q0, q_set + press_past(a, q_set))
    bp, bq = ro.obj_pos[:, k], ro.obj_quat[:, k]
    yaw_b = quat_yaw(bq)
    ax = jf.axis if jf.kind == "hinge" else np.array([-jf.axis[1], jf.axis[0], 0.0])
    half = np.abs(np.asarray(jf.handle_half[:2], np.float64))
    bar = half.max() >= BAR_RATIO * max(half.min(), 1e-4)
    if bar:   # close along the bar's thin side
        ax = np.array([1.0, 0.0, 0.0]) if half[0] < half[1] else np.array([0.0, 1.0, 0.0])
    ready = min(OPEN, (half.min() + BAR_CLEAR_M) / GRIPPER_OPEN) if bar else OPEN
    across = jnp.arctan2(ax[1], ax[0]) + yaw_b          # closing axis (hand y) along `ax`, world
    yaw = _near_yaw(across, start_yaw, math.pi)
    at = lambda q: handle_position(jf, bp, bq, q)  # noqa: E731
    first = at(q0)
    pre = first.at[:, 2].add(APPROACH_DZ)
    hover = first.at[:, 2].add(HOVER_DZ)   # settle above the handle: the last few cm go down slowly
    wps = [(start_pos, start_yaw, OPEN, 0.0), (pre, yaw, ready, _travel(start_pos, pre)),
           (hover, yaw, ready, 0.8), (first, yaw, ready, 0.7), (first, yaw, CLOSED, PINCH_S)]
    for i in range(1, ARC_STEPS + 1):
        wps.append((at(q0 + (q1 - q0) * i / ARC_STEPS), yaw, CLOSED, 0.25))
    last = wps[-1][0]
    wps += [(last, yaw, ready, 0.4), (last.at[:, 2].add(0.10), yaw, ready, 0.6)]
    return _stack(wps)


def press_past(a, q_set: float) -> float:
    """How far (joint units) the expert carries an imported articulation (catalog.Articulation a) past
    its set point q_set: PRESS_M beyond a slide's range end (signed outwards), 0 for a set point inside
    the range and for hinges (a downward gripper cannot press a hinge past its stop)."""
    if a.kind != "slide":
        return 0.0
    lo, hi = min(a.range), max(a.range)
    return PRESS_M if abs(q_set - hi) < 1e-6 else -PRESS_M if abs(q_set - lo) < 1e-6 else 0.0


def program(info: SceneInfo, sub: Subtask, ro: Readout, init: Readout, start_pos, start_yaw, phase: int = 0):
    """The waypoint program of one subtask phase for all worlds."""
    if sub.skill in ("pick_place", "stack"):
        return pick_place(info, sub, ro, init, start_pos, start_yaw)
    if sub.skill == "push":
        return push(info, sub, ro, init, start_pos, start_yaw, phase)
    if info.objects[info.object_index(sub.obj)].imported:
        return articulation(info, sub, ro, init, start_pos, start_yaw)
    return lid(info, sub, ro, init, start_pos, start_yaw)


def track(prog: Program, t) -> tuple[jax.Array, jax.Array, jax.Array]:
    """TCP target at time t (s, scalar or [W]) along a program: pos [W,3], yaw [W], grip [W]."""
    ends = jnp.cumsum(prog.dur, -1)                                   # [W,K]
    t = jnp.broadcast_to(jnp.asarray(t, ends.dtype), ends.shape[:1])
    kk = prog.dur.shape[1]
    i = jnp.clip(jnp.sum(ends <= t[:, None], -1), 1, kk - 1)          # segment i: (i-1 -> i)
    t0 = jnp.take_along_axis(ends, (i - 1)[:, None], 1)[:, 0]
    dur = jnp.take_along_axis(prog.dur, i[:, None], 1)[:, 0]
    s = jnp.clip((t - t0) / jnp.maximum(dur, 1e-6), 0.0, 1.0)
    s = min_jerk(s)
    done = t >= ends[:, -1]
    s = jnp.where(done, 1.0, s)
    take = lambda a, j: jnp.take_along_axis(a, j.reshape(j.shape + (1,) * (a.ndim - 1)), 1)[:, 0]  # noqa: E731
    pa, pb = take(prog.pos, i - 1), take(prog.pos, i)
    ya, yb = take(prog.yaw, i - 1), take(prog.yaw, i)
    pos = pa + s[:, None] * (pb - pa)
    yaw = ya + s * (yb - ya)
    grip = take(prog.grip, i)
    return pos, yaw, grip
