"""One task group's tick: all worlds of one task, its scene, engine and jit-compiled device functions.

One tick is one executor chunk of H = 8 control steps for every world of the group:

    cloud = observe(sim)  (segmented, masked)
    exec  = begin/act(demo, cloud)   -> H EE targets
    for H steps: q* = ik(targets); physics(q*, 4); goal hold counter + settle window; subtask end

Worlds that wait for the VLM hold their pose (masked), the others keep stepping. On the `mjx`
engine the H control steps are one `lax.scan` inside one jit (observation, executor, IK, physics
substeps, subtask-end detection, and the write of the chunk's records into the group's episode
buffer, which stays on the device: episode_buffer.py); on `cpu` the same jitted functions run around
MuJoCo C stepping and the records go into a numpy buffer.
Worlds of different tasks have different models, so each task is a group (`TaskGroup`) with its
own engine. A forward plan that starts away from home first runs a homing motion (lift, then a
joint move home; part of the episode): `control` carries it out, routing decides it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import episode_buffer, sharding
from radar_mjx.carry import PD, Carry, scatter_fields
from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import compose, ik, kinematics, observation, predicates, scene as scene_lib, spawn, tasks as tasks_lib
from radar_mjx.envs.math import make_pose, min_jerk, quat_to_mat
from radar_mjx.envs.tasks import INITIAL, Subtask
from radar_mjx.policy import protocol
from radar_mjx.policy.protocol import ExecObs

H = 8                      # executor chunk: control steps per act() call and per factory tick
NUM_POINTS = 512           # observed cloud size
SETTLE_STEPS = 45          # 0.9 s after the executor is done: the goal must hold for the last HOLD_STEPS
SUBTASK_SLACK_S = 8.0      # a subtask times out this long after its demo's duration
OUT_OF_BOUNDS_M = 1.5      # m from the robot base: an object this far is a physics failure
HOME_LIFT_STEPS = 24       # homing before a forward plan that starts away from home: straight up ...
HOME_LIFT_M = 0.08         # ... by this much (clear of what the hand just released), then
HOME_MOVE_STEPS = 56       # a minimum-jerk joint move to the home posture; 80 steps = 10 chunks, 1.6 s
HOME_STEPS = HOME_LIFT_STEPS + HOME_MOVE_STEPS
HOME_TOL_RAD = 0.15        # no homing when every arm joint is this close to home


def ee_pose(ro) -> jax.Array:
    """TCP poses [..., 4, 4] (world frame, m) of a Readout."""
    return make_pose(quat_to_mat(ro.tcp_quat), ro.tcp_pos)


@dataclasses.dataclass(frozen=True)
class SubtaskStart:
    """One world's next subtask, as the factory's routing (a plan step) or evaluation (a task's plan)
    gives it to `TaskGroup.begin_subtasks`.

    demo_ids: ranked library demos, best first (the retargeting executor follows the first, the
    GNN's context takes its demos from the front). mask: the 1-based object ids the cloud is masked
    to (empty: the subtask's object and destination). max_steps: the subtask's timeout in control
    steps, settling included (None: its first demo's duration + SUBTASK_SLACK_S); extra_steps are
    added to it (a homing motion before the subtask)."""

    subtask: Subtask
    demo_ids: tuple[str, ...]
    mask: tuple[int, ...] = ()
    max_steps: int | None = None
    extra_steps: int = 0


@dataclasses.dataclass(frozen=True)
class SubtaskIds:
    """Where a subtask points in its group: obj_id, dest_id (1-based object ids; dest 0 = back to
    initial), goal (index into the group's plan steps; 0 for a step not among them), mask (the
    1-based ids the cloud is masked to)."""

    obj_id: int
    dest_id: int
    goal: int
    mask: tuple[int, ...]


def subtask_ids(names: Sequence[str], plan_steps: Sequence[Subtask], sub: Subtask, mask: Sequence[int] = (),
                mask_objects: bool = True) -> SubtaskIds:
    """SubtaskIds of `sub` among the objects `names` (in task order) and goals `plan_steps`. mask:
    the plan's relevant ids (empty: the object and destination); mask_objects=False (the masking
    ablation): every object."""
    obj_id = list(names).index(sub.obj) + 1
    dest_id = 0 if sub.dest in (INITIAL, "") else list(names).index(sub.dest) + 1
    goal = list(plan_steps).index(sub) if sub in plan_steps else 0
    ids = tuple(mask) or (obj_id,) + ((dest_id,) if dest_id else ())
    if not mask_objects:
        ids = tuple(range(1, len(names) + 1))
    return SubtaskIds(obj_id=obj_id, dest_id=dest_id, goal=goal, mask=tuple(int(x) for x in ids))


@dataclasses.dataclass(frozen=True)
class Begun:
    """What `TaskGroup.begin_subtasks` set, per started world ([n] int64 numpy): obj_id, dest_id
    (1-based; dest 0 = back to initial), goal (index into plan_steps); masks: the cloud mask's ids
    per world."""

    obj_id: np.ndarray
    dest_id: np.ndarray
    goal: np.ndarray
    masks: list


class TaskGroup:
    """All worlds of one task: its scene, engine and jit-compiled device functions."""

    def __init__(self, task: tasks_lib.TaskSpec, world_ids: np.ndarray, engine: str, seed: int, mesh=None,
                 policy=None, proposals: tuple[tasks_lib.TaskSpec, ...] = (), scene_text: str = "",
                 mask_objects: bool = True):
        """task: the group's task, or (with `proposals`) a scene's base spec (objects and spawn rules):
        then the worlds run the composed tasks the planner proposes, and the hold counter evaluates
        every goal they can have (envs.compose.goal_table). policy: a policy.executor.GNNPolicy (the
        graph-diffusion executor), or None (retargeting). scene_text: the scene file the group comes
        from ('' for a registry task), carried in the episodes' metadata. mask_objects=False is the
        masking ablation of evaluation: the executor sees every object of the scene as its reference
        (no segmentation), demo contexts included."""
        self.mesh = mesh          # jax.sharding.Mesh over the world axis, or None (one device)
        self.task = task
        self.world_ids = np.asarray(world_ids)
        self.w = len(world_ids)
        self.m, self.info, self.xml = scene_lib.build_scene(task.objects)
        self.open_tasks = bool(proposals)
        self.registry = {t.id: t for t in proposals} if proposals else {task.id: task}
        self.scene_text = scene_text
        self.mask_objects = mask_objects
        # Scene-file groups may meet objects of shapes no demo was recorded on: their executor adapts
        # (retarget.Adapt). The registry tasks keep the plain executor graph (their demos match).
        self.adapt = bool(scene_text) and policy is None
        # One Executor protocol (policy/protocol.py) for both executors: begin/act in the tick below,
        # context/set_context in routing.
        self.executor = protocol.make("gnn" if policy is not None else "retarget", horizon=H, policy=policy,
                                      adapt=self.adapt)
        self.engine = engines_lib.make_engine(engine, self.m, self.w)
        self.engine_name = engine
        self.chain = kinematics.ArmChain.from_model(self.m)
        self.spec = scene_lib.cloud_spec(self.m, self.info, samples_per_object=1024, seed=0)
        self.k = len(task.objects)
        # goal index g: forward 0..nf-1, reverse nf.. (open proposal: every goal a composed task can have)
        self.plan_steps = compose.goal_table(task.objects) if proposals else task.forward + task.reverse
        self.nf = len(task.forward)
        self.seed = seed
        self.resets = np.zeros(self.w, np.int64)
        self.renderer = None          # envs.render.WorldRenderer, made when a backend needs images
        self.physics_s = 0.0          # cpu: seconds spent in engine.step by tick (mjx: physics is fused, not timed)
        self._build_functions()

    def place(self, tree):
        """Shard a pytree's world-axis leaves over the mesh (a no-op on one device, and for leaves
        already placed so). Host routing rebuilds carry leaves from numpy; this puts them back."""
        if self.mesh is None:
            return tree
        return sharding.shard_worlds(tree, self.mesh, self.w)

    # spawn / reset
    def spawn_init(self, rows: np.ndarray) -> engines_lib.SimInit:
        """A SimInit for all W worlds where `rows` get fresh seeded layouts (others: copies).

        World w's layout key is fold_in(fold_in(PRNGKey(seed), world id), its respawn count). Layouts
        are drawn on the host's CPU device: the host reads them at once, and on an accelerator that
        read would wait for the tick in its queue (the same layouts on any machine, too)."""
        with jax.default_device(jax.devices("cpu")[0]):
            keys = jax.vmap(lambda w, r: jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(self.seed), w), r))(
                jnp.asarray(self.world_ids, jnp.uint32), jnp.asarray(self.resets, jnp.uint32))
            return spawn.seeded_init(self.task, self.info, keys)

    def start(self) -> tuple[object, Carry]:
        """Spawn every world, let it settle (spawn.reset_settled) at home, and place it:
        (sim, carry). cpu physics stays on the host; mjx physics and the carry go on the mesh."""
        sim = spawn.reset_settled(self.engine, self.spawn_init(np.arange(self.w)))
        sim = self.place(sim) if self.engine_name == "mjx" else sim
        c = self.initial_carry(jnp.asarray(self.engine.sensordata(sim)))
        return sim, self.place(c.replace(finite=jnp.asarray(self.engine.is_finite(sim))))

    def respawn(self, sim, c: Carry, mask: np.ndarray) -> tuple[object, Carry]:
        """Fresh seeded layouts for the worlds in mask [W] (their respawn count goes up by one);
        the arm restarts at home, so its held command and gripper do too (or an idle world drives
        the respawned arm straight back to where it was)."""
        rows = np.nonzero(mask)[0]
        self.resets[rows] += 1
        sim = self.engine.reset_where(sim, mask, self.spawn_init(rows))
        if self.engine_name == "mjx":
            sim = self.place(sim)
        home = jnp.asarray(mask)
        sd = jnp.asarray(self.engine.sensordata(sim))
        c = c.replace(sd=sd, ro=self._readout(sd), finite=jnp.asarray(self.engine.is_finite(sim)),
                      q_cmd=jnp.where(home[:, None], jnp.asarray(scene_lib.Q_HOME, c.q_cmd.dtype), c.q_cmd),
                      grip=jnp.where(home, 1.0, c.grip), homing=jnp.where(home, 0, c.homing))
        return sim, c

    @staticmethod
    def blown_up(c: Carry) -> np.ndarray:
        """[W] bool: non-finite physics, or an object farther than OUT_OF_BOUNDS_M (m, in xy) from the
        base, after the tick that made carry c (read from what the tick returned)."""
        return ~np.asarray(c.finite) | np.any(
            np.linalg.norm(np.asarray(c.ro.obj_pos)[..., :2], axis=-1) > OUT_OF_BOUNDS_M, -1)

    def render(self, sim, rows):
        """Camera images of worlds `rows` now (only for backends that need images): envs.render.Frames."""
        from radar_mjx.envs.render import WorldRenderer

        if self.renderer is None:
            self.renderer = WorldRenderer(self.m, self.info.objects)
        q = np.asarray(self.engine.qpos(sim))[rows]
        mp, mq = (np.asarray(a)[rows] for a in self.engine.mocap(sim))
        return self.renderer.render(q, mp, mq)

    def close(self) -> None:
        """Release the camera renderer (its GL context belongs to the thread that rendered; closing it
        there, not at garbage collection in another thread, keeps EGL from refusing)."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None

    def _build_functions(self):
        info, spec, task, chain, w = self.info, self.spec, self.task, self.chain, self.w
        steps = self.plan_steps

        def observe(sd, key):
            pos, quat = info.body_poses(sd, spec.tracked_bodies)
            return observation.observe_batch(spec, pos, quat, jax.random.split(key, w), num_points=NUM_POINTS)

        def select(cloud, ids):
            """Per world: masked cloud with the world's relevant ids [W, K] (0 = unused)."""
            def one(c, rel, k):
                return observation.mask_objects(c, rel, k, NUM_POINTS)
            return jax.vmap(one)(cloud, ids, jax.random.split(jax.random.PRNGKey(0), w))

        executor = self.executor
        mask_objects = self.mask_objects

        def chunk_begin(c, key, params=None):
            """Observation + executor begin/act at the start of a chunk -> (carry, targets, grips, run, cloud).
            A homing world begins its subtask when homing is over; the worlds not running keep their
            executor state."""
            ro = predicates.readout(info, c.sd)
            full = observe(c.sd, key)
            seen = select(full, c.relevant)
            obj_id, dest_id, seen_ids = c.obj_id, c.dest_id, seen.object_id
            if not mask_objects:   # the ablation: every valid point is the reference, no object is named
                obj_id, dest_id = jnp.full_like(obj_id, -1), jnp.full_like(dest_id, -1)
                seen_ids = jnp.where(seen.valid, -1, 0).astype(seen_ids.dtype)
            obs = ExecObs(points=seen.points, object_id=seen_ids, valid=seen.valid, ee=ee_pose(ro),
                          grip=c.grip, obj_id=obj_id, dest_id=dest_id, anchor_pts=c.anchor_pts,
                          anchor_ok=c.anchor_ok)
            ready = c.homing == 0
            ex = executor.begin(params, c.ex, c.begin & ready, obs)
            run = c.active & ~c.exec_done & ready
            ex, tg, gr, done = executor.act(params, ex, obs, run, jax.random.fold_in(key, 1))
            c = c.replace(ex=ex, begin=c.begin & ~ready, exec_done=c.exec_done | (run & done))
            return c, tg, gr, run, full

        def control(c, tg, gr, run):
            """IK for one control step: ctrl [W, nu] (held pose where the world is not running; the
            homing motion where it is homing: lift by IK, then a joint-space move to Q_HOME)."""
            homing = c.homing
            lifting = homing > HOME_MOVE_STEPS
            moving = (homing > 0) & ~lifting
            target = jnp.where(lifting[:, None, None], c.home_lift, tg)
            q_ik, _, _ = ik.solve_batch(chain, c.q_cmd, target, iters=8)
            u = min_jerk(jnp.clip((HOME_MOVE_STEPS - homing + 1) / HOME_MOVE_STEPS, 0.0, 1.0))[:, None]
            q_home = jnp.asarray(scene_lib.Q_HOME, c.q_cmd.dtype)
            q_move = c.home_from + u * (q_home - c.home_from)
            q = jnp.where(moving[:, None], q_move, jnp.where((run | lifting)[:, None], q_ik, c.q_cmd))
            g = jnp.where(homing > 0, 1.0, jnp.where(run, gr, c.grip))
            ctrl = jnp.concatenate([q, (g * scene_lib.GRIPPER_OPEN)[:, None]], -1)
            return c.replace(q_cmd=q, grip=g, homing=jnp.maximum(homing - 1, 0),
                        home_from=jnp.where(lifting[:, None], q, c.home_from)), ctrl

        def post(c, sd):
            """Goal hold counter and settle window after one control step."""
            ro = predicates.readout(info, sd)
            holds = jnp.stack([predicates.subtask_holds(task, info, s, ro, c.init_ro) for s in steps], -1)
            mine = jnp.take_along_axis(holds, c.goal[:, None], 1)[:, 0] & predicates.settled(info, ro)
            working = c.active
            hold = jnp.where(working, predicates.hold_update(c.hold, mine), c.hold)
            settle = jnp.where(working & c.exec_done, c.settle + 1, c.settle)
            nsub = jnp.where(working, c.nsub + 1, c.nsub)
            ended = working & ((settle >= SETTLE_STEPS) | (nsub >= c.max_steps))
            return c.replace(sd=sd, ro=ro, hold=hold, settle=settle, nsub=nsub, ended=c.ended | ended,
                        active=working & ~ended)

        self._chunk_begin = jax.jit(chunk_begin)
        self._control = jax.jit(control)
        self._post = jax.jit(post)
        self._observe = jax.jit(observe)
        self._readout = jax.jit(lambda sd: predicates.readout(info, sd))

        if self.engine_name == "mjx":
            engine = self.engine              # MjxEngine.step is traceable: its substep loop, inlined here

            def physics(d, ctrl):
                return engine.step(d, ctrl, scene_lib.N_SUBSTEPS)

            def fused(c, sim, buf, slot, key, params=None):
                c, tg, gr, run, full = chunk_begin(c, key, params)

                def body(carry, j):
                    c, sim = carry
                    c, ctrl = control(c, tg[:, j], gr[:, j], run)
                    sim = physics(sim, ctrl)
                    c = post(c, sim.sensordata)
                    return (c, sim), (sim.sensordata, ctrl)

                (c, sim), (sds, ctrls) = jax.lax.scan(body, (c, sim), jnp.arange(H))
                c = c.replace(finite=engine.is_finite(sim))
                state = jnp.concatenate([sim.time[:, None], sim.qpos, sim.qvel, sim.act], axis=1)
                rec = episode_buffer.Chunks(sd=jnp.moveaxis(sds, 0, 1), ctrl=jnp.moveaxis(ctrls, 0, 1), target=tg,
                                            grip=gr, points=full.points.astype(jnp.float16),
                                            ids=full.object_id.astype(jnp.int16), state=state)
                return c, sim, episode_buffer.write(buf, slot, rec)

            # The buffer is donated: XLA writes the tick's slot in place instead of copying [W, C, ...].
            self._fused = jax.jit(fused, donate_argnums=(2,))

    def begin_subtasks(self, c: Carry, rows: np.ndarray, starts: Sequence[SubtaskStart], library) -> tuple[Carry, Begun]:
        """Carry c with worlds rows [n] set to begin starts[j] at the next tick: their executor
        context (the demos, from `library`), cloud mask, goal and timeout, scattered on the device
        (carry.scatter_fields); their hold, settle and step counters restart. The one way a subtask
        begins, in the factory (routing) and in evaluation (evaluate.run_executor)."""
        n = len(rows)
        names = [o.name for o in self.task.objects]
        rel = np.zeros((n, self.k), np.int32)
        obj_id, dest_id, goal, max_steps = (np.zeros(n, np.int64) for _ in range(4))
        ex_rows, masks = {}, []
        for j, (wi, st) in enumerate(zip(rows, starts)):
            sub = st.subtask
            ids = subtask_ids(names, self.plan_steps, sub, st.mask, self.mask_objects)
            obj_id[j], dest_id[j], goal[j] = ids.obj_id, ids.dest_id, ids.goal
            ex_rows[int(wi)] = self.executor.context(library, tuple(st.demo_ids), self.task, sub,
                                                     mask=self.mask_objects)
            rel[j, :len(ids.mask)] = ids.mask
            masks.append(list(ids.mask))
            steps = st.max_steps if st.max_steps is not None else int(
                (library.duration_s(st.demo_ids[0]) + SUBTASK_SLACK_S) / scene_lib.CTRL_DT_S)
            max_steps[j] = steps + st.extra_steps
        zeros, ones = np.zeros(n, np.int64), np.ones(n, bool)
        c = scatter_fields(c, np.asarray(rows), relevant=rel, obj_id=obj_id, dest_id=dest_id, goal=goal, active=ones,
                           begin=ones, exec_done=~ones, settle=zeros, hold=zeros, nsub=zeros, max_steps=max_steps)
        c = c.replace(ex=self.executor.set_context(c.ex, ex_rows))
        return c, Begun(obj_id=obj_id, dest_id=dest_id, goal=goal, masks=masks)

    def initial_carry(self, sd) -> Carry:
        """The carry of worlds at rest after spawning (sd [W, ns]): nothing active, home commands."""
        w = self.w
        ro = self._readout(sd)
        z = jnp.zeros(w, jnp.int32)
        f = jnp.zeros(w, bool)
        return Carry(sd=jnp.asarray(sd), ex=self.executor.init(w), q_cmd=jnp.tile(jnp.asarray(scene_lib.Q_HOME), (w, 1)),
                     grip=jnp.ones(w), active=f, begin=f, exec_done=f, ended=f, settle=z, hold=z,
                     nsub=z, max_steps=jnp.full(w, 10**6, jnp.int32), goal=z,
                     homing=z, home_from=jnp.tile(jnp.asarray(scene_lib.Q_HOME), (w, 1)),
                     home_lift=jnp.tile(jnp.eye(4), (w, 1, 1)),
                     obj_id=z, dest_id=z, relevant=jnp.zeros((w, self.k), jnp.int32),
                     anchor_pts=jnp.zeros((w, PD, 3)), anchor_ok=jnp.zeros((w, PD), bool), init_ro=ro, ro=ro,
                     finite=jnp.ones(w, bool))

    def new_buffer(self, c: Carry, sim, capacity: int) -> episode_buffer.Chunks:
        """A zeroed episode buffer [W, capacity, ...] for this group's records (episode_buffer.py): on
        the device (and the mesh) for `mjx`, numpy for `cpu`."""
        fdt = jnp.zeros(()).dtype                  # what the jitted executor emits (float32 unless x64)
        if self.engine_name == "mjx":
            sd_dt = st_dt = np.dtype(self.engine.sensordata(sim).dtype)
            nstate = 1 + self.m.nq + self.m.nv + self.m.na
        else:
            sd_dt = st_dt = np.dtype(np.float64)
            nstate = self.engine.full_state(sim).shape[1]
        one = episode_buffer.spec(self.w, H, self.m.nsensordata, self.m.nu, NUM_POINTS, nstate, sd_dt, fdt, st_dt)
        if self.engine_name == "mjx":
            return self.place(episode_buffer.allocate(one, capacity, on_device=True))
        return episode_buffer.allocate(one, capacity, on_device=False)

    def tick(self, c: Carry, sim, buf: episode_buffer.Chunks, chunk: int, key):
        """One chunk of H control steps for every world: (carry, sim, buffer), the chunk's records
        written into slot chunk % C of the episode buffer (episode_buffer.Chunks [W, C, ...]). On `mjx`
        all of it stays on the device (the buffer is donated: do not use the one passed in again)."""
        params = self.executor.params
        slot = chunk % buf.sd.shape[1]
        if self.engine_name == "mjx":
            return self._fused(c, sim, buf, jnp.int32(slot), key, params)
        c, tg, gr, run, full = self._chunk_begin(c, key, params)
        tg, gr = np.asarray(tg), np.asarray(gr)    # sliced per step on the host: a device slice is a dispatch
        sds, ctrls = [], []
        for j in range(H):
            c, ctrl = self._control(c, tg[:, j], gr[:, j], run)
            ctrl_np = np.asarray(ctrl, np.float64)
            t0 = time.perf_counter()
            sim = self.engine.step(sim, ctrl_np, scene_lib.N_SUBSTEPS)
            self.physics_s += time.perf_counter() - t0
            sd = np.asarray(self.engine.sensordata(sim))
            c = self._post(c, jnp.asarray(sd))
            sds.append(sd.copy())   # the engine may reuse its sensordata array
            ctrls.append(ctrl_np)
        c = c.replace(finite=self.place(jnp.asarray(self.engine.is_finite(sim))))   # sharded like the carry
        rec = episode_buffer.Chunks(sd=np.stack(sds, 1), ctrl=np.stack(ctrls, 1), target=tg, grip=gr,
                                    points=np.asarray(full.points, np.float16),
                                    ids=np.asarray(full.object_id, np.int16), state=self.engine.full_state(sim))
        return c, sim, episode_buffer.write_host(buf, slot, rec)
