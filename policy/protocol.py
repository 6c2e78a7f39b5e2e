"""The Executor protocol: the one interface the factory tick and closed-loop evaluation call.

An executor turns a subtask's retrieved demos and the current observation into H end-effector
targets per world. Every executor is a set of pure functions over a per-world state pytree (W
worlds, [W, ...] leaves), jittable inside the tick; only `context` and `set_context` run on the host:

    ex = protocol.make("retarget", horizon=8)          # or "gnn" (policy=GNNPolicy.from_weights())
    state = ex.init(W)                                 # nothing begun
    row = ex.context(library, demo_ids, task, subtask) # host: one world's context for a new subtask (cached)
    state = ex.set_context(state, {w: row, ...})       # only those worlds' rows travel to the device
    state = ex.begin(ex.params, state, mask, obs)      # the worlds in mask [W] begin (only their rows work)
    state, targets, grip, done = ex.act(ex.params, state, obs, running, key)

`targets` [W, H, 4, 4] are world-frame TCP poses (m), `grip` [W, H] gripper commands (1 open, 0
closed, continuous in between), `done` [W] the executor's own end of the subtask. Worlds not in
`running` [W] keep their state. `params` is a pytree passed to begin/act as a jit argument (the
policy's weights; None for retargeting), so compiled graphs do not embed them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import jax


ANCHOR_POINTS = 128
"""A = the points of ExecObs.anchor_pts (an object's cloud at plan start): what the factory's carry
holds per world, and what the retargeting executor reads per reference object."""


@dataclasses.dataclass(frozen=True)
class ExecObs:
    """What an executor sees at the start of a chunk, W worlds (world frame, metres).

    points [W, P, 3], object_id [W, P] int32, valid [W, P] bool: the segmented cloud masked to the
      subtask's relevant objects (object ids 1..K; -1 marks whole-scene points in the masking ablation);
    ee [W, 4, 4]: TCP poses; grip [W]: the gripper command now (1 open);
    obj_id, dest_id [W] int32: the subtask's object and destination (0 = back to its initial place);
    anchor_pts [W, A, 3], anchor_ok [W, A]: the object's cloud at plan start, the destination where
      dest_id is 0 (A = ANCHOR_POINTS).
    """

    points: jax.Array
    object_id: jax.Array
    valid: jax.Array
    ee: jax.Array
    grip: jax.Array
    obj_id: jax.Array
    dest_id: jax.Array
    anchor_pts: jax.Array
    anchor_ok: jax.Array


jax.tree_util.register_dataclass(ExecObs, data_fields=[f.name for f in dataclasses.fields(ExecObs)], meta_fields=[])


class Executor(Protocol):
    """See the module docstring."""

    name: str
    horizon: int
    params: Any

    def init(self, num_worlds: int) -> Any: ...

    def context(self, library, demo_ids: tuple[str, ...], task, subtask, *, mask: bool = True) -> Any:
        """One world's context row for a subtask: the executor's own frozen dataclass of numpy arrays
        (retarget_executor.RetargetRow, executor.GnnContextRow), which only `set_context` reads."""

    def set_context(self, state: Any, rows: dict[int, Any]) -> Any: ...

    def begin(self, params: Any, state: Any, mask: jax.Array, obs: ExecObs) -> Any: ...

    def act(self, params: Any, state: Any, obs: ExecObs, running: jax.Array,
            key: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]: ...


NAMES = ("retarget", "gnn")


def make(name: str, *, horizon: int = 8, policy=None, adapt: bool = False) -> Executor:
    """The executor `name` (NAMES): "retarget" (adapt: cross-shape settings per subtask, for scene
    groups) or "gnn" (policy: a policy.executor.GNNPolicy with its weights)."""
    if name == "retarget":
        from radar_mjx.policy.retarget_executor import RetargetExecutor

        return RetargetExecutor(horizon=horizon, adapt=adapt)
    if name == "gnn":
        from radar_mjx.policy.executor import GNNExecutor

        if policy is None:
            raise ValueError("the gnn executor needs a policy (policy.executor.GNNPolicy.from_weights())")
        if policy.cfg.horizon != horizon:
            raise ValueError(f"the GNN policy's horizon is {policy.cfg.horizon}; the caller's chunk is H = {horizon}")
        return GNNExecutor(policy)
    raise ValueError(f"unknown executor {name!r}; known: {', '.join(NAMES)}")
