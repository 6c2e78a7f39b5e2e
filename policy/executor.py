"""The graph-diffusion executor: the IP-S policy behind the Executor protocol (policy/protocol.py).

    policy = GNNPolicy.from_weights()                # shipped weights (policy/assets/ip_s.npz) + sampler settings
    ex = GNNExecutor(policy)                         # or protocol.make("gnn", policy=policy)
    state = ex.init(W)
    state = ex.set_context(state, {w: ex.context(library, demo_ids, task, subtask), ...})
    state = ex.begin(ex.params, state, mask, obs)    # re-encodes the contexts of the worlds in mask only
    state, targets, grip, done = ex.act(ex.params, state, obs, running, key)

A subtask's context is cfg.n_demos library demos of its skill (policy/context.py, exactly as
training builds them): points [N, L, P, 3] world frame, valid [N, L, P], poses [N, L, 4, 4] world
EE (tcp) poses, grips [N, L] (+1 open, -1 closed, continuous), mask [N]. The observation's cloud
(masked to the relevant objects, the object's start cloud added where the destination is its
initial place) goes to the EE frame (`geometry.to_frame`, the same call as the pseudo-demo
generator); the frozen encoder and sigma/phi run once on the current block, and the K denoising
steps (a `lax.scan`) rerun only sigma on the T action blocks and psi.

Outputs: EE targets [W, H, 4, 4] (world; T_WE @ T_EA[j], each <= 1 cm / 3 deg from the previous),
gripper commands [W, H] in [0, 1] (`context.grip_cmd` of the policy's continuous grip), done [W].

Grip settle and done (`settle_and_done`): the training data holds a grip toggle only 1-2 steps
(a longer hold is invisible to the policy: nothing in its input says where in the hold it is),
so the executor waits for the fingers itself. A chunk whose grip toggles is cut at the toggle
(its later steps hold the toggle pose with the new grip) and starts a settle of `settle_steps`
control steps (the expert's ~0.5 s); settling chunks hold that pose and grip without asking the
policy. done needs `done_chunks` consecutive still chunks (every target within `done_trans_m` /
`done_rot_deg` of the current pose, grip unchanged: what the final-pose padding of the training
targets teaches at the end of a demo) outside a settle; a settle or a toggle restarts the count.

The pure one-world functions `context_cache(params, ctx, cfg)` and `act_world(params, cache, obs,
key, cfg, ...)` are what the executor vmaps; `recache_rows` re-encodes only the worlds that begin.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import checkpoint, context as gnn_context, diffusion, geometry as geo, model
from radar_mjx.policy.config import IPConfig
from radar_mjx.policy.rows import set_rows, update_rows

DEFAULT_WEIGHTS = Path(__file__).parent / "assets" / "ip_s.npz"


def _ctx_dict(ctx) -> dict:
    if isinstance(ctx, dict):
        ctx = gnn_context.DemoSet(points=ctx["points"], object_id=ctx.get("object_id"), poses=ctx["poses"],
                                  grips=ctx["grips"], mask=ctx.get("mask"), valid=ctx.get("valid"))
    valid = ctx.valid if ctx.valid is not None else (jnp.asarray(ctx.object_id) > 0)
    mask = ctx.mask if ctx.mask is not None else jnp.ones(jnp.shape(ctx.grips)[:-1], bool)
    return {"points": jnp.asarray(ctx.points, jnp.float32), "valid": jnp.asarray(valid, bool),
            "poses": jnp.asarray(ctx.poses, jnp.float32), "grips": jnp.asarray(ctx.grips, jnp.float32),
            "mask": jnp.asarray(mask, bool)}


def context_cache(params: dict, ctx: dict, cfg: IPConfig) -> dict:
    """One world's per-episode cache from a world-frame context dict (points [N, L, P, 3], valid,
    poses, grips [N, L], mask [N]): demo clouds to their EE frames, then `model.encode_context`."""
    demo = {"points": geo.to_frame(ctx["points"], ctx["poses"]), "valid": ctx["valid"], "T": ctx["poses"],
            "g": ctx["grips"], "mask": ctx["mask"]}
    return model.encode_context(params, demo, cfg)


def act_world(params: dict, cache: dict, obs: dict, key: jax.Array, cfg: IPConfig, *, num_steps: int = 4,
              mode: str = diffusion.SAMPLERS[diffusion.DEFAULT_SAMPLER][0],
              spacing: str = diffusion.SAMPLERS[diffusion.DEFAULT_SAMPLER][1], horizon: int | None = None,
              done_trans_m: float = 0.005, done_rot_deg: float = 2.0):
    """One world: (EE targets [H, 4, 4] world, grip [H], still []) from obs (points [P, 3] world,
    valid [P], ee_pose [4, 4], grip []); still: every target within done_trans_m / done_rot_deg
    of the current pose and the grip unchanged (`settle_and_done` turns it into done)."""
    T_WE = obs["ee_pose"]
    cur = {"points": geo.to_frame(obs["points"], T_WE), "valid": obs["valid"], "g": obs["grip"]}
    state = model.encode_current(params, cache, cur, cfg)
    T_EA, g = model.sample_actions(params, state, key, cfg, num_steps=num_steps, mode=mode, spacing=spacing)
    H = horizon or cfg.horizon
    T_EA, g = T_EA[:H], g[:H]
    still = (jnp.max(jnp.linalg.norm(T_EA[:, :3, 3], axis=-1)) < done_trans_m) & (
        jnp.max(geo.rot_angle(T_EA[:, :3, :3])) < jnp.deg2rad(done_rot_deg))
    same_grip = jnp.all(jnp.abs(g - obs["grip"]) < 0.25)   # continuous grips: unchanged within 0.25
    return T_WE @ T_EA, g, still & same_grip


def recache_rows(params: dict, ctx: dict, begin: jax.Array, cache: dict, cfg: IPConfig, *, rows: int = 8) -> dict:
    """Per-world context caches [W, ...] re-encoded only for the worlds that begin a subtask.

    ctx: world-frame contexts with a world axis (points [W, N, L, P, 3], valid, poses, grips,
    mask); begin [W] bool; cache: the current caches (`context_cache` vmapped, [W, ...]).
    Returns caches where rows with begin are `context_cache(params, ctx[w])` and the others are
    `cache[w]` bit for bit; `rows` contexts are encoded at a time (policy.rows.update_rows), so a
    tick where 3 of 4096 worlds begin encodes 8 contexts, not 4096, and a tick where none does
    encodes nothing. Pure and jittable (inside the factory tick)."""
    return update_rows(lambda c: context_cache(params, c, cfg), begin, (ctx,), cache, rows=rows)


def cast_params(params: dict, compute_dtype: str) -> dict:
    """Params for inference: float leaves in bfloat16 when compute_dtype is bfloat16."""
    if compute_dtype != "bfloat16":
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params)
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.bfloat16), params)


TOGGLE_PM = 0.5
"""A grip change larger than this (policy convention, +1 open .. -1 closed) is a toggle: open <->
closed or hook (-0.6), not closed <-> hook (0.4) nor the sampler's jitter."""


def settle_and_done(targets: jax.Array, grip: jax.Array, still: jax.Array, prev_grip: jax.Array,
                    settle: jax.Array, count: jax.Array, hold_T: jax.Array, *, settle_steps: int,
                    done_chunks: int):
    """The executor's grip settle and done rule for one chunk, W worlds (pure, jittable).

    targets [W, H, 4, 4] world EE targets and grip [W, H] (policy convention) of the policy's
    chunk, still [W] (the chunk stays still, grip unchanged), prev_grip [W] (the grip before the
    chunk), settle [W] int32 control steps of settle left, count [W] int32 consecutive still
    chunks so far, hold_T [W, 4, 4] the pose a settle holds.
    Returns (targets, grip, settle, count, hold_T, done [W]): a settling world holds hold_T with
    prev_grip and counts its settle down by H; a chunk that toggles (|grip change| > TOGGLE_PM)
    is cut at its first toggle step j (steps j.. hold targets[j] with grip[j]) and starts a
    settle of settle_steps - (H - j) steps; done = done_chunks consecutive still chunks outside
    settles and toggles."""
    W, H = grip.shape
    settling = settle > 0
    prev = jnp.concatenate([prev_grip[:, None], grip[:, :-1]], 1)
    tog = jnp.abs(grip - prev) > TOGGLE_PM                                       # [W, H]
    toggles = jnp.any(tog, 1) & ~settling
    j = jnp.argmax(tog, 1)
    T_j = jnp.take_along_axis(targets, j[:, None, None, None], 1)[:, 0]          # [W, 4, 4]
    g_j = jnp.take_along_axis(grip, j[:, None], 1)[:, 0]
    cut = toggles[:, None] & (jnp.arange(H)[None] >= j[:, None])
    targets = jnp.where(cut[..., None, None], T_j[:, None], targets)
    grip = jnp.where(cut, g_j[:, None], grip)
    targets = jnp.where(settling[:, None, None, None], hold_T[:, None], targets)
    grip = jnp.where(settling[:, None], prev_grip[:, None], grip)
    settle = jnp.where(settling, jnp.maximum(settle - H, 0),
                       jnp.where(toggles, jnp.maximum(settle_steps - (H - j), 0), 0)).astype(jnp.int32)
    hold_T = jnp.where(toggles[:, None, None], T_j, hold_T)
    count = jnp.where(settling | toggles, 0, jnp.where(still, count + 1, 0)).astype(jnp.int32)
    return targets, grip, settle, count, hold_T, count >= done_chunks


@dataclasses.dataclass
class GNNPolicy:
    """The IP-S policy for inference: weights (cast to cfg.compute_dtype), config, sampler settings
    (default diffusion.DEFAULT_SAMPLER: x0 jumps at the trailing timesteps) and the executor's
    settle / done rule
    (`settle_and_done`: settle_steps control steps after a grip toggle, done_chunks still chunks)."""

    params: dict
    cfg: IPConfig
    num_steps: int = 4
    mode: str = diffusion.SAMPLERS[diffusion.DEFAULT_SAMPLER][0]
    spacing: str = diffusion.SAMPLERS[diffusion.DEFAULT_SAMPLER][1]
    horizon: int | None = None
    done_trans_m: float = 0.005
    done_rot_deg: float = 2.0
    settle_steps: int = 25
    done_chunks: int = 2

    def __post_init__(self):
        if self.settle_steps < 0 or self.done_chunks < 1:
            raise ValueError(f"GNNPolicy needs settle_steps >= 0 and done_chunks >= 1, got {self.settle_steps}, "
                             f"{self.done_chunks}")
        self.params = cast_params(self.params, self.cfg.compute_dtype)

    @classmethod
    def from_weights(cls, path: str | Path | None = None, *, compute_dtype: str = "float32", **kw) -> "GNNPolicy":
        """Load shipped weights (default policy/assets/ip_s.npz)."""
        path = Path(path) if path else DEFAULT_WEIGHTS
        if not path.exists():
            raise FileNotFoundError(f"no policy weights at {path}; train them with `python -m "
                                    "radar_mjx.policy.train` or pass params")
        params, cfg_d, _ = checkpoint.load_weights(path)
        cfg = checkpoint.config_from_dict(IPConfig, {**cfg_d, "compute_dtype": compute_dtype})
        return cls(params=params, cfg=cfg, **kw)

    def act_world(self, params: dict, cache: dict, obs: dict, key: jax.Array):
        """`act_world` with this policy's config and sampler settings."""
        return act_world(params, cache, obs, key, self.cfg, num_steps=self.num_steps, mode=self.mode,
                         spacing=self.spacing, horizon=self.horizon, done_trans_m=self.done_trans_m,
                         done_rot_deg=self.done_rot_deg)


@dataclasses.dataclass(frozen=True)
class GnnContextRow:
    """One world's context row for a subtask (numpy, no world axis): points [N, L, P, 3] world
    frame, valid [N, L, P], poses [N, L, 4, 4], grips [N, L], mask [N] (GnnRun.ctx's fields)."""

    points: np.ndarray
    valid: np.ndarray
    poses: np.ndarray
    grips: np.ndarray
    mask: np.ndarray

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclasses.dataclass(frozen=True)
class GnnRun:
    """Per-world state of the graph-diffusion executor, W worlds: ctx {points [W, N, L, P, 3], valid
    [W, N, L, P], poses [W, N, L, 4, 4], grips [W, N, L], mask [W, N]} (the contexts set last, world
    frame), cache (their encodings, `context_cache` per world), grip [W] (the gripper as the policy
    last commanded it: +1 open, -1 closed, continuous), settle [W] int32 (control steps of grip
    settle left), still [W] int32 (consecutive still chunks), hold_T [W, 4, 4] (the pose a settle
    holds, world frame); see `settle_and_done`."""

    ctx: dict
    cache: Any
    grip: jax.Array
    settle: jax.Array
    still: jax.Array
    hold_T: jax.Array


jax.tree_util.register_dataclass(GnnRun, data_fields=["ctx", "cache", "grip", "settle", "still", "hold_T"],
                                 meta_fields=[])


class GNNExecutor:
    """Graph-diffusion executor for W worlds (Executor protocol; see the module docstring)."""

    name = "gnn"

    def __init__(self, policy: GNNPolicy, *, rows: int = 16):
        self.policy = policy
        self.cfg = policy.cfg
        self.params = policy.params
        self.horizon = policy.horizon or policy.cfg.horizon
        self.rows = rows
        self._rows: dict[tuple, dict] = {}
        self._encode = jax.jit(lambda p, cx: jax.vmap(lambda x: context_cache(p, x, policy.cfg))(cx))

    def init(self, num_worlds: int) -> GnnRun:
        g, w = self.cfg, num_worlds
        N, L, P = g.n_demos, g.n_waypoints, g.n_points
        ctx = {"points": jnp.zeros((w, N, L, P, 3)), "valid": jnp.zeros((w, N, L, P), bool),
               "poses": jnp.tile(jnp.eye(4), (w, N, L, 1, 1)), "grips": jnp.ones((w, N, L)),
               "mask": jnp.ones((w, N), bool)}
        return GnnRun(ctx=ctx, cache=self._encode(self.params, ctx), grip=jnp.ones(w), settle=jnp.zeros(w, jnp.int32),
                      still=jnp.zeros(w, jnp.int32), hold_T=jnp.tile(jnp.eye(4), (w, 1, 1)))

    def context(self, library, demo_ids, task, subtask, *, mask: bool = True) -> GnnContextRow:
        """One world's context: the first cfg.n_demos of `demo_ids` (numpy, cached per ids).
        mask=False (the masking ablation): the demos' clouds keep every object."""
        ids = tuple(dict.fromkeys(demo_ids[:self.cfg.n_demos]))
        key = (ids, mask, len(task.objects))
        if key not in self._rows:
            ctx = gnn_context.demo_context([library.episode(i) for i in ids], self.cfg,
                                           ids=None if mask else tuple(range(1, len(task.objects) + 1)))
            d = _ctx_dict(ctx)
            self._rows[key] = GnnContextRow(**{k: np.asarray(v) for k, v in d.items()})
        return self._rows[key]

    def set_context(self, state: GnnRun, rows: dict[int, GnnContextRow]) -> GnnRun:
        return dataclasses.replace(state, ctx=set_rows(state.ctx, {w: r.as_dict() for w, r in rows.items()}))

    def begin(self, params, state: GnnRun, mask: jax.Array, obs) -> GnnRun:
        cache = recache_rows(params, state.ctx, mask, state.cache, self.cfg, rows=self.rows)
        grip = jnp.where(mask, gnn_context.grip_pm(jnp.asarray(obs.grip)), state.grip)   # hook grip kept
        zero = jnp.zeros_like(state.settle)
        return dataclasses.replace(state, cache=cache, grip=grip, settle=jnp.where(mask, zero, state.settle),
                                   still=jnp.where(mask, zero, state.still),
                                   hold_T=jnp.where(mask[:, None, None], obs.ee, state.hold_T))

    def act(self, params, state: GnnRun, obs, running: jax.Array, key: jax.Array):
        W = obs.points.shape[0]
        pts, ok = gnn_context.fit_points(obs.points, obs.valid & (obs.object_id != 0), self.cfg.n_points)
        pts, ok = gnn_context.add_anchor(pts, ok, obs.anchor_pts, obs.anchor_ok, obs.dest_id == 0)
        o = {"points": pts, "valid": ok, "ee_pose": obs.ee, "grip": state.grip}
        targets, g, still = jax.vmap(lambda c, ob, k: self.policy.act_world(params, c, ob, k))(
            state.cache, o, jax.random.split(key, W))
        pol = self.policy
        targets, g, settle, count, hold_T, done = settle_and_done(
            targets, g, still, state.grip, state.settle, state.still, state.hold_T, settle_steps=pol.settle_steps,
            done_chunks=pol.done_chunks)
        keep = lambda new, old: jnp.where(running.reshape(running.shape + (1,) * (new.ndim - 1)), new, old)  # noqa: E731
        state = dataclasses.replace(state, grip=keep(g[:, -1], state.grip), settle=keep(settle, state.settle),
                                    still=keep(count, state.still), hold_T=keep(hold_T, state.hold_T))
        return state, targets, gnn_context.grip_cmd(g), done & running
