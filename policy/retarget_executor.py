"""The retargeting executor behind the Executor protocol (policy/protocol.py).

A subtask's context is ONE library demo (the best-ranked of `demo_ids`), reduced to L waypoints
with the clouds of its reference objects (datasets.library.demo_waypoints); `begin` registers
it to the current clouds, `act` follows it (policy/retarget.py). Scene-file groups whose objects
may have shapes no demo was recorded on build it with `adapt=True`: each context then also
carries the subtask's cross-shape settings (policy/cross_shape.py, retarget.Adapt).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.datasets.library import demo_waypoints
from radar_mjx.envs import scene as scene_lib
from radar_mjx.policy import cross_shape
from radar_mjx.policy.protocol import ANCHOR_POINTS, ExecObs
from radar_mjx.policy.retarget import (Adapt, DemoContext, RetargetState, _select_cloud, _world_begin, batched_act,
                                       batched_begin, demo_refs)
from radar_mjx.policy.rows import set_rows

L = 16                     # demo waypoints
PD = ANCHOR_POINTS         # demo / observed points per reference object (the anchor cloud's size)


@functools.lru_cache(maxsize=None)
def _blank(n: int) -> tuple[DemoContext, RetargetState]:
    """One idle world's empty demo context (n points per object) and its begun run state, [1, ...]
    leaves. Jitted, once per process: run eagerly (op by op, vmapped over W) the registration took
    seconds for every task group the factory or evaluation made."""
    ctx = DemoContext(T=jnp.tile(jnp.eye(4), (1, L, 1, 1)), grip=jnp.ones((1, L)),
                      t=jnp.arange(L, dtype=jnp.float32)[None], ref=jnp.zeros((1, L), jnp.int32),
                      reest=jnp.zeros((1, L), bool), obj_pts=jnp.zeros((1, L, n, 3)),
                      obj_ok=jnp.zeros((1, L, n), bool), dest_pts=jnp.zeros((1, L, n, 3)),
                      dest_ok=jnp.zeros((1, L, n), bool))
    run = jax.jit(jax.vmap(_world_begin))(ctx, jnp.eye(4)[None], ctx.obj_pts[:, 0], ctx.obj_ok[:, 0],
                                          ctx.dest_pts[:, 0], ctx.dest_ok[:, 0])
    return ctx, run


@dataclasses.dataclass(frozen=True)
class RetargetRow:
    """One world's context row for a subtask (numpy, the [W] axis dropped): ctx DemoContext [L, ...]
    of its demo; adapt: its cross-shape settings (None for executors built without adapt)."""

    ctx: DemoContext
    adapt: Adapt | None = None


@dataclasses.dataclass(frozen=True)
class RetargetRun:
    """Per-world state of the retargeting executor, W worlds: ctx DemoContext [W, L, ...] (the demo
    of the subtask set last, registered at its begin), run RetargetState [W] (the subtask in
    progress), adapt Adapt [W] (cross-shape settings; None for executors built without adapt)."""

    ctx: DemoContext
    run: RetargetState
    adapt: Adapt | None = None


jax.tree_util.register_dataclass(RetargetRun, data_fields=["ctx", "run", "adapt"], meta_fields=[])


class RetargetExecutor:
    """Demo retargeting for W worlds (Executor protocol; see policy/protocol.py)."""

    name = "retarget"
    params = None

    def __init__(self, horizon: int = 8, ctrl_dt: float = scene_lib.CTRL_DT_S, points_per_object: int = PD,
                 adapt: bool = False):
        self.horizon = horizon
        self.dt = ctrl_dt
        self.n = points_per_object
        self.adapt = adapt
        self._rows: dict[tuple, dict] = {}
        self._geometry: dict[str, cross_shape.DemoGeometry] = {}

    # host ----------------------------------------------------------------------------------
    def init(self, num_worlds: int) -> RetargetRun:
        """W idle worlds: an empty demo context and the run state `begin` gives it (every world's is
        the same, computed once for one world and broadcast)."""
        w = num_worlds
        ctx1, run1 = _blank(self.n)
        ctx, run = (jax.tree.map(lambda a: jnp.broadcast_to(a, (w,) + a.shape[1:]), t) for t in (ctx1, run1))
        return RetargetRun(ctx=ctx, run=run, adapt=Adapt.none(w) if self.adapt else None)

    def context(self, library, demo_ids, task, subtask, *, mask: bool = True) -> RetargetRow:
        """One world's context: the first of `demo_ids` as a DemoContext row (numpy, cached per
        demo), and with adapt its cross-shape settings for (task, subtask). mask=False (the masking
        ablation): the demo's whole-scene cloud is the reference of both object and destination."""
        demo_id = demo_ids[0]
        key = (demo_id, mask)
        if key not in self._rows:
            ep = library.episode(demo_id)
            wp = demo_waypoints(ep, L=L, points_per_object=self.n)
            if not mask:
                near = np.abs(ep.points_step[None, :] - wp.step[:, None]).argmin(1)
                pts, ok = ep.points[near].astype(np.float32), ep.point_ids[near] > 0
                sel = np.linspace(0, pts.shape[1] - 1, self.n).astype(int)
                wp = dataclasses.replace(wp, obj_pts=pts[:, sel], obj_ok=ok[:, sel], dest_pts=pts[:, sel],
                                         dest_ok=ok[:, sel])
            ref, reest = demo_refs(ep.meta["subtask"]["skill"], wp.grip, wp.T[:, :3, 3])
            self._rows[key] = RetargetRow(ctx=DemoContext(
                T=wp.T.astype(np.float32), grip=wp.grip.astype(np.float32), t=wp.t.astype(np.float32),
                ref=ref, reest=reest, obj_pts=wp.obj_pts, obj_ok=wp.obj_ok, dest_pts=wp.dest_pts,
                dest_ok=wp.dest_ok))
        row = self._rows[key]
        if self.adapt:
            if demo_id not in self._geometry:
                self._geometry[demo_id] = cross_shape.demo_geometry(library.episode(demo_id), library.path(demo_id))
            row = dataclasses.replace(row, adapt=Adapt(**cross_shape.adapt_row(task, subtask, self._geometry[demo_id])))
        return row

    def set_context(self, state: RetargetRun, rows: dict[int, RetargetRow]) -> RetargetRun:
        ctx = set_rows(state.ctx, {w: r.ctx for w, r in rows.items()})
        adapt = state.adapt
        if self.adapt:
            adapt = set_rows(adapt, {w: r.adapt for w, r in rows.items()})
        return dataclasses.replace(state, ctx=ctx, adapt=adapt)

    # device --------------------------------------------------------------------------------
    def _clouds(self, obs: ExecObs):
        """Object and destination clouds [W, n, 3] (+ ok [W, n]) of the observation; the anchor is the
        destination where dest_id is 0 (back to the initial place)."""
        sel = jax.vmap(lambda p, i, v, o: _select_cloud(p, i, v, o, self.n))
        co, co_ok = sel(obs.points, obs.object_id, obs.valid, obs.obj_id)
        cd, cd_ok = sel(obs.points, obs.object_id, obs.valid, obs.dest_id)
        use = (obs.dest_id == 0)[:, None]
        cd = jnp.where(use[..., None], obs.anchor_pts[:, :self.n], cd)
        cd_ok = jnp.where(use, obs.anchor_ok[:, :self.n], cd_ok)
        return co, co_ok, cd, cd_ok

    def begin(self, params, state: RetargetRun, mask: jax.Array, obs: ExecObs) -> RetargetRun:
        run = batched_begin(mask, state.run, state.ctx, obs.ee, *self._clouds(obs), state.adapt)
        return dataclasses.replace(state, run=run)

    def act(self, params, state: RetargetRun, obs: ExecObs, running: jax.Array, key: jax.Array):
        new, targets, grip, done = batched_act(state.run, obs.ee, *self._clouds(obs), horizon=self.horizon,
                                               dt=self.dt, adapt=state.adapt)
        run = jax.tree.map(lambda a, b: jnp.where(running.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, state.run)
        return dataclasses.replace(state, run=run), targets, grip, done
