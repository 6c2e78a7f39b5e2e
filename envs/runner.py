"""Run scripted experts on a batch of worlds: forward plan, then its LIFO reverse.

This is the evaluation loop behind `radar-mjx experts` and `benchmarks/experts.py`, and the
recorder behind the affordance library. Structure of one control step (50 Hz), all worlds at
once, jit-compiled once per task:

    target pose  = experts.track(program, t)             # min-jerk waypoint tracking
    q_cmd        = ik.solve_batch(chain, q_cmd, target)   # warm-started DLS
    sim          = engine.step(sim, [q_cmd, grip], 4)     # 4 x 5 ms substeps
    counter      = hold_update(counter, goal & settled)   # success must hold 0.4 s

Programs are (re)computed from privileged state at the start of each subtask phase.
Subtask success = the hold counter reached HOLD_STEPS by the end of the subtask's time.
Forward success = every forward subtask succeeded and the plan's final goals hold at the
end; reverse success likewise for the reverse plan (goals relative to the poses at the start
of the forward plan).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs import engines as engines_lib
from radar_mjx.envs import experts, ik, kinematics, predicates, scene as scene_lib, spawn
from radar_mjx.envs.math import down_grasp_rotation, make_pose
from radar_mjx.envs.tasks import Subtask, TaskSpec

PLAN_HOLD = predicates.HOLD_STEPS


@dataclasses.dataclass
class Recording:
    """Per control step of one plan: sensordata [T, W, ns], ctrl [T, W, nu],
    target pos [T, W, 3], yaw [T, W], grip [T, W]; subtask index [T]."""

    sensordata: list
    ctrl: list
    target_pos: list
    target_yaw: list
    grip: list
    subtask: list

    @classmethod
    def empty(cls):
        return cls([], [], [], [], [], [])

    def stacked(self) -> dict[str, np.ndarray]:
        return {f.name: np.stack(getattr(self, f.name)) for f in dataclasses.fields(self)}


@dataclasses.dataclass
class ExpertResult:
    """Outcome per world: forward/reverse success [W] bool, subtask success per plan
    [W, S] bool, layout_ok [W], finite [W]; timing and step counts."""

    task: str
    engine: str
    seed: int
    forward: np.ndarray
    reverse: np.ndarray
    forward_subtasks: np.ndarray
    reverse_subtasks: np.ndarray
    layout_ok: np.ndarray
    finite: np.ndarray
    control_steps: int
    physics_steps: int
    wall_s: float
    recordings: dict = dataclasses.field(default_factory=dict)
    initial_state: tuple | None = None

    def summary(self) -> dict:
        fwd = float(self.forward.mean())
        n_ok = int(self.forward.sum())
        rev = float(self.reverse[self.forward].mean()) if n_ok else 0.0
        return {"task": self.task, "engine": self.engine, "seed": self.seed, "rollouts": int(self.forward.size),
                "forward_success": round(fwd, 4), "reverse_success": round(rev, 4),
                "reverse_attempts": n_ok, "wall_s": round(self.wall_s, 2),
                "physics_steps_per_s": round(self.physics_steps * self.forward.size / max(self.wall_s, 1e-9), 1)}


@functools.lru_cache(maxsize=16)
def _chain(task_objects) -> kinematics.ArmChain:
    m, _, _ = scene_lib.build_scene(task_objects)
    return kinematics.ArmChain.from_model(m)


@functools.partial(jax.jit, static_argnames=("chain",))
def _control(chain, prog: experts.Program, t, q_cmd):
    pos, yaw, grip = experts.track(prog, t)
    target = make_pose(down_grasp_rotation(yaw), pos)
    q, _, _ = ik.solve_batch(chain, q_cmd, target, iters=8)
    ctrl = jnp.concatenate([q, (grip * scene_lib.GRIPPER_OPEN)[:, None]], -1)
    return ctrl, q, pos, yaw, grip


def run_plan(task: TaskSpec, engine, sim, plan: tuple[Subtask, ...], init_ro, q_cmd, *, record=False):
    """Execute a plan on every world. Returns (sim, q_cmd, subtask_ok [W,S], plan_ok [W], rec, steps)."""
    m, info, _ = scene_lib.build_scene(task.objects)
    chain = _chain(task.objects)
    w = engine.nworld
    rec = Recording.empty() if record else None
    ok = np.zeros((w, len(plan)), bool)
    steps = 0
    holds = jax.jit(lambda ro, init, sub: predicates.subtask_holds(task, info, sub, ro, init)
                    & predicates.settled(info, ro), static_argnums=2)
    host = engine.name == "cpu"   # cpu engine takes numpy controls; mjx keeps everything on device
    sd = jnp.asarray(engine.sensordata(sim))
    for si, sub in enumerate(plan):
        counter = jnp.zeros(w, jnp.int32)
        nph = experts.n_phases(sub)
        for phase in range(nph):
            ro = predicates.readout(info, sd)
            start_pos = ro.tcp_pos
            tcp_R = jax.vmap(lambda qq: kinematics.fk(chain, qq))(q_cmd)[:, :3, :3]
            start_yaw = jnp.arctan2(tcp_R[:, 1, 1], tcp_R[:, 0, 1])  # hand y axis heading
            prog = experts.program(info, sub, ro, init_ro, start_pos, start_yaw, phase)
            n = int(np.ceil((prog.duration + (experts.SETTLE_S if phase == nph - 1 else 0.2)) / scene_lib.CTRL_DT_S))
            for k in range(n):
                ctrl, q_cmd, tpos, tyaw, grip = _control(chain, prog, k * scene_lib.CTRL_DT_S, q_cmd)
                ctrl_in = np.asarray(ctrl) if host else ctrl
                sim = engine.step(sim, ctrl_in, scene_lib.N_SUBSTEPS)
                sd = jnp.asarray(engine.sensordata(sim))
                steps += 1
                if phase == nph - 1:
                    counter = predicates.hold_update(counter, holds(predicates.readout(info, sd), init_ro, sub))
                if record:
                    rec.sensordata.append(np.asarray(sd))
                    rec.ctrl.append(np.asarray(ctrl))
                    rec.target_pos.append(np.asarray(tpos))
                    rec.target_yaw.append(np.asarray(tyaw))
                    rec.grip.append(np.asarray(grip))
                    rec.subtask.append(si)
        ok[:, si] = np.asarray(counter) >= PLAN_HOLD
    ro = predicates.readout(info, sd)
    final = np.asarray(predicates.plan_holds(task, info, plan, ro, init_ro))
    return sim, q_cmd, ok, ok.all(1) & final, rec, steps


def run_experts(task: TaskSpec, *, worlds: int, seed: int = 0, engine: str = "cpu", record: bool = False,
                reverse: bool = True, **engine_kw) -> ExpertResult:
    """Spawn `worlds` seeded worlds of `task`, run the expert forward plan then its reverse."""
    if worlds <= 0:
        raise ValueError(f"worlds must be positive, got {worlds}")
    m, info, _ = scene_lib.build_scene(task.objects)
    eng = engines_lib.make_engine(engine, m, worlds, **engine_kw)
    layout = spawn.sample_layouts(task, spawn.world_keys(seed, worlds))
    init = spawn.layout_init(task, info, layout)
    t0 = time.perf_counter()
    sim = spawn.reset_settled(eng, init)   # objects settle before the plan starts (0.2 s, arm holding home)
    init_ro = predicates.readout(info, jnp.asarray(eng.sensordata(sim)))
    q_cmd = jnp.tile(jnp.asarray(scene_lib.Q_HOME), (worlds, 1))
    recs = {}
    sim, q_cmd, f_sub, f_ok, rec, n1 = run_plan(task, eng, sim, task.forward, init_ro, q_cmd, record=record)
    recs["forward"] = rec
    n2 = 0
    r_sub = np.zeros((worlds, len(task.reverse)), bool)
    r_ok = np.zeros(worlds, bool)
    if reverse:
        sim, q_cmd, r_sub, r_ok, rec, n2 = run_plan(task, eng, sim, task.reverse, init_ro, q_cmd, record=record)
        recs["reverse"] = rec
    finite = np.asarray(eng.is_finite(sim))
    wall = time.perf_counter() - t0
    lay_ok = np.asarray(layout.ok)
    return ExpertResult(task=task.id, engine=engine, seed=seed, forward=f_ok & finite & lay_ok,
                        reverse=r_ok & finite & lay_ok, forward_subtasks=f_sub, reverse_subtasks=r_sub,
                        layout_ok=lay_ok, finite=finite, control_steps=10 + n1 + n2,
                        physics_steps=(10 + n1 + n2) * scene_lib.N_SUBSTEPS, wall_s=wall,
                        recordings=recs if record else {}, initial_state=(init.qpos, init.mocap_pos, init.mocap_quat))
