"""The closed-loop data factory: per-world FSM, lockstep loop, data routing, MCAP episodes.

One *tick* of the factory is one executor chunk of H = 8 control steps for every world:

    device (jit, all worlds of a scene group)          host
    ---------------------------------------           ----
    cloud = observe(sim)  (segmented, masked)
    exec  = begin/act(demo, cloud)   -> H EE targets
    for H steps: q* = ik(targets); physics(q*, 4);     chunk records -> ring buffer
                 hold counter of the subtask goal       worlds done -> ONE VQA round (all groups)
                 + settle window; subtask end flags     worlds in A -> ONE plan round (all groups)
                                                        fsm.transition(verdicts, plans) -> D/E events
                                                        storage -> background MCAP writer

Worlds that wait for the VLM hold their pose (masked), the others keep stepping. On the
`mjx` engine the H control steps are one `lax.scan` inside one jit (observation, executor,
IK, physics substeps, subtask-end detection); on `cpu` the same functions run around MuJoCo
C stepping. Worlds of different tasks have different models, so each task is a *group* with
its own engine; all groups share the planner rounds, the FSM logic and the writer.

Two host rules keep worlds productive over many loops: a forward plan that starts with the arm
away from home first runs a homing motion (lift, then a joint move home; part of the episode),
and a world whose forward failed MAX_FORWARD_FAILURES times in a row is respawned (counted in
the summary's `respawn_causes` with physics blow-ups and exhausted re-plans).

Run folder:
    <out>/config.json         the resolved config
    <out>/ledger.jsonl        append-only: a commit row per episode, fsynced BEFORE its rename (ledger.py)
    <out>/manifest.jsonl      one row per stored episode (written after the file is in place)
    <out>/episodes/*.mcap     one file per stored trajectory (atomic: temp name, then rename)
    <out>/planner_stats.json  per-task / per-skill success statistics (steer task proposal)
    <out>/summary.json        counts, yield, throughput, time by phase
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import time
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from radar_mjx import __version__, fsm as fsm_lib
from radar_mjx import sharding
from radar_mjx.datasets import ledger as ledger_lib
from radar_mjx.datasets.episode import Episode, Replay
from radar_mjx.datasets.files import write_json_atomic
from radar_mjx.datasets.run_folder import RunWriter
from radar_mjx.datasets.library import Library, demo_waypoints
from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import ik, kinematics, observation, predicates, scene as scene_lib, spawn, tasks as tasks_lib
from radar_mjx.envs.math import min_jerk, quat_to_mat
from radar_mjx.envs.tasks import INITIAL
from radar_mjx.errors import UsageError
from radar_mjx.planner.rounds import Planner, PlannerConfig
from radar_mjx.planner.stats import SuccessStats
from radar_mjx.planner.worlds import vqa_checks, world_states
from radar_mjx.policy import context as gnn_context, executor as gnn_exec
from radar_mjx.policy.retarget import (DemoContext, RetargetExecutor, _world_begin, batched_act, batched_begin,
                                      demo_refs)

H = 8                      # executor chunk: control steps per act() call and per factory tick
L = 16                     # demo waypoints
PD = 128                   # demo/anchor points per object
NUM_POINTS = 512           # observed cloud size
SETTLE_STEPS = 45          # 0.9 s after the executor is done: the goal must hold for the last HOLD_STEPS
SUBTASK_SLACK_S = 8.0      # a subtask times out this long after its demo's duration
OUT_OF_BOUNDS = 1.5        # m from the robot base: an object this far is a physics failure
MAX_FORWARD_FAILURES = 2   # consecutive failed forward plans of a world before its scene is respawned
HOME_LIFT_STEPS = 24       # homing before a forward plan that starts away from home: straight up ...
HOME_LIFT_M = 0.08         # ... by this much (clear of what the hand just released), then
HOME_MOVE_STEPS = 56       # a minimum-jerk joint move to the home posture; 80 steps = 10 chunks, 1.6 s
HOME_STEPS = HOME_LIFT_STEPS + HOME_MOVE_STEPS
HOME_TOL_RAD = 0.15        # no homing when every arm joint is this close to home


@dataclasses.dataclass(frozen=True)
class FactoryConfig:
    """`radar-mjx generate` options (flags are generated from these fields)."""

    worlds: int = 64
    """Worlds stepped in lockstep (split evenly over the tasks)."""
    task: str = "all"
    """Task id, a comma-separated list, or `all` (a scene group per task)."""
    episodes: int = 64
    """Stop after this many stored episodes (0: no limit)."""
    duration: float = 420.0
    """Stop after this many seconds of wall time, compile included (0: no limit)."""
    engine: Literal["auto", "cpu", "mjx"] = "auto"
    """Physics engine: `auto` = mjx on a GPU/TPU, else cpu."""
    vlm: Literal["scene-oracle", "openai"] = "scene-oracle"
    """VLM backend: the embedded scene-oracle, or an OpenAI-compatible server."""
    vlm_url: str = ""
    """Base URL of the OpenAI-compatible server (or RADAR_VLM_URL)."""
    vlm_model: str = ""
    """Model name on that server (or RADAR_VLM_MODEL)."""
    vlm_timeout_s: float = 30.0
    """openai only: seconds per HTTP attempt (the client retries twice, then the world re-plans or idles)."""
    vqa_false_positive: float = 0.0
    """scene-oracle only: rate of wrong 'success' verdicts (label-noise studies)."""
    vqa_false_negative: float = 0.0
    """scene-oracle only: rate of wrong 'failure' verdicts."""
    gate: Literal["none", "ground-truth"] = "none"
    """`ground-truth`: refuse to store an episode whose held predicate contradicts the verdict."""
    executor: Literal["auto", "retarget", "gnn"] = "auto"
    """Cerebellum: `retarget` (demo retargeting) or `gnn` (graph-diffusion policy); auto = retarget, the
    measured best, until trained GNN weights beat it in benchmarks/policy_eval.py."""
    gnn_weights: str = ""
    """Weights npz for --executor gnn (default: the shipped policy/assets/ip_s.npz)."""
    devices: str = "1"
    """`all` or N: shard the world axis over that many local accelerators (jax.sharding, one mesh
    axis "worlds"); each task's worlds must split evenly over them. The same code runs on one device."""
    seed: int = 0
    out: str = ""
    """Run folder (default: runs/<date>-<time>)."""
    resume: str = ""
    """Continue the run folder RESUME (killed or finished): recover it from its ledger, re-run it from its
    seed and config.json (committed episodes are re-derived and checked by sha256, not rewritten), go on
    to the bound. Give only bounds (--episodes, --duration) or display flags with it."""
    overwrite: bool = False
    """Delete an existing run folder first."""
    progress: bool = True
    """Show a progress bar on stderr."""
    rerun: str = ""
    """Also write a rerun recording (.rrd) of the stored episodes of `rerun_worlds`."""
    rerun_worlds: str = "0,1"
    """Comma-separated world indices for --rerun."""
    writer_processes: int = -1
    """Processes that encode MCAP episodes (-1: auto = min(8, max(1, CPUs - 2)), 0 on a one-CPU
    machine; 0 = encode in the writer thread). Files are identical either way."""

    def validate(self) -> None:
        if self.worlds <= 0:
            raise UsageError(f"--worlds must be a positive integer, got {self.worlds}")
        if self.episodes < 0 or self.duration < 0:
            raise UsageError("--episodes and --duration must be >= 0")
        if self.episodes == 0 and self.duration == 0:
            raise UsageError("give a bound: --episodes N or --duration SECONDS (both 0 would run forever)")
        for t in self.task_ids():
            if t not in tasks_lib.TASKS:
                raise UsageError(f"--task: unknown task {t!r}; known tasks: {', '.join(tasks_lib.TASK_IDS)}, all")
        if len(self.task_ids()) > self.worlds:
            raise UsageError(f"--worlds {self.worlds} is fewer than the {len(self.task_ids())} tasks requested")
        try:
            n_dev = self.device_count()
        except ValueError as e:
            raise UsageError(str(e)) from None
        if self.worlds % n_dev or self.worlds // n_dev < len(self.task_ids()):
            raise UsageError(f"--worlds {self.worlds} with --devices {self.devices} ({n_dev} devices): the worlds "
                             f"must be a multiple of {n_dev} with at least {n_dev} per task "
                             f"({len(self.task_ids())} tasks), e.g. --worlds {n_dev * len(self.task_ids())}")
        if self.rerun and not self.rerun.endswith(".rrd"):
            raise UsageError(f"--rerun must name an .rrd file, got {self.rerun!r}")
        if self.resume and self.overwrite:
            raise UsageError("--resume and --overwrite exclude each other")
        if self.vlm_timeout_s <= 0:
            raise UsageError(f"--vlm-timeout-s must be > 0, got {self.vlm_timeout_s}")
        for name in ("vqa_false_positive", "vqa_false_negative"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise UsageError(f"--{name.replace('_', '-')} must be in [0, 1], got {v}")
        if self.vlm != "scene-oracle" and (self.vqa_false_positive or self.vqa_false_negative):
            raise UsageError("--vqa-false-positive/--vqa-false-negative only apply to --vlm scene-oracle")
        if self.executor == "gnn" and not os.path.exists(self.gnn_weights_path()):
            raise UsageError(f"--executor gnn: no policy weights at {self.gnn_weights_path()} (none ship in this "
                             "build yet); train them with `radar-mjx train-policy --ship`, pass --gnn-weights FILE, "
                             "or use --executor retarget")
        if self.gnn_weights and self.executor != "gnn":
            raise UsageError("--gnn-weights only applies to --executor gnn")
        if self.writer_processes < -1:
            raise UsageError(f"--writer-processes must be -1 (auto), 0 or a positive count, got {self.writer_processes}")

    @property
    def writer_process_count(self) -> int:
        if self.writer_processes >= 0:
            return self.writer_processes
        # Measured on the 2-core VM (container_block, 64 worlds, side by side, both orders): one
        # encoder process gave 5.43 -> 6.21 and 5.27 -> 5.65 validated episodes/s over encoding in
        # the writer thread, whose pure-Python JSON encoding holds the loop's GIL.
        cpus = os.cpu_count() or 1
        return min(8, max(1, cpus - 2)) if cpus >= 2 else 0

    def executor_name(self) -> str:
        return "retarget" if self.executor == "auto" else self.executor

    def gnn_weights_path(self) -> str:
        from radar_mjx.policy.executor import DEFAULT_WEIGHTS

        return self.gnn_weights or str(DEFAULT_WEIGHTS)

    def device_count(self) -> int:
        """Devices the world axis is sharded over (ValueError for a bad --devices)."""
        n = sharding.parse_devices(self.devices)
        if n is None:
            return len(jax.local_devices())
        if n > len(jax.local_devices()):
            raise ValueError(f"--devices {n}: only {len(jax.local_devices())} local device(s) here")
        return n

    def world_split(self) -> list[np.ndarray]:
        """Global world ids of each task's group: contiguous, as even as possible, each a multiple
        of the device count (so every group shards evenly)."""
        n = self.device_count()
        units = np.array_split(np.arange(self.worlds // n), len(self.task_ids()))
        out, start = [], 0
        for u in units:
            out.append(np.arange(start, start + len(u) * n))
            start += len(u) * n
        return out

    def task_ids(self) -> tuple[str, ...]:
        return tasks_lib.TASK_IDS if self.task == "all" else tuple(t.strip() for t in self.task.split(",") if t.strip())


# --- device side --------------------------------------------------------------------------

def _ee(ro) -> jax.Array:
    R = quat_to_mat(ro.tcp_quat)
    top = jnp.concatenate([R, ro.tcp_pos[..., None]], -1)
    return jnp.concatenate([top, jnp.broadcast_to(jnp.array([0, 0, 0, 1.0], top.dtype), top.shape[:-2] + (1, 4))], -2)


class Group:
    """All worlds of one task: its scene, engine and jit-compiled device functions."""

    def __init__(self, task: tasks_lib.TaskSpec, world_ids: np.ndarray, engine: str, seed: int, mesh=None,
                 gnn=None):
        self.mesh = mesh          # jax.sharding.Mesh over the world axis, or None (one device)
        self.gnn = gnn            # policy.executor.GNNExecutor (its params and config), or None: retargeting
        if gnn is not None and gnn.cfg.horizon != H:
            raise ValueError(f"the GNN policy's horizon is {gnn.cfg.horizon}; the factory's chunk is H = {H}")
        self.task = task
        self.world_ids = np.asarray(world_ids)
        self.w = len(world_ids)
        self.m, self.info, self.xml = scene_lib.build_scene(task.objects)
        self.engine = engines_lib.make_engine(engine, self.m, self.w)
        self.engine_name = engine
        self.chain = kinematics.ArmChain.from_model(self.m)
        self.spec = observation.CloudSpec.from_model(self.m, self.info.object_bodies(), samples_per_object=1024,
                                                     seed=0)
        self.k = len(task.objects)
        self.plan_steps = task.forward + task.reverse     # goal index g: forward 0..nf-1, reverse nf..
        self.nf = len(task.forward)
        self.seed = seed
        self.resets = np.zeros(self.w, np.int64)
        self.executor = RetargetExecutor(horizon=H)
        self.renderer = None          # envs.render.WorldRenderer, made when a backend needs images
        self._build_functions()

    def place(self, tree):
        """Shard a pytree's world-axis leaves over the mesh (a no-op on one device, and for leaves
        already placed so). Host routing rebuilds carry leaves from numpy; this puts them back."""
        if self.mesh is None:
            return tree
        return sharding.shard_worlds(tree, self.mesh, self.w)

    # spawn / reset
    def spawn_init(self, rows: np.ndarray) -> engines_lib.SimInit:
        """A SimInit for all W worlds where `rows` get fresh seeded layouts (others: copies)."""
        keys = jax.vmap(lambda w, r: jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(self.seed), w), r))(
            jnp.asarray(self.world_ids, jnp.uint32), jnp.asarray(self.resets, jnp.uint32))
        lay = spawn.sample_layouts(self.task, keys)
        qpos, mpos, mquat = spawn.initial_state(self.task, self.info, lay)
        ctrl = np.zeros((self.w, self.m.nu))
        ctrl[:, :7], ctrl[:, 7] = scene_lib.Q_HOME, scene_lib.GRIPPER_OPEN
        return engines_lib.SimInit(qpos=qpos, mocap_pos=mpos, mocap_quat=mquat, ctrl=ctrl)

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

        gnn = self.gnn

        def gnn_chunk_begin(c, params, full, seen, ee, key):
            """The graph-diffusion policy: demo encodings re-cached where a subtask begins (one batched
            encode, skipped when none does), then one denoised H-step action chunk per world."""
            gcfg = gnn.cfg

            def recache(_):
                new = jax.vmap(lambda ctx: gnn_exec.context_cache(params, ctx, gcfg))(c["gctx"])
                return jax.tree.map(lambda a, b: jnp.where(c["begin"].reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                                    new, c["gcache"])

            cache = jax.lax.cond(jnp.any(c["begin"]), recache, lambda _: c["gcache"], None)
            pts, ok = gnn_context.fit_points(seen.points, seen.valid & (seen.object_id != 0), gcfg.n_points)
            obs = {"points": pts, "valid": ok, "ee_pose": ee, "grip": c["ggrip"]}
            tg, g, done = jax.vmap(lambda ca, o, k: gnn_exec.act_world(params, ca, o, k, gcfg, num_steps=gnn.num_steps))(
                cache, obs, jax.random.split(jax.random.fold_in(key, 1), w))
            ready = c["homing"] == 0
            run = c["active"] & ~c["exec_done"] & ready
            c = dict(c, gcache=cache, ggrip=jnp.where(run, g[:, -1], c["ggrip"]), begin=c["begin"] & ~ready,
                     exec_done=c["exec_done"] | (run & done))
            return c, tg, (g > 0).astype(jnp.float32), run, full

        def chunk_begin(c, key, params=None):
            """Observation + executor begin/act at the start of a chunk -> (carry, targets, grips, cloud)."""
            ro = predicates.readout(info, c["sd"])
            full = observe(c["sd"], key)
            seen = select(full, c["relevant"])
            ee = _ee(ro)
            if gnn is not None:
                return gnn_chunk_begin(c, params, full, seen, ee, key)
            pts, oid, ok = seen.points, seen.object_id, seen.valid
            co, co_ok, cd, cd_ok = self.executor._clouds((pts, oid, ok), c["obj_id"], c["dest_id"],
                                                         (c["anchor_pts"], c["anchor_ok"]))
            ready = c["homing"] == 0       # a homing world begins its subtask when homing is over
            ex = batched_begin(c["begin"] & ready, c["ex"], c["demo"], ee, co, co_ok, cd, cd_ok)
            ex2, tg, gr, done = batched_act(ex, ee, co, co_ok, cd, cd_ok, horizon=H, dt=scene_lib.CTRL_DT_S)
            run = c["active"] & ~c["exec_done"] & ready
            ex = jax.tree.map(lambda a, b: jnp.where(run.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), ex2, ex)
            c = dict(c, ex=ex, begin=c["begin"] & ~ready,
                     exec_done=c["exec_done"] | (run & done))
            return c, tg, gr, run, full

        def control(c, tg, gr, run):
            """IK for one control step: ctrl [W, nu] (held pose where the world is not running; the
            homing motion where it is homing: lift by IK, then a joint-space move to Q_HOME)."""
            homing = c["homing"]
            lifting = homing > HOME_MOVE_STEPS
            moving = (homing > 0) & ~lifting
            target = jnp.where(lifting[:, None, None], c["home_lift"], tg)
            q_ik, _, _ = ik.solve_batch(chain, c["q_cmd"], target, iters=8)
            u = min_jerk(jnp.clip((HOME_MOVE_STEPS - homing + 1) / HOME_MOVE_STEPS, 0.0, 1.0))[:, None]
            q_home = jnp.asarray(scene_lib.Q_HOME, c["q_cmd"].dtype)
            q_move = c["home_from"] + u * (q_home - c["home_from"])
            q = jnp.where(moving[:, None], q_move, jnp.where((run | lifting)[:, None], q_ik, c["q_cmd"]))
            g = jnp.where(homing > 0, 1.0, jnp.where(run, gr, c["grip"]))
            ctrl = jnp.concatenate([q, (g * scene_lib.GRIPPER_OPEN)[:, None]], -1)
            return dict(c, q_cmd=q, grip=g, homing=jnp.maximum(homing - 1, 0),
                        home_from=jnp.where(lifting[:, None], q, c["home_from"])), ctrl

        def post(c, sd):
            """Goal hold counter and settle window after one control step."""
            ro = predicates.readout(info, sd)
            holds = jnp.stack([predicates.subtask_holds(task, info, s, ro, c["init_ro"]) for s in steps], -1)
            mine = jnp.take_along_axis(holds, c["goal"][:, None], 1)[:, 0] & predicates.settled(info, ro)
            working = c["active"]
            hold = jnp.where(working, predicates.hold_update(c["hold"], mine), c["hold"])
            settle = jnp.where(working & c["exec_done"], c["settle"] + 1, c["settle"])
            nsub = jnp.where(working, c["nsub"] + 1, c["nsub"])
            ended = working & ((settle >= SETTLE_STEPS) | (nsub >= c["max_steps"]))
            return dict(c, sd=sd, hold=hold, settle=settle, nsub=nsub, ended=c["ended"] | ended,
                        active=working & ~ended)

        self._chunk_begin = jax.jit(chunk_begin)
        self._control = jax.jit(control)
        self._post = jax.jit(post)
        self._observe = jax.jit(observe)
        self._readout = jax.jit(lambda sd: predicates.readout(info, sd))

        if self.engine_name == "mjx":
            from mujoco import mjx

            mx = self.engine.mjx_model

            def physics(d, ctrl):
                def one(d, u):
                    d = d.replace(ctrl=u)
                    return jax.lax.fori_loop(0, scene_lib.N_SUBSTEPS, lambda _, d: mjx.step(mx, d), d)
                return jax.vmap(one)(d, ctrl)

            def fused(c, sim, key, params=None):
                c, tg, gr, run, full = chunk_begin(c, key, params)

                def body(carry, j):
                    c, sim = carry
                    c, ctrl = control(c, tg[:, j], gr[:, j], run)
                    sim = physics(sim, ctrl)
                    c = post(c, sim.sensordata)
                    return (c, sim), (sim.sensordata, ctrl)

                (c, sim), (sds, ctrls) = jax.lax.scan(body, (c, sim), jnp.arange(H))
                return c, sim, sds, ctrls, tg, gr, full

            self._fused = jax.jit(fused)

    def initial_carry(self, sd) -> dict:
        w = self.w
        ro = self._readout(sd)
        z = jnp.zeros(w, jnp.int32)
        f = jnp.zeros(w, bool)
        demo = DemoContext(T=jnp.tile(jnp.eye(4), (w, L, 1, 1)), grip=jnp.ones((w, L)), t=jnp.tile(jnp.arange(L, dtype=jnp.float32), (w, 1)),
                           ref=jnp.zeros((w, L), jnp.int32), reest=jnp.zeros((w, L), bool),
                           obj_pts=jnp.zeros((w, L, PD, 3)), obj_ok=jnp.zeros((w, L, PD), bool),
                           dest_pts=jnp.zeros((w, L, PD, 3)), dest_ok=jnp.zeros((w, L, PD), bool))
        ex = jax.vmap(_world_begin)(demo, _ee(ro), demo.obj_pts[:, 0], demo.obj_ok[:, 0], demo.dest_pts[:, 0],
                                    demo.dest_ok[:, 0])
        return {"sd": jnp.asarray(sd), "ex": ex, "demo": demo, "q_cmd": jnp.tile(jnp.asarray(scene_lib.Q_HOME), (w, 1)),
                "grip": jnp.ones(w), "active": f, "begin": f, "exec_done": f, "ended": f, "settle": z, "hold": z,
                "nsub": z, "max_steps": jnp.full(w, 10**6, jnp.int32), "goal": z,
                "homing": z, "home_from": jnp.tile(jnp.asarray(scene_lib.Q_HOME), (w, 1)),
                "home_lift": jnp.tile(jnp.eye(4), (w, 1, 1)),
                "obj_id": z, "dest_id": z, "relevant": jnp.zeros((w, self.k), jnp.int32),
                "anchor_pts": jnp.zeros((w, PD, 3)), "anchor_ok": jnp.zeros((w, PD), bool), "init_ro": ro,
                **self._gnn_carry()}

    def _gnn_carry(self) -> dict:
        """The GNN's per-world context (world-frame demo waypoints), its encodings and current grip."""
        if self.gnn is None:
            return {}
        g, w = self.gnn.cfg, self.w
        N, Lg, P = g.n_demos, g.n_waypoints, g.n_points
        ctx = {"points": jnp.zeros((w, N, Lg, P, 3)), "valid": jnp.zeros((w, N, Lg, P), bool),
               "poses": jnp.tile(jnp.eye(4), (w, N, Lg, 1, 1)), "grips": jnp.ones((w, N, Lg)),
               "mask": jnp.ones((w, N), bool)}
        cache = jax.jit(lambda p, cx: jax.vmap(lambda x: gnn_exec.context_cache(p, x, g))(cx))(self.gnn.params, ctx)
        return {"gctx": ctx, "gcache": cache, "ggrip": jnp.ones(w)}

    def tick(self, c: dict, sim, key):
        """One chunk of H control steps for every world. Returns (carry, sim, records)."""
        params = None if self.gnn is None else self.gnn.params
        if self.engine_name == "mjx":
            c, sim, sds, ctrls, tg, gr, full = self._fused(c, sim, key, params)
            rec = {"sd": sds, "ctrl": ctrls, "target": jnp.moveaxis(tg, 1, 0), "grip": jnp.moveaxis(gr, 1, 0),
                   "points": full.points.astype(jnp.float16), "ids": full.object_id.astype(jnp.int16)}
            return c, sim, jax.tree.map(np.asarray, rec)
        c, tg, gr, run, full = self._chunk_begin(c, key, params)
        sds, ctrls = [], []
        for j in range(H):
            c, ctrl = self._control(c, tg[:, j], gr[:, j], run)
            ctrl_np = np.asarray(ctrl, np.float64)
            sim = self.engine.step(sim, ctrl_np, scene_lib.N_SUBSTEPS)
            sd = np.asarray(self.engine.sensordata(sim))
            c = self._post(c, jnp.asarray(sd))
            sds.append(sd.copy())
            ctrls.append(ctrl_np)
        rec = {"sd": np.stack(sds), "ctrl": np.stack(ctrls), "target": np.moveaxis(np.asarray(tg), 1, 0),
               "grip": np.moveaxis(np.asarray(gr), 1, 0), "points": np.asarray(full.points, np.float16),
               "ids": np.asarray(full.object_id, np.int16)}
        return c, sim, rec


# --- host side ----------------------------------------------------------------------------

def set_rows(a: jax.Array, rows: dict, key: str) -> jax.Array:
    """a [W, ...] with row w replaced by rows[w][key] for every w in rows, updated on the device.

    Only the new rows travel: the per-world demo context is ~50 KB a world (200 MB at 4,096
    worlds), too much to copy to the host and back whenever a few worlds begin a subtask. The
    row count is padded to a power of two (repeating the first row) so that a run compiles at most
    log2(W) scatter shapes."""
    idx = np.fromiter(rows, dtype=np.int32, count=len(rows))
    n = 1 << (len(idx) - 1).bit_length()
    pad = np.concatenate([idx, np.full(n - len(idx), idx[0], np.int32)])
    vals = np.stack([np.asarray(rows[int(w)][key]) for w in pad]).astype(a.dtype)
    return a.at[jnp.asarray(pad)].set(jnp.asarray(vals))


@dataclasses.dataclass
class Pending:
    """A recording in progress for one world (host): chunk range, subtask verdicts, replay."""

    kind: str                      # forward | reverse
    start_chunk: int
    states: list                   # full physics state at each chunk boundary
    verdicts: list = dataclasses.field(default_factory=list)       # per subtask: (question, answer, verdict)
    truths: list = dataclasses.field(default_factory=list)         # per subtask held predicate
    texts: list = dataclasses.field(default_factory=list)
    skills: list = dataclasses.field(default_factory=list)
    relevant: set = dataclasses.field(default_factory=set)
    fsm_path: list = dataclasses.field(default_factory=list)
    loop: int = 0
    spans: list = dataclasses.field(default_factory=list)          # per subtask: goal + step range (replay)
    plan_ref: list = dataclasses.field(default_factory=list)       # [K][3] object positions at plan start


def _objects_meta(task):
    return [{"id": k + 1, "name": o.name, "kind": o.kind, "shape": o.shape, "label": o.label}
            for k, o in enumerate(task.objects)]


class Factory:
    """Runs the RADAR loop on all groups until a stop condition (see module docstring)."""

    def __init__(self, cfg: FactoryConfig, run_dir: str, log=print, recovery: ledger_lib.Recovery | None = None):
        """recovery: the result of `ledger.recover(run_dir)` when resuming (the run is re-derived from its seed)."""
        self.cfg = cfg
        self.run_dir = run_dir
        self.log = log
        self.engine = engines_lib.default_engine_name() if cfg.engine == "auto" else cfg.engine
        self.library = Library.load()
        if not len(self.library):
            raise RuntimeError(f"the affordance library at {self.library.root} is empty")
        ids = cfg.task_ids()
        n_dev = cfg.device_count()
        self.mesh = sharding.world_mesh(n_dev) if n_dev > 1 else None
        self.executor_name = cfg.executor_name()
        self.gnn = gnn_exec.GNNExecutor.from_weights(cfg.gnn_weights_path()) if self.executor_name == "gnn" else None
        self.groups = [Group(tasks_lib.get_task(t), s, self.engine, cfg.seed, self.mesh, self.gnn)
                       for t, s in zip(ids, cfg.world_split())]
        self._gnn_ctx_cache: dict[tuple, dict] = {}
        kw = {}
        if cfg.vlm == "scene-oracle":
            kw = dict(seed=cfg.seed, false_positive=cfg.vqa_false_positive, false_negative=cfg.vqa_false_negative)
        else:
            kw = {k: v for k, v in (("base_url", cfg.vlm_url), ("model", cfg.vlm_model)) if v}
        if cfg.vlm == "openai":
            kw["timeout_s"] = cfg.vlm_timeout_s
        stats_path = os.path.join(run_dir, "planner_stats.json")
        # A resumed run is re-derived from the start, so its statistics start empty as they did then.
        stats = SuccessStats.load(stats_path) if os.path.exists(stats_path) and recovery is None else None
        self.planner = Planner(cfg.vlm, library=self.library, stats=stats, config=PlannerConfig(seed=cfg.seed), **kw)
        self.recovery = recovery
        st = recovery.state if recovery is not None else None
        self.writer = RunWriter.open(run_dir, committed=st.committed if st else None,
                                     dropped=st.dropped if st else None, processes=cfg.writer_process_count)
        self.writer.ledger.session(pid=os.getpid(), resumed=recovery is not None, seed=cfg.seed,
                                   recovery=recovery.report() if recovery else None)
        self._demo_cache: dict[str, dict] = {}
        self.stop = False
        # setup: spawn, warm-up steps and their compile; drain: writing what is queued after the loop stops.
        self.timing = {"setup": 0.0, "compile_first_tick": 0.0, "physics_and_control": 0.0, "planner": 0.0,
                       "host_routing": 0.0, "drain": 0.0}
        self.counts = {"D": 0, "E": 0, "discarded_forward": 0, "stored": 0, "gated": 0, "vqa_checks": 0,
                       "plan_requests": 0, "respawns": 0,
                       "respawn_causes": {"physics": 0, "plan_rejected": 0, "forward_failed": 0}}
        self.control_steps = 0
        self.confusion: dict[str, dict[str, dict[str, int]]] = {}   # task -> forward/reverse -> tp/fp/fn/tn

    # demo contexts ---------------------------------------------------------------------------
    def _demo_arrays(self, demo_id: str) -> dict:
        if demo_id not in self._demo_cache:
            ep = self.library.episode(demo_id)
            wp = demo_waypoints(ep, L=L, points_per_object=PD)
            ref, reest = demo_refs(ep.meta["subtask"]["skill"], wp["grip"], wp["T"][:, :3, 3])
            self._demo_cache[demo_id] = {
                "T": wp["T"].astype(np.float32), "grip": wp["grip"].astype(np.float32), "t": wp["t"].astype(np.float32),
                "ref": ref, "reest": reest, "obj_pts": wp["obj_pts"], "obj_ok": wp["obj_ok"],
                "dest_pts": wp["dest_pts"], "dest_ok": wp["dest_ok"]}
        return self._demo_cache[demo_id]

    def _gnn_ctx(self, demo_ids: tuple[str, ...]) -> dict:
        """The GNN's context arrays for a subtask (its cfg.n_demos best-ranked demos), cached by ids."""
        if demo_ids not in self._gnn_ctx_cache:
            ctx = gnn_context.demo_context([self.library.episode(i) for i in demo_ids], self.gnn.cfg)
            self._gnn_ctx_cache[demo_ids] = {"points": np.asarray(ctx.points), "valid": np.asarray(ctx.valid),
                                             "poses": np.asarray(ctx.poses), "grips": np.asarray(ctx.grips),
                                             "mask": np.asarray(ctx.mask)}
        return self._gnn_ctx_cache[demo_ids]

    # run ---------------------------------------------------------------------------------------
    def run(self) -> dict:
        cfg = self.cfg
        t_start = time.perf_counter()
        key = jax.random.PRNGKey(cfg.seed)
        state = []
        for g in self.groups:
            init = g.spawn_init(np.arange(g.w))
            sim = g.engine.reset(init)
            ctrl0 = init.ctrl if g.engine_name == "cpu" else jnp.asarray(init.ctrl)
            for _ in range(10):
                sim = g.engine.step(sim, ctrl0, scene_lib.N_SUBSTEPS)
            sim = g.place(sim) if g.engine_name == "mjx" else sim   # cpu physics stays on the host
            c = g.place(g.initial_carry(jnp.asarray(g.engine.sensordata(sim))))
            state.append({"c": c, "sim": sim, "fsm": g.place(fsm_lib.init(g.w)), "chunks": {}, "chunk": 0,
                          "pending": [None] * g.w, "plans": [None] * g.w, "rejects": np.zeros(g.w, int),
                          "fail_streak": np.zeros(g.w, int),
                          "fwd_ok": [], "rev_ok": [], "init_image": {}})
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.episodes or None, unit="ep", dynamic_ncols=True, desc="generate", disable=None,
                       mininterval=1.0)
        prev_int = signal.getsignal(signal.SIGINT)

        def on_sigint(signum, frame):  # finish the files being written, keep the manifest consistent
            self.stop = True
        signal.signal(signal.SIGINT, on_sigint)
        first = True
        self.timing["setup"] = time.perf_counter() - t_start
        try:
            while not self.stop:
                t0 = time.perf_counter()
                for gi, (g, s) in enumerate(zip(self.groups, state)):
                    key, k = jax.random.split(key)
                    s["c"], s["sim"], rec = g.tick(s["c"], s["sim"], k)
                    s["chunks"][s["chunk"]] = rec
                    s["chunk"] += 1
                    s["boundary_state"] = g.engine.full_state(s["sim"])
                    for wi, p in enumerate(s["pending"]):
                        if p is not None:
                            p.states.append(s["boundary_state"][wi].copy())
                self.control_steps += H
                dt = time.perf_counter() - t0
                if first:
                    self.timing["compile_first_tick"] = dt
                    first = False
                else:
                    self.timing["physics_and_control"] += dt
                self._host_round(state)
                stored = self.counts["stored"]
                if bar is not None:
                    bar.n = min(stored, bar.total) if bar.total else stored
                    ph = np.concatenate([np.asarray(s["fsm"].phase) for s in state])
                    fo = sum(sum(s["fwd_ok"]) for s in state), sum(len(s["fwd_ok"]) for s in state)
                    ro_ = sum(sum(s["rev_ok"]) for s in state), sum(len(s["rev_ok"]) for s in state)
                    el = time.perf_counter() - t_start
                    bar.set_postfix_str(
                        f"D={self.counts['D']} E={self.counts['E']} A/B/C={int((ph == 0).sum())}/{int((ph == 1).sum())}/"
                        f"{int((ph == 2).sum())} fwd={fo[0]}/{fo[1]} rev={ro_[0]}/{ro_[1]} "
                        f"steps/s={self.control_steps * cfg.worlds * scene_lib.N_SUBSTEPS / el:,.0f}")
                    bar.refresh()
                if cfg.episodes and stored >= cfg.episodes:
                    break
                if cfg.duration and time.perf_counter() - t_start >= cfg.duration:
                    break
        finally:
            signal.signal(signal.SIGINT, prev_int)
            t_drain = time.perf_counter()
            rows = self.writer.finalize()
            self.timing["drain"] = time.perf_counter() - t_drain
            self.planner.save_stats(os.path.join(self.run_dir, "planner_stats.json"))
            self.planner.close()
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - t_start
        summary = self._summary(state, wall, interrupted=self.stop)
        write_json_atomic(os.path.join(self.run_dir, "summary.json"), summary)
        del rows
        return summary

    # host round --------------------------------------------------------------------------------
    def _host_round(self, state):
        t0 = time.perf_counter()
        checks, plan_states, owners_v, owners_p = [], [], [], []
        for gi, (g, s) in enumerate(zip(self.groups, state)):
            c = s["c"]
            ended = np.asarray(c["ended"])
            phase = np.asarray(s["fsm"].phase)
            ro = g._readout(c["sd"])
            blow = ~np.asarray(g.engine.is_finite(s["sim"])) | np.any(
                np.linalg.norm(np.asarray(ro.obj_pos)[..., :2], axis=-1) > OUT_OF_BOUNDS, -1)
            s["blow"] = blow
            need_v = np.nonzero(ended & (phase > 0) & ~blow)[0]
            if len(need_v):
                steps = [g.plan_steps[int(x)] for x in np.asarray(c["goal"])[need_v]]
                texts = [tasks_lib.subtask_text(g.task, st) for st in steps]
                img = init_img = None
                if self.planner.needs_images:
                    img = self._render(g, s, need_v).rgb
                    init_img = np.stack([s["init_image"].get(int(wi), np.zeros_like(img[0])) for wi in need_v])
                checks += vqa_checks(g.info, ro, c["init_ro"], g.world_ids[need_v].tolist(), texts,
                                     [(st,) for st in steps], rows=need_v.tolist(), images=img, init_images=init_img)
                owners_v += [(gi, int(w)) for w in need_v]
            need_p = np.nonzero((phase == fsm_lib.A_PLAN) & ~blow)[0]
            if len(need_p):
                fr = self._render(g, s, need_p) if self.planner.needs_images else None
                plan_states += world_states(g.info, ro, g.world_ids[need_p].tolist(), rows=need_p.tolist(),
                                            tasks=(g.task.id,), images=None if fr is None else fr.rgb,
                                            marks=None if fr is None else fr.marks)
                owners_p += [(gi, int(w)) for w in need_p]
        t1 = time.perf_counter()
        vqa = self.planner.vqa_round(checks).outcomes if checks else ()
        plans = self.planner.plan_round(plan_states).outcomes if plan_states else ()
        t_plan = time.perf_counter() - t1
        self.counts["vqa_checks"] += len(checks)
        self.counts["plan_requests"] += len(plan_states)
        for gi, (g, s) in enumerate(zip(self.groups, state)):
            self._route(g, s, [(w, v) for (gj, w), v in zip(owners_v, vqa) if gj == gi],
                        [(w, p) for (gj, w), p in zip(owners_p, plans) if gj == gi])
        # planner: the VLM rounds alone; host_routing: gathering their inputs, the FSM transition,
        # storage and configuring the executors of new subtasks.
        self.timing["planner"] += t_plan
        self.timing["host_routing"] += time.perf_counter() - t0 - t_plan

    def _render(self, g: Group, s: dict, rows):
        """Camera images of worlds `rows` of group g now (only for backends that need images)."""
        from radar_mjx.envs.render import WorldRenderer

        if g.renderer is None:
            g.renderer = WorldRenderer(g.m, g.info.objects)
        q = np.asarray(g.engine.qpos(s["sim"]))[rows]
        mp, mq = (np.asarray(a)[rows] for a in g.engine.mocap(s["sim"]))
        return g.renderer.render(q, mp, mq)

    def _route(self, g: Group, s: dict, verdicts, plans):
        w = g.w
        c = s["c"]
        done = np.zeros(w, bool)
        ok = np.zeros(w, bool)
        got = np.zeros(w, bool)
        truth = np.asarray(c["hold"]) >= predicates.HOLD_STEPS
        nsub_now = np.asarray(c["nsub"])
        phase_v = np.asarray(s["fsm"].phase)
        for wi, v in verdicts:
            done[wi], ok[wi], got[wi] = True, v.verdict, v.received
            # Label quality: every subtask verdict against the held predicate, per task and phase.
            cm = self.confusion.setdefault(g.task.id, {}).setdefault(
                "forward" if phase_v[wi] == fsm_lib.B_FORWARD else "reverse",
                {"tp": 0, "fp": 0, "fn": 0, "tn": 0, "no_verdict": 0})
            if not v.received:
                cm["no_verdict"] += 1
            else:
                cm[("t" if bool(v.verdict) == bool(truth[wi]) else "f") + ("p" if v.verdict else "n")] += 1
            p = s["pending"][wi]
            if p is not None:
                p.verdicts.append({"question": v.question, "answer": v.answer, "verdict": bool(v.verdict),
                                   "received": bool(v.received)})
                p.truths.append(bool(truth[wi]))
                if p.spans and "num_steps" not in p.spans[-1]:
                    p.spans[-1]["num_steps"] = int(nsub_now[wi])   # control steps the hold counter ran
        ready = np.zeros(w, bool)
        rejected = np.zeros(w, bool)
        nf = np.asarray(s["fsm"].n_forward).copy()
        nr = np.asarray(s["fsm"].n_reverse).copy()
        for wi, o in plans:
            if o.ok and o.plan is not None:
                ready[wi] = True
                s["plans"][wi] = o.plan
                nf[wi], nr[wi] = len(o.plan.forward), len(o.plan.reverse)
                s["rejects"][wi] = 0
            else:
                rejected[wi] = True
                s["rejects"][wi] += 1
        phase_before = np.asarray(s["fsm"].phase).copy()
        sub_before = np.asarray(s["fsm"].subtask).copy()
        s["fsm"], ev = fsm_lib.transition(
            s["fsm"], plan_ready=jnp.asarray(ready), plan_rejected=jnp.asarray(rejected), n_forward=jnp.asarray(nf),
            n_reverse=jnp.asarray(nr), subtask_done=jnp.asarray(done), verdict=jnp.asarray(ok),
            verdict_received=jnp.asarray(got), blowup=jnp.asarray(s["blow"]))
        ev = jax.tree.map(np.asarray, ev)
        phase = np.asarray(s["fsm"].phase)
        sub = np.asarray(s["fsm"].subtask)
        loop = np.asarray(s["fsm"].loop)
        chunk_now = s["chunk"]
        # Outcome statistics and storage.
        for wi in np.nonzero(done)[0]:
            if phase_before[wi] == fsm_lib.B_FORWARD and (not ok[wi] or sub_before[wi] == nf[wi] - 1):
                s["fwd_ok"].append(bool(ok[wi] and got[wi]))
                self.planner.record_forward(g.task.id, bool(ok[wi] and got[wi]))
                s["fail_streak"][wi] = 0 if ok[wi] else s["fail_streak"][wi] + int(got[wi])
            if phase_before[wi] == fsm_lib.C_REVERSE and (not ok[wi] or sub_before[wi] == nr[wi] - 1):
                s["rev_ok"].append(bool(ok[wi] and got[wi]))
                self.planner.record_reverse(g.task.id, bool(ok[wi] and got[wi]))
        for wi in range(w):
            p = s["pending"][wi]
            if ev.store_forward[wi] and s.get("fwd_done", {}).get(wi) is not None:
                fp, end = s["fwd_done"].pop(wi)
                fp.fsm_path += ["C", "D" if ev.store_reverse[wi] else "E"]
                self._store(g, s, wi, (fp, end))
            if ev.store_reverse[wi] and p is not None and p.kind == "reverse":
                p.fsm_path += ["D"]
                self._store(g, s, wi, (p, chunk_now))
                s["pending"][wi] = None
            if ev.store_forward[wi] and not ev.store_reverse[wi]:
                self.counts["E"] += 1
                s["pending"][wi] = None
            if ev.store_reverse[wi]:
                self.counts["D"] += 1
            if ev.discard_forward[wi]:
                self.counts["discarded_forward"] += 1
                self.writer.discard("forward")
                s["pending"][wi] = None
                s.setdefault("fwd_done", {}).pop(wi, None)
            if phase[wi] == fsm_lib.A_PLAN:
                s.setdefault("fwd_start_chunk", {}).pop(wi, None)
        # Forward finished -> park it until the reverse decides D or E.
        for wi in range(w):
            if phase_before[wi] == fsm_lib.B_FORWARD and phase[wi] == fsm_lib.C_REVERSE:
                p = s["pending"][wi]
                s.setdefault("fwd_done", {})[wi] = (p, chunk_now)
                s["pending"][wi] = None
        # Physics blow-ups, exhausted scenes and scenes the executor keeps failing in: respawn. (A
        # failed forward leaves the scene as it altered it; re-planning from there is RADAR's rule,
        # but a scene that failed MAX_FORWARD_FAILURES forwards in a row rarely recovers: measured
        # on push_block, 9 of 718 retries after a failure succeeded, against 106 of 118 after a
        # reverse. A person would reset it; the simulator does.)
        causes = {"physics": s["blow"], "plan_rejected": ~s["blow"] & (s["rejects"] >= 2),
                  "forward_failed": ~s["blow"] & (s["rejects"] < 2) & (s["fail_streak"] >= MAX_FORWARD_FAILURES)
                  & (phase == fsm_lib.A_PLAN)}
        respawn = causes["physics"] | causes["plan_rejected"] | causes["forward_failed"]
        if respawn.any():
            rows = np.nonzero(respawn)[0]
            g.resets[rows] += 1
            self.counts["respawns"] += int(len(rows))
            for k, v in causes.items():
                self.counts["respawn_causes"][k] += int(v.sum())
            s["sim"] = g.engine.reset_where(s["sim"], respawn, g.spawn_init(rows))
            if g.engine_name == "mjx":
                s["sim"] = g.place(s["sim"])
            s["rejects"][rows] = 0
            s["fail_streak"][rows] = 0
            # The arm restarts at home: its held command and gripper must too, or an idle world
            # drives the respawned arm straight back to where it was.
            home = jnp.asarray(respawn)
            s["c"] = dict(s["c"], sd=jnp.asarray(g.engine.sensordata(s["sim"])),
                          q_cmd=jnp.where(home[:, None], jnp.asarray(scene_lib.Q_HOME, s["c"]["q_cmd"].dtype),
                                          s["c"]["q_cmd"]),
                          grip=jnp.where(home, 1.0, s["c"]["grip"]), homing=jnp.where(home, 0, s["c"]["homing"]))
        # New subtasks: configure the executor of those worlds.
        starts = np.nonzero(ev.new_subtask & ~respawn)[0]
        c = s["c"]
        upd = {k: np.asarray(v).copy() for k, v in c.items() if k in (
            "active", "begin", "exec_done", "ended", "settle", "hold", "nsub", "max_steps", "goal", "obj_id",
            "dest_id", "relevant", "homing", "home_lift")}
        ended_now = np.asarray(c["ended"]).copy()
        upd["ended"] = ended_now & ~done  # consumed verdicts
        demo_rows, gnn_rows = {}, {}
        ro = g._readout(c["sd"]) if len(starts) else None
        q_now = np.asarray(c["q_cmd"])
        ee_now = np.asarray(_ee(ro)) if ro is not None else None
        init_ro = c["init_ro"]
        anchor_pts, anchor_ok = np.asarray(c["anchor_pts"]).copy(), np.asarray(c["anchor_ok"]).copy()
        new_forward = []
        for wi in starts:
            plan = s["plans"][wi]
            steps = plan.forward if phase[wi] == fsm_lib.B_FORWARD else plan.reverse
            step = steps[int(sub[wi])]
            st = step.subtask
            names = [o.name for o in g.task.objects]
            obj_id = names.index(st.obj) + 1
            dest_id = 0 if st.dest in (INITIAL, "") else names.index(st.dest) + 1
            goal = list(g.plan_steps).index(st) if st in g.plan_steps else 0
            ranked = list(step.demo_ids) or [d.id for d in self.library.retrieve(
                st.skill, g.task.object(st.obj).kind, "initial" if dest_id == 0 else g.task.object(st.dest).kind,
                k=8)]
            demo_id = ranked[0]
            arr = self._demo_arrays(demo_id)
            demo_rows[wi] = arr
            if self.gnn is not None:
                gnn_rows[wi] = self._gnn_ctx(tuple(ranked[:self.gnn.cfg.n_demos]))
            rel = np.zeros(g.k, np.int32)
            mask = list(step.mask) or [obj_id] + ([dest_id] if dest_id else [])
            rel[:len(mask)] = mask
            upd["relevant"][wi] = rel
            upd["obj_id"][wi], upd["dest_id"][wi], upd["goal"][wi] = obj_id, dest_id, goal
            upd["active"][wi], upd["begin"][wi], upd["exec_done"][wi] = True, True, False
            upd["settle"][wi] = upd["hold"][wi] = upd["nsub"][wi] = 0
            upd["max_steps"][wi] = int((arr["t"][-1] + SUBTASK_SLACK_S) / scene_lib.CTRL_DT_S)
            kind = "forward" if phase[wi] == fsm_lib.B_FORWARD else "reverse"
            if int(sub[wi]) == 0:
                if kind == "forward":
                    new_forward.append(wi)
                    # A forward plan that starts where the last one (or its reverse) left the arm
                    # first goes home: from a pose next to a just-released object the executor's
                    # first target can sweep the hand through it (loop forwards, CPU: 0.85 -> 1.00 on
                    # container_block, 0.84 -> 0.95 on container_laptop with homing).
                    if np.max(np.abs(q_now[wi] - np.asarray(scene_lib.Q_HOME))) > HOME_TOL_RAD:
                        upd["homing"][wi] = HOME_STEPS
                        upd["home_lift"][wi] = ee_now[wi]
                        upd["home_lift"][wi, 2, 3] += HOME_LIFT_M
                        upd["max_steps"][wi] += HOME_STEPS
                path = (["A", "B"] if phase_before[wi] == fsm_lib.A_PLAN else ["B"]) if kind == "forward" else ["C"]
                ref = ro if kind == "forward" else init_ro      # 'back to initial' goals refer to the plan start
                s["pending"][wi] = Pending(kind=kind, start_chunk=s["chunk"], states=[s["boundary_state"][wi].copy()],
                                           fsm_path=path, loop=int(loop[wi]),
                                           plan_ref=np.asarray(ref.obj_pos)[wi].tolist())
            p = s["pending"][wi]
            p.spans.append({"goal_index": int(goal), "skill": g.plan_steps[goal].skill, "obj": g.plan_steps[goal].obj,
                            "dest": g.plan_steps[goal].dest, "start_step": (s["chunk"] - p.start_chunk) * H})
            p.texts.append(step.text)
            p.skills.append(st.skill)
            p.relevant |= set(int(x) for x in mask)
        if len(starts):
            dem = c["demo"]
            c = dict(c, demo=DemoContext(**{f.name: set_rows(getattr(dem, f.name), demo_rows, f.name)
                                            for f in dataclasses.fields(DemoContext)}))
            if gnn_rows:
                rows = jnp.asarray(list(gnn_rows))
                now = jnp.where(c["grip"][rows] > 0.5, 1.0, -1.0)     # the gripper as it is commanded now
                c = dict(c, gctx={k: set_rows(v, gnn_rows, k) for k, v in c["gctx"].items()},
                         ggrip=c["ggrip"].at[rows].set(now))
            if new_forward:
                # Plan start: goals 'back to initial' refer to this state; anchors are the object clouds now.
                nfw = np.zeros(w, bool)
                nfw[new_forward] = True
                init_ro = jax.tree.map(lambda a, b: jnp.where(jnp.asarray(nfw).reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                                       ro, init_ro)
            # Anchors for back-to-initial steps: the object's cloud at plan start, from the chunk records.
            for wi in starts:
                if upd["dest_id"][wi] == 0:
                    p = self._forward_start_cloud(s, wi)
                    if p is not None:
                        pts, ids = p
                        sel = np.nonzero(ids == upd["obj_id"][wi])[0][:PD]
                        anchor_pts[wi] = 0
                        anchor_ok[wi] = False
                        anchor_pts[wi, :len(sel)] = pts[sel]
                        anchor_ok[wi, :len(sel)] = True
        c = dict(c, **{k: jnp.asarray(v) for k, v in upd.items()}, init_ro=init_ro,
                 anchor_pts=jnp.asarray(anchor_pts), anchor_ok=jnp.asarray(anchor_ok))
        s["c"] = g.place(c)
        # Remember where each world's forward plan started (for anchors) and drop old chunks.
        for wi in new_forward:
            s.setdefault("fwd_start_chunk", {})[wi] = s["chunk"]
        if new_forward and self.planner.needs_images:   # VQA compares the final image with this one
            for wi, im in zip(new_forward, self._render(g, s, np.array(new_forward)).rgb):
                s["init_image"][int(wi)] = im
        keep = [p.start_chunk for p in s["pending"] if p is not None]
        keep += [p.start_chunk for p, _ in s.get("fwd_done", {}).values()]
        keep += list(s.get("fwd_start_chunk", {}).values())
        low = min(keep) if keep else s["chunk"]
        for k in [k for k in s["chunks"] if k < low]:
            del s["chunks"][k]

    def _forward_start_cloud(self, s, wi):
        c0 = s.get("fwd_start_chunk", {}).get(wi)
        if c0 is None or c0 not in s["chunks"]:
            return None
        rec = s["chunks"][c0]
        return rec["points"][wi].astype(np.float32), rec["ids"][wi]

    def _store(self, g: Group, s: dict, wi: int, item):
        p, end_chunk = item
        truth = all(p.truths) if p.truths else False
        verdict = all(v["verdict"] for v in p.verdicts) if p.verdicts else False
        if self.cfg.gate == "ground-truth" and verdict and not truth:
            self.counts["gated"] += 1
            self.writer.discard("gated")
            return
        chunks = [s["chunks"][k] for k in range(p.start_chunk, end_chunk) if k in s["chunks"]]
        if not chunks:
            return
        sd = np.concatenate([ch["sd"][:, wi] for ch in chunks])
        ctrl = np.concatenate([ch["ctrl"][:, wi] for ch in chunks])
        tgt = np.concatenate([ch["target"][:, wi] for ch in chunks])
        grip = np.concatenate([ch["grip"][:, wi] for ch in chunks])
        pts = np.stack([ch["points"][wi] for ch in chunks])
        ids = np.stack([ch["ids"][wi] for ch in chunks]).astype(np.int32)
        states = [st for st in p.states if st is not None]
        world = int(g.world_ids[wi])
        self.counts["stored"] += 1
        info, task, cfg = g.info, g.task, self.cfg
        xml, nstate_spec = g.xml, engines_lib.FULLPHYSICS
        mpos, mquat = (np.asarray(a)[wi] for a in g.engine.mocap(s["sim"]))
        fsm_path = list(p.fsm_path)
        meta_common = {
            "kind": p.kind, "task": task.id, "skills": p.skills, "text": "; ".join(p.texts), "world": world,
            "seed": cfg.seed, "loop_index": p.loop,
            "fsm_path": fsm_path, "engine": g.engine_name,
            "versions": {"radar_mjx": __version__, "mujoco": mujoco.__version__, "jax": jax.__version__},
            "vqa": {"question": p.verdicts[-1]["question"] if p.verdicts else "",
                    "answer": p.verdicts[-1]["answer"] if p.verdicts else "", "verdict": verdict},
            "subtask_vqa": p.verdicts, "subtask_ground_truth": p.truths, "ground_truth": truth,
            "objects": _objects_meta(task), "relevant_ids": sorted(p.relevant), "executor": self.executor_name,
            "vlm": cfg.vlm,
            # What `radar-mjx replay` needs to recompute the held predicate: per subtask the goal (index into
            # task.forward + task.reverse) and the control steps [start_step, start_step + num_steps) the hold
            # counter ran over; object positions at plan start (float32, as the factory computed them).
            "predicate_record": {"spans": [sp for sp in p.spans if "num_steps" in sp], "plan_start_obj_pos": p.plan_ref,
                                 "hold_steps": predicates.HOLD_STEPS, "dtype": str(s["c"]["sd"].dtype)},
        }

        def build(idx):
            n = len(sd)
            ee = np.tile(np.eye(4), (n, 1, 1))
            ee[:, :3, :3] = np.asarray(quat_to_mat(jnp.asarray(info.sensor(sd, "tcp_quat"))))
            ee[:, :3, 3] = info.sensor(sd, "tcp_pos")
            q = np.concatenate([info.sensor(sd, f"q_{j}") for j in scene_lib.ARM_JOINTS + scene_lib.FINGER_JOINTS], -1)
            bp, bq = info.body_poses(sd, info.tracked_bodies())
            k = H
            st = np.stack(states[: n // k + 1]) if states else None
            replay = None
            if st is not None and len(st) == n // k + 1:
                replay = Replay(ctrl=ctrl, states=st, state_every_k=k, state_spec=nstate_spec,
                                substeps=scene_lib.N_SUBSTEPS, mocap_pos=mpos, mocap_quat=mquat)
            meta = dict(meta_common, episode_index=idx)
            ep = Episode(meta=meta, time_s=np.arange(n) * scene_lib.CTRL_DT_S, ee_pose=ee,
                         gripper=info.sensor(sd, "q_finger_joint1")[:, 0] + info.sensor(sd, "q_finger_joint2")[:, 0],
                         grip_cmd=grip.astype(np.float64), joint_pos=q,
                         joint_names=scene_lib.ARM_JOINTS + scene_lib.FINGER_JOINTS, body_pos=bp, body_quat=bq,
                         body_names=info.tracked_bodies(), points=pts, point_ids=ids,
                         points_step=np.arange(len(pts), dtype=np.int64) * H, action_ee=tgt.astype(np.float64),
                         action_grip=grip.astype(np.float64), replay=replay, scene_xml=xml)
            row = {"task": task.id, "world": world, "seed": cfg.seed, "kind": p.kind, "loop_index": meta["loop_index"],
                   "fsm_path": fsm_path, "verdict": verdict, "ground_truth": truth, "skills": p.skills,
                   "vqa_received": all(v["received"] for v in p.verdicts)}
            return ep, row

        self.writer.add(build)

    def _summary(self, state, wall: float, interrupted: bool) -> dict:
        fsms = [s["fsm"] for s in state]
        failures = np.concatenate([np.asarray(f.failures) for f in fsms]).sum(0)
        fo = sum(sum(s["fwd_ok"]) for s in state), sum(len(s["fwd_ok"]) for s in state)
        ro = sum(sum(s["rev_ok"]) for s in state), sum(len(s["rev_ok"]) for s in state)
        steps = self.control_steps * self.cfg.worlds
        return {
            "run": self.run_dir, "worlds": self.cfg.worlds, "tasks": [g.task.id for g in self.groups],
            "engine": self.engine, "vlm": self.cfg.vlm, "executor": self.executor_name, "seed": self.cfg.seed,
            "devices": [str(d) for d in (self.mesh.devices.flat if self.mesh is not None else jax.local_devices()[:1])],
            "episodes_stored": self.counts["stored"], "dual_storage_D": self.counts["D"],
            "single_storage_E": self.counts["E"], "discarded_forward": self.counts["discarded_forward"],
            "gated": self.counts["gated"], "respawns": self.counts["respawns"],
            "respawn_causes": dict(self.counts["respawn_causes"]),
            "forward_success": round(fo[0] / fo[1], 4) if fo[1] else None, "forward_attempts": fo[1],
            "reverse_success": round(ro[0] / ro[1], 4) if ro[1] else None, "reverse_attempts": ro[1],
            "failures": {c: int(n) for c, n in zip(fsm_lib.CAUSES, failures)},
            "control_steps_per_world": self.control_steps, "physics_steps": steps * scene_lib.N_SUBSTEPS,
            "wall_s": round(wall, 2), "physics_steps_per_s": round(steps * scene_lib.N_SUBSTEPS / wall, 1),
            "episodes_per_s": round(self.counts["stored"] / wall, 4),
            "transitions_per_s": round(steps / wall, 1),
            "time_by_phase_s": {k: round(v, 2) for k, v in self.timing.items()} | {"writing": round(self.writer.write_s, 2),
                                                                               "encoding": round(self.writer.encode_s, 2)},
            "planner": self.planner.summary() if hasattr(self.planner, "summary") else {},
            "vqa_checks": self.counts["vqa_checks"], "plan_requests": self.counts["plan_requests"],
            "verdict_confusion": self.confusion,
            "bytes_written": self.writer.bytes, "interrupted": interrupted,
            "resumed": None if self.recovery is None else {**self.writer.resume_counts,
                                                           "recovery": self.recovery.report()},
        }


# Settings that decide what a run generates: a resumed run must keep the ones in its config.json.
CONTENT_FIELDS = ("worlds", "task", "engine", "vlm", "vqa_false_positive", "vqa_false_negative", "gate",
                  "executor", "gnn_weights", "seed", "devices")   # devices: the per-task world split depends on the count


def resume_config(cfg: FactoryConfig) -> FactoryConfig:
    """The config of `--resume RUN`: RUN's config.json, with the bounds and display flags given now.

    Raises UsageError when RUN is not a run folder, was made by `runs merge`, or a flag that decides
    the content (CONTENT_FIELDS) is given with a value other than the run's.
    """
    run = os.path.abspath(cfg.resume)
    path = os.path.join(run, "config.json")
    if not os.path.isfile(path):
        raise UsageError(f"--resume: {run} is not a run folder (no config.json)")
    with open(path) as f:
        saved = json.load(f)
    if saved.get("merged_from"):
        raise UsageError(f"--resume: {run} was made by `radar-mjx runs merge`; resume its source runs instead")
    if cfg.out and os.path.abspath(cfg.out) != run:
        raise UsageError(f"--out {cfg.out!r} differs from --resume {cfg.resume!r}; a resumed run stays in its folder")
    default = FactoryConfig()
    kw = {}
    for f in dataclasses.fields(FactoryConfig):
        n = f.name
        if n in ("resume", "out", "overwrite"):
            continue
        given, dflt = getattr(cfg, n), getattr(default, n)
        if n in CONTENT_FIELDS and n in saved and given != dflt and given != saved[n]:
            raise UsageError(f"--{n.replace('_', '-')} {given!r} differs from the run's {saved[n]!r} (config.json); "
                             "a resumed run keeps the settings that decide its content")
        kw[n] = saved[n] if (n in saved and given == dflt) else given
    out = dataclasses.replace(default, **kw, out=run, resume=run)
    out.validate()
    return out


def prepare_run_dir(cfg: FactoryConfig) -> str:
    """Resolve and create the run folder; refuse an existing one unless --resume/--overwrite."""
    out = cfg.resume or cfg.out or os.path.join("runs", time.strftime("%Y%m%d-%H%M%S"))
    out = os.path.abspath(out)
    if os.path.exists(out) and os.listdir(out):
        if cfg.overwrite:
            shutil.rmtree(out)
        elif not cfg.resume:
            raise UsageError(f"run folder {out} already exists; pass --resume {cfg.out or out} to continue it "
                             "or --overwrite to replace it")
    elif cfg.resume:
        raise UsageError(f"--resume: run folder {out} does not exist or is empty")
    os.makedirs(out, exist_ok=True)
    write_json_atomic(os.path.join(out, "config.json"), dataclasses.asdict(cfg) | {"out": out, "version": __version__})
    return out
