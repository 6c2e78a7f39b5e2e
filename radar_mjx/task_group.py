"""One task group: all worlds of one task, its scene, engine, executor and the Stepper that ticks it.

One tick is one executor chunk of H = 8 control steps for every world of the group (chunk.py:
observe, executor begin/act, H x (IK, physics, hold/settle), the records into the group's episode
buffer). How it runs depends only on the engine, and is chosen once, here: steppers.FusedStepper
(MJX: the whole tick and the buffer write in one jit on the device) or steppers.HostStepper (MuJoCo
C: the same jitted pieces around host physics, a numpy buffer). Worlds of different tasks have
different models, so each task is a group (`TaskGroup`) with its own engine. The group also spawns
and respawns its worlds and begins their subtasks (`begin_subtasks`, the one way a subtask begins,
in the factory and in evaluation).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import episode_buffer
from radar_mjx.carry import PD, Carry, scatter_fields
from radar_mjx.chunk import H, HOME_LIFT_M, HOME_LIFT_STEPS, HOME_STEPS, ChunkStatic  # noqa: F401 (re-exported)
from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import compose, kinematics, predicates, scene as scene_lib, spawn, tasks as tasks_lib
from radar_mjx.envs.tasks import INITIAL, Subtask
from radar_mjx.policy import protocol
from radar_mjx.steppers import make_stepper

SUBTASK_SLACK_S = 8.0      # a subtask times out this long after its demo's duration
OUT_OF_BOUNDS_M = 1.5      # m from the robot base: an object this far is a physics failure
HOME_TOL_RAD = 0.15        # no homing when every arm joint is this close to home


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
        self.static = ChunkStatic(info=self.info, spec=self.spec, task=task, chain=self.chain,
                                  plan_steps=tuple(self.plan_steps), executor=self.executor,
                                  mask_objects=mask_objects, w=self.w, engine=self.engine)
        self.stepper = make_stepper(engine, self.static, mesh)
        self._readout = jax.jit(lambda sd: predicates.readout(self.info, sd))

    @property
    def physics_s(self) -> float | None:
        """Seconds the ticks spent in host physics alone (None where physics is fused with control)."""
        return self.stepper.physics_s

    def place(self, tree):
        """Shard a pytree's world-axis leaves over the mesh (a no-op on one device, and for leaves
        already placed so). Host routing rebuilds carry leaves from numpy; this puts them back."""
        return self.stepper.place(tree)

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
        sim = self.stepper.place_sim(spawn.reset_settled(self.engine, self.spawn_init(np.arange(self.w))))
        c = self.initial_carry(jnp.asarray(self.engine.sensordata(sim)))
        return sim, self.place(c.replace(finite=jnp.asarray(self.engine.is_finite(sim))))

    def respawn(self, sim, c: Carry, mask: np.ndarray) -> tuple[object, Carry]:
        """Fresh seeded layouts for the worlds in mask [W] (their respawn count goes up by one);
        the arm restarts at home, so its held command and gripper do too (or an idle world drives
        the respawned arm straight back to where it was)."""
        rows = np.nonzero(mask)[0]
        self.resets[rows] += 1
        sim = self.stepper.place_sim(self.engine.reset_where(sim, mask, self.spawn_init(rows)))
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
        """A zeroed episode buffer [W, capacity, ...] for this group's records (episode_buffer.py):
        on the device (and the mesh) where the tick is fused, numpy where physics runs on the host."""
        return self.stepper.new_buffer(c, sim, capacity)

    def tick(self, c: Carry, sim, buf: episode_buffer.Chunks, chunk: int, key):
        """One chunk of H control steps for every world: (carry, sim, buffer), the chunk's records
        written into slot chunk % C of the episode buffer (episode_buffer.Chunks [W, C, ...]). A
        device buffer is donated: do not use the one passed in again."""
        return self.stepper.tick(c, sim, buf, chunk, key, self.executor.params)
