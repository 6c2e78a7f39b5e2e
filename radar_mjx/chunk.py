"""One task group's tick as pure functions: `chunk_step(static, carry, sim, key, params)`.

A tick is one executor chunk of H control steps for every world of the group:

    cloud = observe(sim)  (segmented, masked)                      chunk_begin
    exec  = begin/act(demo, cloud)   -> H EE targets
    for H steps: q* = ik(targets); physics(q*, 4);                  control, physics
                 goal hold counter + settle window; subtask end     post

`chunk_step` is the whole tick for an engine whose physics is traceable (MJX): one `lax.scan` of
the H control steps, returning the chunk's records (episode_buffer.Chunks) with the carry and the
physics. `chunk_begin`, `control` and `post` are its pieces; an engine that steps on the host
(MuJoCo C) runs the same pieces around its own stepping (steppers.HostStepper). Everything here is
a function of `ChunkStatic` (the group's scene, goals and executor: constants of the trace) and
arrays; nothing is engine-specific except what `static.engine` gives.

Worlds that wait for the VLM hold their pose (masked), the others keep stepping. A forward plan
that starts away from home first runs a homing motion (lift, then a joint move home; part of the
episode): `control` carries it out, routing decides it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import episode_buffer
from radar_mjx.carry import Carry
from radar_mjx.envs import ik, kinematics, observation, predicates, scene as scene_lib
from radar_mjx.envs.math import make_pose, min_jerk, quat_to_mat
from radar_mjx.envs.tasks import Subtask, TaskSpec
from radar_mjx.policy.protocol import ExecObs, Executor

H = 8                      # executor chunk: control steps per act() call and per factory tick
NUM_POINTS = 512           # observed cloud size
SETTLE_STEPS = 45          # 0.9 s after the executor is done: the goal must hold for the last HOLD_STEPS
HOME_LIFT_STEPS = 24       # homing before a forward plan that starts away from home: straight up ...
HOME_LIFT_M = 0.08         # ... by this much (clear of what the hand just released), then
HOME_MOVE_STEPS = 56       # a minimum-jerk joint move to the home posture; 80 steps = 10 chunks, 1.6 s
HOME_STEPS = HOME_LIFT_STEPS + HOME_MOVE_STEPS


@dataclasses.dataclass(frozen=True)
class ChunkStatic:
    """The constants of a group's tick: info (SceneInfo), spec (its cloud spec), task (the group's
    TaskSpec), chain (the arm's kinematics), plan_steps (the goals the hold counter evaluates),
    executor (policy.protocol.Executor), mask_objects (False: the masking ablation), w (worlds),
    engine (the group's physics engine: `chunk_step` steps it inside the trace)."""

    info: scene_lib.SceneInfo
    spec: Any
    task: TaskSpec
    chain: kinematics.ArmChain
    plan_steps: tuple[Subtask, ...]
    executor: Executor
    mask_objects: bool
    w: int
    engine: Any


def ee_pose(ro) -> jax.Array:
    """TCP poses [..., 4, 4] (world frame, m) of a Readout."""
    return make_pose(quat_to_mat(ro.tcp_quat), ro.tcp_pos)


def observe(static: ChunkStatic, sd, key):
    """The full segmented cloud [W, NUM_POINTS] of every world from its sensordata sd [W, ns]."""
    pos, quat = static.info.body_poses(sd, static.spec.tracked_bodies)
    return observation.observe_batch(static.spec, pos, quat, jax.random.split(key, static.w), num_points=NUM_POINTS)


def select(static: ChunkStatic, cloud, ids):
    """Per world: the cloud masked to the world's relevant ids [W, K] (0 = unused)."""
    def one(c, rel, k):
        return observation.mask_objects(c, rel, k, NUM_POINTS)
    return jax.vmap(one)(cloud, ids, jax.random.split(jax.random.PRNGKey(0), static.w))


def latch_done(exec_done, run, done):
    """The executor's end of a subtask, latched: once a running world's executor says done, it stays done."""
    return exec_done | (run & done)


def chunk_begin(static: ChunkStatic, c: Carry, key, params=None):
    """Observation + executor begin/act at the start of a chunk -> (carry, targets [W, H, 4, 4],
    grips [W, H], run [W], full cloud). A homing world begins its subtask when homing is over; the
    worlds not running keep their executor state."""
    ro = predicates.readout(static.info, c.sd)
    full = observe(static, c.sd, key)
    seen = select(static, full, c.relevant)
    obj_id, dest_id, seen_ids = c.obj_id, c.dest_id, seen.object_id
    if not static.mask_objects:   # the ablation: every valid point is the reference, no object is named
        obj_id, dest_id = jnp.full_like(obj_id, -1), jnp.full_like(dest_id, -1)
        seen_ids = jnp.where(seen.valid, -1, 0).astype(seen_ids.dtype)
    obs = ExecObs(points=seen.points, object_id=seen_ids, valid=seen.valid, ee=ee_pose(ro),
                  grip=c.grip, obj_id=obj_id, dest_id=dest_id, anchor_pts=c.anchor_pts,
                  anchor_ok=c.anchor_ok)
    ready = c.homing == 0
    ex = static.executor.begin(params, c.ex, c.begin & ready, obs)
    run = c.active & ~c.exec_done & ready
    ex, tg, gr, done = static.executor.act(params, ex, obs, run, jax.random.fold_in(key, 1))
    c = c.replace(ex=ex, begin=c.begin & ~ready, exec_done=latch_done(c.exec_done, run, done))
    return c, tg, gr, run, full


def control(static: ChunkStatic, c: Carry, tg, gr, run):
    """IK for one control step: (carry, ctrl [W, nu]) (held pose where the world is not running; the
    homing motion where it is homing: lift by IK, then a joint-space move to Q_HOME)."""
    homing = c.homing
    lifting = homing > HOME_MOVE_STEPS
    moving = (homing > 0) & ~lifting
    target = jnp.where(lifting[:, None, None], c.home_lift, tg)
    q_ik, _, _ = ik.solve_batch(static.chain, c.q_cmd, target, iters=8)
    u = min_jerk(jnp.clip((HOME_MOVE_STEPS - homing + 1) / HOME_MOVE_STEPS, 0.0, 1.0))[:, None]
    q_home = jnp.asarray(scene_lib.Q_HOME, c.q_cmd.dtype)
    q_move = c.home_from + u * (q_home - c.home_from)
    q = jnp.where(moving[:, None], q_move, jnp.where((run | lifting)[:, None], q_ik, c.q_cmd))
    g = jnp.where(homing > 0, 1.0, jnp.where(run, gr, c.grip))
    ctrl = jnp.concatenate([q, (g * scene_lib.GRIPPER_OPEN)[:, None]], -1)
    return c.replace(q_cmd=q, grip=g, homing=jnp.maximum(homing - 1, 0),
                     home_from=jnp.where(lifting[:, None], q, c.home_from)), ctrl


def post(static: ChunkStatic, c: Carry, sd):
    """Goal hold counter and settle window after one control step (sd [W, ns] its sensordata)."""
    info = static.info
    ro = predicates.readout(info, sd)
    holds = jnp.stack([predicates.subtask_holds(static.task, info, s, ro, c.init_ro) for s in static.plan_steps], -1)
    mine = jnp.take_along_axis(holds, c.goal[:, None], 1)[:, 0] & predicates.settled(info, ro)
    working = c.active
    hold = jnp.where(working, predicates.hold_update(c.hold, mine), c.hold)
    settle = jnp.where(working & c.exec_done, c.settle + 1, c.settle)
    nsub = jnp.where(working, c.nsub + 1, c.nsub)
    ended = working & ((settle >= SETTLE_STEPS) | (nsub >= c.max_steps))
    return c.replace(sd=sd, ro=ro, hold=hold, settle=settle, nsub=nsub, ended=c.ended | ended,
                     active=working & ~ended)


def records(tg, gr, full, sds, ctrls, state) -> episode_buffer.Chunks:
    """One tick's records [W, ...] (episode_buffer.Chunks): sds / ctrls [W, H, ...] per control step,
    the executor's targets and grips, the full cloud at the chunk start, the physics state after."""
    xp = jnp if isinstance(sds, jax.Array) else np
    return episode_buffer.Chunks(sd=sds, ctrl=ctrls, target=tg, grip=gr, points=xp.asarray(full.points, xp.float16),
                                 ids=xp.asarray(full.object_id, xp.int16), state=state)


def chunk_step(static: ChunkStatic, c: Carry, sim, key, params=None):
    """One tick of every world of the group with traceable physics (static.engine's step inside the
    trace): (carry, sim, records Chunks [W, ...]). Pure: jit it (steppers.FusedStepper)."""
    engine = static.engine
    c, tg, gr, run, full = chunk_begin(static, c, key, params)

    def body(carry, j):
        c, sim = carry
        c, ctrl = control(static, c, tg[:, j], gr[:, j], run)
        sim = engine.step(sim, ctrl, scene_lib.N_SUBSTEPS)
        c = post(static, c, engine.sensordata(sim))
        return (c, sim), (engine.sensordata(sim), ctrl)

    (c, sim), (sds, ctrls) = jax.lax.scan(body, (c, sim), jnp.arange(H))
    c = c.replace(finite=engine.is_finite(sim))
    rec = records(tg, gr, full, jnp.moveaxis(sds, 0, 1), jnp.moveaxis(ctrls, 0, 1), engine.state_array(sim))
    return c, sim, rec
