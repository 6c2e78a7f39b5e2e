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

from radar_mjx.datasets.library import Library, demo_waypoints
from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import experts, ik, kinematics, observation, predicates, scene as scene_lib, spawn
from radar_mjx.envs.math import quat_to_mat
from radar_mjx.envs.tasks import INITIAL, Subtask, TaskSpec
from radar_mjx.policy import context as gnn_context
from radar_mjx.policy.executor import GNNExecutor, Observation
from radar_mjx.policy.retarget import DemoContext, RetargetExecutor, demo_refs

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


def demo_context(lib: Library, demo_id: str, worlds: int, L: int = 16, mask: bool = True) -> DemoContext:
    """A library demo as a DemoContext tiled over `worlds` (mask=False: whole-scene clouds)."""
    ep = lib.episode(demo_id)
    wp = demo_waypoints(ep, L=L, points_per_object=128)
    if not mask:  # whole scene as the reference cloud, for both object and destination
        near = np.abs(ep.points_step[None, :] - wp["step"][:, None]).argmin(1)
        pts = ep.points[near].astype(np.float32)
        ok = ep.point_ids[near] > 0
        sel = np.linspace(0, pts.shape[1] - 1, 128).astype(int)
        wp["obj_pts"], wp["obj_ok"] = pts[:, sel], ok[:, sel]
        wp["dest_pts"], wp["dest_ok"] = pts[:, sel], ok[:, sel]
    ref, reest = demo_refs(ep.meta["subtask"]["skill"], wp["grip"], wp["T"][:, :3, 3])
    tile = lambda a: jnp.asarray(np.broadcast_to(a, (worlds,) + a.shape))  # noqa: E731
    return DemoContext(T=tile(wp["T"].astype(np.float32)), grip=tile(wp["grip"].astype(np.float32)),
                       t=tile(wp["t"].astype(np.float32)), ref=tile(ref), reest=tile(reest),
                       obj_pts=tile(wp["obj_pts"]), obj_ok=tile(wp["obj_ok"]),
                       dest_pts=tile(wp["dest_pts"]), dest_ok=tile(wp["dest_ok"]))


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
                 record: bool = False, gnn: GNNExecutor | None = None,
                 max_calls: int | None = None) -> EvalResult:
    """Run an executor on `worlds` seeded worlds of `task`: the forward plan, then (reverse=True)
    its LIFO reverse from wherever the forward left each world, back to the plan-start poses. The
    executor is the retargeting one, or the graph-diffusion policy when `gnn` is given (its context:
    cfg.n_demos library demos of the subtask's skill; its horizon replaces `horizon`). max_calls
    caps the executor calls per subtask (default: the demo's duration plus slack)."""
    lib = library or Library.load()
    m, info, _ = scene_lib.build_scene(task.objects)
    eng = engines_lib.make_engine(engine, m, worlds)
    chain = kinematics.ArmChain.from_model(m)
    spec = observation.CloudSpec.from_model(m, info.object_bodies(), samples_per_object=1024, seed=0)
    all_ids = jnp.arange(1, len(task.objects) + 1, dtype=jnp.int32)
    names = [o.name for o in task.objects]
    ex = RetargetExecutor(horizon=horizon)
    if gnn is not None:
        horizon = gnn.cfg.horizon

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
    steps_plan = task.forward + (task.reverse if reverse else ())
    n_fwd = len(task.forward)
    ok = np.zeros((worlds, len(steps_plan)), bool)
    demos = []
    trace = []
    fwd = None
    for si, sub in enumerate(steps_plan):
        if si == n_fwd:   # the forward is over: judge it before the reverse moves anything
            fwd = _plan_ok(task, info, task.forward, ok[:, :n_fwd], sd, init_ro, eng, sim)
        demo_id = pick_demo(lib, task, sub, demo_index)
        demos.append(demo_id)
        ctx = demo_context(lib, demo_id, worlds, mask=mask)
        if gnn is not None:   # N demos of the skill, clouds masked like the observation
            ids = [pick_demo(lib, task, sub, demo_index + i) for i in range(gnn.cfg.n_demos)]
            eps = [lib.episode(i) for i in dict.fromkeys(ids)]
            gctx = gnn_context.demo_context(eps, gnn.cfg, ids=None if mask else tuple(range(1, len(names) + 1)))
            gnn.begin(gctx, worlds)
            grip_now = jnp.ones(worlds)
        obj_id = names.index(sub.obj) + 1
        dest_id = 0 if sub.dest in (INITIAL, "") else names.index(sub.dest) + 1
        rel = jnp.array([obj_id, dest_id] + [0] * (len(names) - 2), jnp.int32)[:max(2, len(names))]
        relevant = rel if mask else all_ids
        oid = jnp.full(worlds, obj_id if mask else -1, jnp.int32)
        did = jnp.full(worlds, dest_id if mask else -1, jnp.int32)
        anchor = None
        if dest_id == 0:
            sel = jax.vmap(lambda p, i, v: jax.lax.top_k((v & (i == obj_id)).astype(jnp.float32), 128)[1])(
                start_cloud.points, start_cloud.object_id, start_cloud.valid)
            ap = jnp.take_along_axis(start_cloud.points, sel[..., None], 1)
            aok = jnp.take_along_axis(start_cloud.valid & (start_cloud.object_id == obj_id), sel, 1)
            anchor = (ap, aok)
        cloud = observe(sd, jax.random.fold_in(key, 100 + si), relevant)
        if not mask:  # whole scene: every valid point counts as the reference
            cloud = cloud._replace(object_id=jnp.where(cloud.valid, -1, 0))
        ro = predicates.readout(info, sd)
        if gnn is None:
            state = ex.begin(ctx, _ee(ro), (cloud.points, cloud.object_id, cloud.valid), oid, did, anchor)
        t_end = float(np.max(np.asarray(ctx.t[:, -1])))
        n_calls = int(np.ceil((t_end + 2.0) / (horizon * scene_lib.CTRL_DT_S))) + 8
        if max_calls is not None:
            n_calls = min(n_calls, max_calls)
        holds = jax.jit(lambda ro, init: predicates.subtask_holds(task, info, sub, ro, init) & predicates.settled(info, ro))
        done = np.zeros(worlds, bool)
        for call in range(n_calls):
            cloud = observe(sd, jax.random.fold_in(key, 1000 * si + call), relevant)
            if not mask:
                cloud = cloud._replace(object_id=jnp.where(cloud.valid, -1, 0))
            ro = predicates.readout(info, sd)
            if gnn is not None:
                pts, ok_pts = gnn_context.fit_points(cloud.points, cloud.valid & (cloud.object_id != 0), gnn.cfg.n_points)
                if anchor is not None:   # back to the initial place: the goal is the object's start cloud
                    pts, ok_pts = gnn_context.add_anchor(pts, ok_pts, anchor[0], anchor[1], jnp.ones(worlds, bool))
                targets, g_pm, dn = gnn.act(Observation(pts, ok_pts, _ee(ro), grip_now),
                                            jax.random.fold_in(key, 10 ** 6 + 1000 * si + call))
                grip_now = g_pm[:, -1]
                grips = jnp.asarray(gnn_context.grip_cmd(g_pm))
            else:
                state, targets, grips, dn = ex.act(state, _ee(ro), (cloud.points, cloud.object_id, cloud.valid),
                                                   oid, did, anchor)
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
    return EvalResult(task=task.id, executor="gnn" if gnn is not None else "retarget", mask=mask, seed=seed,
                      forward=fwd, subtasks=ok[:, :n_fwd], demos=demos, wall_s=time.perf_counter() - t0, trace=trace,
                      reverse=rev, reverse_subtasks=ok[:, n_fwd:] if reverse else None)


def _plan_ok(task: TaskSpec, info, plan: tuple[Subtask, ...], sub_ok: np.ndarray, sd, init_ro, eng, sim) -> np.ndarray:
    """[W] bool: every subtask of `plan` held, its final goals hold now, and the world is finite."""
    final = np.asarray(predicates.plan_holds(task, info, plan, predicates.readout(info, sd), init_ro))
    return sub_ok.all(1) & final & np.asarray(eng.is_finite(sim))
