"""Closed-loop evaluation of an executor on a task's forward plan (and optionally its reverse).

Per subtask: retrieve one library demo (same skill, then same object kind, then same
destination kind), `begin` the executor with it, then every H control steps observe the
segmented cloud (masked to the subtask's relevant objects, or the whole scene for the masking
ablation), `act`, and track the H EE targets with batched IK on the engine. A subtask ends
when the executor says done (or at its time limit); it succeeds if its goal then holds in a
settled scene for HOLD_STEPS consecutive steps, exactly as for the scripted experts.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.datasets.library import Library
from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import experts, ik, kinematics, observation, predicates, scene as scene_lib, spawn
from radar_mjx.envs.math import quat_to_mat
from radar_mjx.envs.tasks import INITIAL, Subtask, TaskSpec
from radar_mjx.policy import protocol
from radar_mjx.policy.executor import GNNPolicy
from radar_mjx.policy.protocol import ExecObs

NUM_POINTS = 512
SETTLE_STEPS = int(experts.SETTLE_S / scene_lib.CTRL_DT_S)


@dataclasses.dataclass
class EvalResult:
    task: str
    executor: str
    mask: bool
    seed: int
    forward: np.ndarray          # [W] bool: every forward subtask and the forward plan's final goals held
    subtasks: np.ndarray         # [W, S] bool: forward subtasks
    demos: list
    wall_s: float
    trace: list = dataclasses.field(default_factory=list)   # (subtask, sensordata [W, ns]) per control step if record
    reverse: np.ndarray | None = None           # [W] bool: the LIFO reverse, run after the forward (reverse=True)
    reverse_subtasks: np.ndarray | None = None  # [W, S] bool

    def summary(self) -> dict:
        out = {"task": self.task, "executor": self.executor, "mask": self.mask, "seed": self.seed,
               "rollouts": int(self.forward.size), "forward_success": round(float(self.forward.mean()), 4),
               "subtask_success": self.subtasks.mean(0).round(4).tolist(), "demos": self.demos,
               "wall_s": round(self.wall_s, 1)}
        if self.reverse is not None:
            # As in the factory (a reverse is attempted after a successful forward): the reverse rate is
            # over the worlds whose forward succeeded; `reverse_success_all` also counts failed forwards.
            n_fwd = int(self.forward.sum())
            out["reverse_success"] = round(float(self.reverse[self.forward].mean()), 4) if n_fwd else None
            out["reverse_success_all"] = round(float((self.reverse & self.forward).mean()), 4)
            out["reverse_subtask_success"] = self.reverse_subtasks.mean(0).round(4).tolist()
        return out


def pick_demo(lib: Library, task: TaskSpec, sub: Subtask, which: int = 0) -> str:
    o = task.object(sub.obj)
    dest_kind = "initial" if sub.dest in (INITIAL, "") and sub.skill in ("pick_place", "push") else (
        task.object(sub.dest).kind if sub.dest not in (INITIAL, "") else "")
    cands = lib.retrieve(sub.skill, o.kind, dest_kind, k=8)
    if not cands:
        raise LookupError(f"library has no demo for skill {sub.skill!r}")
    return cands[min(which, len(cands) - 1)].id


def _ee(ro) -> jax.Array:
    R = quat_to_mat(ro.tcp_quat)
    return jnp.concatenate([jnp.concatenate([R, ro.tcp_pos[..., None]], -1),
                            jnp.broadcast_to(jnp.array([0, 0, 0, 1.0]), R.shape[:-2] + (1, 4))], -2)


def run_executor(task: TaskSpec, *, worlds: int, seed: int = 0, mask: bool = True, library: Library | None = None,
                 engine: str = "cpu", horizon: int = 8, demo_index: int = 0, reverse: bool = False,
                 record: bool = False, policy: GNNPolicy | None = None,
                 max_calls: int | None = None) -> EvalResult:
    """Run an executor on `worlds` seeded worlds of `task`: the forward plan, then (reverse=True)
    its LIFO reverse from wherever the forward left each world, back to the plan-start poses. The
    executor (policy/protocol.py) is the retargeting one, or the graph-diffusion policy when
    `policy` is given (its context: cfg.n_demos library demos of the subtask's skill; its horizon
    replaces `horizon`). max_calls caps the executor calls per subtask (default: the retrieved
    demo's duration plus slack)."""
    lib = library or Library.load()
    m, info, _ = scene_lib.build_scene(task.objects)
    eng = engines_lib.make_engine(engine, m, worlds)
    chain = kinematics.ArmChain.from_model(m)
    spec = observation.CloudSpec.from_model(m, info.object_bodies(), samples_per_object=1024, seed=0)
    all_ids = jnp.arange(1, len(task.objects) + 1, dtype=jnp.int32)
    names = [o.name for o in task.objects]
    if policy is not None:
        horizon = policy.cfg.horizon
    ex = protocol.make("gnn" if policy is not None else "retarget", horizon=horizon, policy=policy)
    begin = jax.jit(ex.begin)
    act = jax.jit(ex.act)
    everyone = jnp.ones(worlds, bool)

    init = spawn.seeded_init(task, info, spawn.world_keys(seed, worlds))
    t0 = time.perf_counter()
    sim = spawn.reset_settled(eng, init)
    sd = jnp.asarray(eng.sensordata(sim))
    init_ro = predicates.readout(info, sd)
    key = jax.random.PRNGKey(seed)

    @jax.jit
    def observe(sd, key, relevant):
        pos, quat = info.body_poses(sd, spec.tracked_bodies)
        cloud = observation.observe_batch(spec, pos, quat, jax.random.split(key, worlds), num_points=NUM_POINTS)
        masked = jax.vmap(lambda c, k: observation.mask_objects(c, relevant, k, NUM_POINTS))(
            cloud, jax.random.split(jax.random.fold_in(key, 1), worlds))
        return masked

    @jax.jit
    def track(q, target, grip):
        q, _, _ = ik.solve_batch(chain, q, target, iters=8)
        return q, jnp.concatenate([q, (grip * scene_lib.GRIPPER_OPEN)[:, None]], -1)

    # The objects' start clouds: anchors for back-to-initial subtasks.
    start_cloud = observe(sd, jax.random.fold_in(key, 7), all_ids)
    q_cmd = jnp.tile(jnp.asarray(scene_lib.Q_HOME), (worlds, 1))
    grip_cmd = jnp.ones(worlds)
    state = ex.init(worlds)
    steps_plan = task.forward + (task.reverse if reverse else ())
    n_fwd = len(task.forward)
    ok = np.zeros((worlds, len(steps_plan)), bool)
    demos = []
    trace = []
    fwd = None
    for si, sub in enumerate(steps_plan):
        if si == n_fwd:   # the forward is over: judge it before the reverse moves anything
            fwd = _plan_ok(task, info, task.forward, ok[:, :n_fwd], sd, init_ro, eng, sim)
        n_ctx = policy.cfg.n_demos if policy is not None else 1
        ids = tuple(pick_demo(lib, task, sub, demo_index + i) for i in range(n_ctx))
        demos.append(ids[0])
        row = ex.context(lib, ids, task, sub, mask=mask)
        state = ex.set_context(state, {w: row for w in range(worlds)})
        obj_id = names.index(sub.obj) + 1
        dest_id = 0 if sub.dest in (INITIAL, "") else names.index(sub.dest) + 1
        rel = jnp.array([obj_id, dest_id] + [0] * (len(names) - 2), jnp.int32)[:max(2, len(names))]
        relevant = rel if mask else all_ids
        oid = jnp.full(worlds, obj_id if mask else -1, jnp.int32)
        did = jnp.full(worlds, dest_id if mask else -1, jnp.int32)
        # The object's start cloud: the destination of a back-to-initial subtask (used where dest_id is 0).
        sel = jax.vmap(lambda p, i, v: jax.lax.top_k((v & (i == obj_id)).astype(jnp.float32), 128)[1])(
            start_cloud.points, start_cloud.object_id, start_cloud.valid)
        anchor_pts = jnp.take_along_axis(start_cloud.points, sel[..., None], 1)
        anchor_ok = jnp.take_along_axis(start_cloud.valid & (start_cloud.object_id == obj_id), sel, 1)

        def obs_of(sd, key):
            cloud = observe(sd, key, relevant)
            if not mask:  # whole scene: every valid point counts as the reference
                cloud = cloud._replace(object_id=jnp.where(cloud.valid, -1, 0))
            return ExecObs(points=cloud.points, object_id=cloud.object_id, valid=cloud.valid,
                           ee=_ee(predicates.readout(info, sd)), grip=grip_cmd, obj_id=oid, dest_id=did,
                           anchor_pts=anchor_pts, anchor_ok=anchor_ok)

        state = begin(ex.params, state, everyone, obs_of(sd, jax.random.fold_in(key, 100 + si)))
        t_end = float(lib.duration_s(ids[0]))
        n_calls = int(np.ceil((t_end + 2.0) / (horizon * scene_lib.CTRL_DT_S))) + 8
        if max_calls is not None:
            n_calls = min(n_calls, max_calls)
        holds = jax.jit(lambda ro, init: predicates.subtask_holds(task, info, sub, ro, init) & predicates.settled(info, ro))
        done = np.zeros(worlds, bool)
        for call in range(n_calls):
            obs = obs_of(sd, jax.random.fold_in(key, 1000 * si + call))
            state, targets, grips, dn = act(ex.params, state, obs, everyone,
                                            jax.random.fold_in(key, 10 ** 6 + 1000 * si + call))
            grip_cmd = grips[:, -1]
            for j in range(horizon):
                q_cmd, ctrl = track(q_cmd, targets[:, j], grips[:, j])
                sim = eng.step(sim, np.asarray(ctrl), scene_lib.N_SUBSTEPS)
                if record:
                    trace.append((si, np.asarray(eng.sensordata(sim)).copy(), np.asarray(targets[:, j]),
                                  np.asarray(grips[:, j])))
            sd = jnp.asarray(eng.sensordata(sim))
            done = np.asarray(dn)
            if done.all():
                break
        # Settle with the last target held, counting the hold window.
        counter = jnp.zeros(worlds, jnp.int32)
        last_t, last_g = targets[:, -1], grips[:, -1]
        for _ in range(SETTLE_STEPS):
            q_cmd, ctrl = track(q_cmd, last_t, last_g)
            sim = eng.step(sim, np.asarray(ctrl), scene_lib.N_SUBSTEPS)
            sd = jnp.asarray(eng.sensordata(sim))
            counter = predicates.hold_update(counter, holds(predicates.readout(info, sd), init_ro))
        ok[:, si] = np.asarray(counter) >= predicates.HOLD_STEPS
    if reverse:
        rev = _plan_ok(task, info, task.reverse, ok[:, n_fwd:], sd, init_ro, eng, sim)
    else:
        fwd, rev = _plan_ok(task, info, task.forward, ok, sd, init_ro, eng, sim), None
    return EvalResult(task=task.id, executor=ex.name, mask=mask, seed=seed,
                      forward=fwd, subtasks=ok[:, :n_fwd], demos=demos, wall_s=time.perf_counter() - t0, trace=trace,
                      reverse=rev, reverse_subtasks=ok[:, n_fwd:] if reverse else None)


def _plan_ok(task: TaskSpec, info, plan: tuple[Subtask, ...], sub_ok: np.ndarray, sd, init_ro, eng, sim) -> np.ndarray:
    """[W] bool: every subtask of `plan` held, its final goals hold now, and the world is finite."""
    final = np.asarray(predicates.plan_holds(task, info, plan, predicates.readout(info, sd), init_ro))
    return sub_ok.all(1) & final & np.asarray(eng.is_finite(sim))
