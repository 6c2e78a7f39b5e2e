"""The factory's per-world state: the device `Carry` of one task group and the host `GroupState`.

`Carry` is the pytree the jitted tick takes and returns (a registered dataclass: array fields
are children, so it jits, vmaps and shards like a dict did); `GroupState` is the host's view of
one group between ticks (the carry, the physics, the FSM, the episode buffer and the recordings
in progress, records.py), which only routing's results change (`GroupState.apply`). `scatter_fields` updates a few worlds' rows of carry leaves on the
device, so host routing never copies a whole carry leaf to the host and back.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs.predicates import Readout
from radar_mjx.fsm import FsmState, Streaks, init_streaks
from radar_mjx.envs.rows import scatter_rows, write_batches
from radar_mjx.policy.protocol import ANCHOR_POINTS

PD = ANCHOR_POINTS   # points of a world's anchor cloud (the executor protocol's ExecObs.anchor_pts)


@dataclasses.dataclass(frozen=True)
class Carry:
    """Per-world device state of one task group, W worlds (K objects, ns sensors, PD = 128).

    Physics read-out and executor:
      sd [W, ns] sensordata after the last control step; ex: the executor's per-world state
      (policy/protocol.py: retarget_executor.RetargetRun or executor.GnnRun, [W, ...] leaves);
      q_cmd [W, 7] rad, grip [W] (1 = open): the commands now.
    Subtask progress ([W] unless noted):
      active (bool): the executor runs a subtask; begin (bool): it begins at the next chunk;
      exec_done (bool): the executor said done; ended (bool): the subtask ended (settled or
      timed out) and waits for its verdict; settle, hold, nsub (int32): control steps since
      exec_done, of the goal holding, since the subtask began; max_steps (int32): timeout;
      goal (int32): index into task.forward + task.reverse.
    Homing (a forward plan that starts away from home):
      homing [W] int32 control steps left; home_from [W, 7] rad; home_lift [W, 4, 4] lift target.
    Objects and attention:
      obj_id, dest_id [W] int32 (1-based object ids, dest 0 = back to initial); relevant [W, K]
      int32 ids of the cloud mask (0 = unused); anchor_pts [W, PD, 3] m, anchor_ok [W, PD] bool:
      the object's cloud at plan start (back-to-initial goals); init_ro: Readout [W, ...] at plan start.
    What the host round reads, made by the tick itself (so that reading it starts no device work):
      ro: Readout [W, ...] of sd; finite [W] bool: the physics state is finite (engine.is_finite).
    """

    sd: jax.Array
    ex: Any
    q_cmd: jax.Array
    grip: jax.Array
    active: jax.Array
    begin: jax.Array
    exec_done: jax.Array
    ended: jax.Array
    settle: jax.Array
    hold: jax.Array
    nsub: jax.Array
    max_steps: jax.Array
    goal: jax.Array
    homing: jax.Array
    home_from: jax.Array
    home_lift: jax.Array
    obj_id: jax.Array
    dest_id: jax.Array
    relevant: jax.Array
    anchor_pts: jax.Array
    anchor_ok: jax.Array
    init_ro: Readout
    ro: Readout
    finite: jax.Array

    def replace(self, **changes) -> "Carry":
        return dataclasses.replace(self, **changes)


jax.tree_util.register_dataclass(Carry, data_fields=[f.name for f in dataclasses.fields(Carry)], meta_fields=[])

NO_CHUNK = -1   # GroupState.fwd_start_chunk of a world with no forward plan


@dataclasses.dataclass(frozen=True)
class GroupStatic:
    """What routing needs of a task group that never changes: task_id (the group's task, or a
    scene's base spec), object_names (1-based object id k is object_names[k - 1]), plan_steps
    (the goals the hold counter evaluates: task.forward + task.reverse, or a scene's goal table),
    mask_objects (False: the masking ablation, every object is relevant)."""

    task_id: str
    object_names: tuple[str, ...]
    plan_steps: tuple
    mask_objects: bool = True


@dataclasses.dataclass
class GroupState:
    """Host state of one task group between ticks (W worlds).

    c: the device Carry; sim: the engine's physics state; fsm: FsmState [W] and streaks: fsm.Streaks
    [W] (on the host's CPU device); buf: the episode buffer (episode_buffer.Chunks [W, C, ...]: the
    last C ticks' records and physics states, on the device for `mjx`); chunk: ticks dispatched so
    far (the next one writes slot chunk % C). seen, seen_sim: the carry and physics the host round
    reads, of the last tick (lag 0) or of the one before it (lag 1: the loop dispatches the next
    tick before routing the last; the worlds an event names are idle in the tick in flight).
    static: GroupStatic. The host book, updated only by `apply` (routing's results): pending [W]:
    the recording in progress (records.Pending or None); fwd_done: world -> records.Parked, a
    finished forward waiting for its reverse; fwd_start_chunk [W] int64: the chunk its forward plan
    started at (anchor clouds; NO_CHUNK where none); plans [W]: the world's plan (or None). fwd_ok,
    rev_ok: outcomes of finished forwards / reverses; init_image: world -> camera image at plan
    start (VQA).
    """

    c: Carry
    sim: Any
    fsm: FsmState
    static: GroupStatic
    streaks: Streaks | None = None
    pending: list = dataclasses.field(default_factory=list)
    plans: list = dataclasses.field(default_factory=list)
    buf: Any = None
    chunk: int = 0
    lag: int = 0
    seen: Carry | None = None
    seen_sim: Any = None
    fwd_done: dict = dataclasses.field(default_factory=dict)
    fwd_start_chunk: np.ndarray | None = None
    fwd_ok: list = dataclasses.field(default_factory=list)
    rev_ok: list = dataclasses.field(default_factory=list)
    init_image: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        w = len(self.fsm.phase)
        self.pending = self.pending or [None] * w
        self.plans = self.plans or [None] * w
        if self.streaks is None:
            self.streaks = jax.device_put(init_streaks(w), jax.devices("cpu")[0])   # beside the FSM
        if self.fwd_start_chunk is None:
            self.fwd_start_chunk = np.full(w, NO_CHUNK, np.int64)

    @property
    def capacity(self) -> int:
        """Chunks of the episode buffer a recording can span (with lag 1, one slot holds the tick in flight)."""
        return self.buf.sd.shape[1] - self.lag

    @property
    def routed_chunk(self) -> int:
        """Ticks the host round has seen: a recording that ends in this round ends before this chunk."""
        return self.chunk - self.lag

    def apply(self, r) -> None:
        """Take a routing.RouteResult's new FSM arrays and book updates (world -> value; None clears)."""
        self.fsm, self.streaks = r.fsm, r.streaks
        for wi, p in r.pending.items():
            self.pending[wi] = p
        for wi, p in r.parked.items():
            if p is None:
                self.fwd_done.pop(wi, None)
            else:
                self.fwd_done[wi] = p
        for wi, plan in r.plans.items():
            self.plans[wi] = plan
        for wi, ch in r.forward_start.items():
            self.fwd_start_chunk[wi] = ch

    def forward_start_held(self, wi: int) -> bool:
        """Whether world wi's forward plan has a start chunk the episode buffer still holds."""
        c0 = int(self.fwd_start_chunk[wi])
        return c0 != NO_CHUNK and 1 <= self.chunk - c0 <= self.capacity   # written, and not yet overwritten


@jax.jit
def where_worlds(mask: jax.Array, new, old):
    """Per world: `new` where mask [W] is set, else `old` (pytrees of [W, ...] leaves; one jitted call)."""
    return jax.tree.map(lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


@jax.jit
def _copy_fields(leaves: dict, dst: jax.Array, sources: dict) -> dict:
    src = jnp.minimum(dst, sources[next(iter(sources))].shape[0] - 1)   # a padding entry reads a row it drops
    return {k: leaves[k].at[dst].set(sources[k][src].astype(leaves[k].dtype), mode="drop") for k in leaves}


def scatter_leaves(leaves: dict, idx: np.ndarray, vals: dict) -> dict:
    """{name: leaf [W, ...]} with rows idx [n] of each leaf set to vals[name] [n, ...] (numpy, cast to the
    leaf's dtype; envs.rows.scatter_rows: one compiled shape per field set for the whole run, whatever n
    is). Values computed on the device go through `copy_rows`."""
    return scatter_rows({k: leaves[k] for k in vals}, idx, vals)


def scatter_fields(c: Carry, idx: np.ndarray, **vals: np.ndarray) -> Carry:
    """c with rows idx [n] of the named [W, ...] fields set to vals [n, ...] (numpy; scatter_leaves on the device)."""
    return c.replace(**scatter_leaves({k: getattr(c, k) for k in vals}, idx, vals))


def copy_leaves(leaves: dict, idx: np.ndarray, sources: dict) -> dict:
    """{name: leaf [W, ...]} with rows idx [n] of each leaf taken from the same rows of sources[name]
    [W, ...] (device arrays computed for every world, e.g. inside a jitted function): nothing travels to
    the host, and the shapes are fixed (write_batches), so it compiles once per field set."""
    idx = np.asarray(idx)
    out = {k: leaves[k] for k in sources}
    for _, dst in write_batches(idx, next(iter(out.values())).shape[0]):
        out = _copy_fields(out, jnp.asarray(dst), sources)
    return out


def copy_rows(c: Carry, idx: np.ndarray, **sources: jax.Array) -> Carry:
    """c with rows idx [n] of the named [W, ...] fields taken from sources [W, ...] (copy_leaves)."""
    return c.replace(**copy_leaves({k: getattr(c, k) for k in sources}, idx, sources))
