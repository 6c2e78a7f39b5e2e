"""Closed-loop evaluation of an executor on a task's forward plan (and optionally its reverse).

The closed loop is the factory's own: the worlds are a task group (task_group.TaskGroup) stepped
tick by tick (observe the segmented cloud, masked to the subtask's relevant objects or the whole
scene for the masking ablation; `begin`/`act`; batched IK; physics; the goal's hold counter and
settle window), and each subtask begins as in the factory (TaskGroup.begin_subtasks). What
evaluation adds is the plan: the task's own forward (and LIFO reverse), one retrieved library demo
per subtask (same skill, then same object kind, then same destination kind), and no planner or
VQA. A subtask ends when the executor is done and the scene settled, or at its timeout; it
succeeds if its goal held in a settled scene for the last HOLD_STEPS control steps (the factory's
ground truth for a verdict).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import episode_buffer
from radar_mjx.carry import PD, copy_rows
from radar_mjx.datasets.library import Library
from radar_mjx.envs import predicates
from radar_mjx.envs.tasks import INITIAL, Subtask, TaskSpec
from radar_mjx.policy.executor import GNNPolicy
from radar_mjx.task_group import H, SubtaskStart, TaskGroup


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
    trace: list = dataclasses.field(default_factory=list)   # record: (subtask, sd [W, ns], target [W, 4, 4], grip [W]) per step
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


def run_executor(task: TaskSpec, *, worlds: int, seed: int = 0, mask: bool = True, library: Library | None = None,
                 engine: str = "cpu", demo_index: int = 0, reverse: bool = False, record: bool = False,
                 policy: GNNPolicy | None = None, max_calls: int | None = None) -> EvalResult:
    """Run an executor on `worlds` seeded worlds of `task`: the forward plan, then (reverse=True)
    its LIFO reverse from wherever the forward left each world, back to the plan-start poses.

    The worlds are a factory task group (task_group.TaskGroup: the same spawn layouts as a factory
    run of this seed, the same tick, subtask begin, timeout and hold rule); only the plan differs
    (the task's own, with pick_demo's demos, instead of a planner's). The executor is the
    retargeting one, or the graph-diffusion policy when `policy` is given (its context:
    cfg.n_demos library demos of the subtask's skill). max_calls caps each subtask at that many
    executor chunks (max_calls * H control steps, settling included; default: the factory's
    timeout, the demo's duration + SUBTASK_SLACK_S). record: trace holds (subtask index,
    sensordata [W, ns], EE target [W, 4, 4], grip [W]) per control step."""
    lib = library or Library.load()
    rows = np.arange(worlds)
    g = TaskGroup(task, rows, engine, seed, policy=policy, mask_objects=mask)
    t0 = time.perf_counter()
    sim, c = g.start()
    buf = g.new_buffer(c, sim, 2)
    key = jax.random.PRNGKey(seed)
    steps_plan = task.forward + (task.reverse if reverse else ())
    n_fwd = len(task.forward)
    n_ctx = policy.cfg.n_demos if policy is not None else 1
    ok = np.zeros((worlds, len(steps_plan)), bool)
    demos, trace, anchors = [], [], None
    fwd, chunk = None, 0
    for si, sub in enumerate(steps_plan):
        if si == n_fwd:   # the forward is over: judge it before the reverse moves anything
            fwd = _plan_ok(task, g, task.forward, ok[:, :n_fwd], c, sim)
        ids = tuple(pick_demo(lib, task, sub, demo_index + i) for i in range(n_ctx))
        demos.append(ids[0])
        start = SubtaskStart(subtask=sub, demo_ids=ids, max_steps=None if max_calls is None else max_calls * H)
        c, begun = g.begin_subtasks(c, rows, [start] * worlds, lib)
        if begun.dest_id[0] == 0 and anchors is not None:   # back to initial: the object's plan-start cloud
            pts, pok = anchors
            c = copy_rows(c, rows, anchor_pts=pts[begun.obj_id[0] - 1], anchor_ok=pok[begun.obj_id[0] - 1])
        while bool(np.asarray(c.active).any()):
            c, sim, buf = g.tick(c, sim, buf, chunk, jax.random.fold_in(key, chunk))
            if anchors is None:   # the first tick's cloud is the plan start's (recorded at its start)
                per_obj = [episode_buffer.object_points(buf, np.full(worlds, chunk), np.full(worlds, k), PD)
                           for k in range(1, g.k + 1)]
                anchors = (jnp.stack([p for p, _ in per_obj]), jnp.stack([o for _, o in per_obj]))
            if record:   # a copy: on the cpu engine the slot is a view into the ring buffer, rewritten 2 ticks on
                slot = jax.tree.map(lambda a: np.array(a[:, chunk % a.shape[1]], copy=True), buf)
                trace += [(si, slot.sd[:, j], slot.target[:, j], slot.grip[:, j]) for j in range(H)]
            chunk += 1
        ok[:, si] = np.asarray(c.hold) >= predicates.HOLD_STEPS
        c = c.replace(ended=jnp.zeros_like(c.ended))
    if reverse:
        rev = _plan_ok(task, g, task.reverse, ok[:, n_fwd:], c, sim)
    else:
        fwd, rev = _plan_ok(task, g, task.forward, ok, c, sim), None
    return EvalResult(task=task.id, executor=g.executor.name, mask=mask, seed=seed,
                      forward=fwd, subtasks=ok[:, :n_fwd], demos=demos, wall_s=time.perf_counter() - t0, trace=trace,
                      reverse=rev, reverse_subtasks=ok[:, n_fwd:] if reverse else None)


def _plan_ok(task: TaskSpec, g: TaskGroup, plan: tuple[Subtask, ...], sub_ok: np.ndarray, c, sim) -> np.ndarray:
    """[W] bool: every subtask of `plan` held, its final goals hold now (against the plan-start
    read-out), and the world is finite."""
    final = np.asarray(predicates.plan_holds(task, g.info, plan, c.ro, c.init_ro))
    return sub_ok.all(1) & final & np.asarray(g.engine.is_finite(sim))
