"""The GNN executor: the Executor contract on top of the IP-S policy, vmapped and jitted over worlds.

    ex = GNNExecutor.from_weights()                 # shipped weights (policy/assets/ip_s.npz)
    ex.begin(demo_context, worlds=W)                # per episode: caches the demo encodings
    targets, grip, done = ex.act(obs, key)          # every H control steps

Inputs (world frame, metres; grips +1 = open, -1 = closed):
  DemoContext: points [N, L, P, 3] (or [W, N, L, P, 3] per world), object_id [.., N, L, P] int
               (0 = masked out / padding; pass `valid` instead if you have it), poses [.., N, L, 4, 4]
               world EE (tcp) poses, grips [.., N, L], mask [.., N] bool (optional, default all).
               L waypoints per demo, chosen with `waypoints.select` as in training.
  Observation: points [W, P, 3] masked to the relevant objects, valid [W, P] bool, ee_pose
               [W, 4, 4], grip [W].
Outputs: EE targets [W, H, 4, 4] (world; T_WE @ T_EA[j], each <= 1 cm / 3 deg from the previous),
  gripper [W, H] in [-1, +1] (continuous: -0.6 is the hook grip; `context.grip_cmd` -> command), done [W] bool: the policy predicts staying still (every target
  within `done_trans_m` / `done_rot_deg` of the current pose, grip unchanged), which is what the
  final-pose padding of the training targets teaches at the end of a demo.

Per call, for each world: the current cloud goes to the EE frame (`geometry.to_frame`, the same
call as the pseudo-demo generator), the frozen encoder and sigma/phi run once on the current block,
and the K denoising steps (a `lax.scan`) rerun only sigma on the T action blocks and psi.

For use inside a jitted control loop, the pure functions `context_cache(params, ctx, cfg)` and
`act_world(params, cache, obs, key, cfg, ...)` are one-world versions; vmap them over worlds.
`recache_rows(params, ctx, begin, cache, cfg)` re-encodes only the worlds that begin (the
factory tick's context cache).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import checkpoint, geometry as geo, model
from radar_mjx.policy.config import IPConfig
from radar_mjx.policy.rows import update_rows

DEFAULT_WEIGHTS = Path(__file__).parent / "assets" / "ip_s.npz"


class DemoContext(NamedTuple):
    """Demo waypoints of one subtask (see the module docstring for shapes)."""

    points: jax.Array
    object_id: jax.Array | None
    poses: jax.Array
    grips: jax.Array
    mask: jax.Array | None = None
    valid: jax.Array | None = None


class Observation(NamedTuple):
    """Current observation of W worlds: points [W, P, 3], valid [W, P], ee_pose [W, 4, 4], grip [W]."""

    points: jax.Array
    valid: jax.Array
    ee_pose: jax.Array
    grip: jax.Array


def _ctx_dict(ctx) -> dict:
    if isinstance(ctx, dict):
        ctx = DemoContext(points=ctx["points"], object_id=ctx.get("object_id"), poses=ctx["poses"],
                          grips=ctx["grips"], mask=ctx.get("mask"), valid=ctx.get("valid"))
    valid = ctx.valid if ctx.valid is not None else (jnp.asarray(ctx.object_id) > 0)
    mask = ctx.mask if ctx.mask is not None else jnp.ones(jnp.shape(ctx.grips)[:-1], bool)
    return {"points": jnp.asarray(ctx.points, jnp.float32), "valid": jnp.asarray(valid, bool),
            "poses": jnp.asarray(ctx.poses, jnp.float32), "grips": jnp.asarray(ctx.grips, jnp.float32),
            "mask": jnp.asarray(mask, bool)}


def _obs_dict(obs) -> dict:
    if isinstance(obs, dict):
        obs = Observation(obs["points"], obs["valid"], obs["ee_pose"], obs["grip"])
    return {"points": jnp.asarray(obs.points, jnp.float32), "valid": jnp.asarray(obs.valid, bool),
            "ee_pose": jnp.asarray(obs.ee_pose, jnp.float32), "grip": jnp.asarray(obs.grip, jnp.float32)}


def context_cache(params: dict, ctx: dict, cfg: IPConfig) -> dict:
    """One world's per-episode cache from a world-frame context dict (points [N, L, P, 3], valid,
    poses, grips [N, L], mask [N]): demo clouds to their EE frames, then `model.encode_context`."""
    demo = {"points": geo.to_frame(ctx["points"], ctx["poses"]), "valid": ctx["valid"], "T": ctx["poses"],
            "g": ctx["grips"], "mask": ctx["mask"]}
    return model.encode_context(params, demo, cfg)


def act_world(params: dict, cache: dict, obs: dict, key: jax.Array, cfg: IPConfig, *, num_steps: int = 4,
              mode: str = "ddim", spacing: str = "leading", horizon: int | None = None,
              done_trans_m: float = 0.005, done_rot_deg: float = 2.0):
    """One world: (EE targets [H, 4, 4] world, grip [H], done []) from obs (points [P, 3] world,
    valid [P], ee_pose [4, 4], grip [])."""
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


@dataclasses.dataclass
class GNNExecutor:
    """Graph-diffusion executor for W worlds (Executor contract: `begin`, `act`)."""

    params: dict
    cfg: IPConfig
    num_steps: int = 4
    mode: str = "ddim"
    spacing: str = "leading"
    horizon: int | None = None
    done_trans_m: float = 0.005
    done_rot_deg: float = 2.0

    def __post_init__(self):
        self.params = cast_params(self.params, self.cfg.compute_dtype)
        cfg = self.cfg
        kw = dict(num_steps=self.num_steps, mode=self.mode, spacing=self.spacing, horizon=self.horizon,
                  done_trans_m=self.done_trans_m, done_rot_deg=self.done_rot_deg)
        self._begin = jax.jit(jax.vmap(lambda p, c: context_cache(p, c, cfg), in_axes=(None, 0)))
        self._act = jax.jit(jax.vmap(lambda p, c, o, k: act_world(p, c, o, k, cfg, **kw), in_axes=(None, 0, 0, 0)))
        self._merge = jax.jit(lambda m, new, old: jax.tree.map(
            lambda a, b: jnp.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old))
        self.cache = None
        self.worlds = 0

    @classmethod
    def from_weights(cls, path: str | Path | None = None, *, compute_dtype: str = "float32", **kw) -> "GNNExecutor":
        """Load shipped weights (default policy/assets/ip_s.npz)."""
        path = Path(path) if path else DEFAULT_WEIGHTS
        if not path.exists():
            raise FileNotFoundError(f"no policy weights at {path}; train them with `python -m "
                                    "radar_mjx.policy.train` or pass params")
        params, cfg_d, _ = checkpoint.load_weights(path)
        cfg = checkpoint.config_from_dict(IPConfig, {**cfg_d, "compute_dtype": compute_dtype})
        return cls(params=params, cfg=cfg, **kw)

    def begin(self, demo_context, worlds) -> None:
        """Cache the demo encodings. worlds: int W (every world gets this context), or a bool mask [W]
        or an array of world indices (only those worlds' caches are replaced; needs a previous
        `begin`). The context may carry a leading world axis [W, ...] or be shared by all worlds."""
        ctx = _ctx_dict(demo_context)
        if isinstance(worlds, (int, np.integer)):
            W, mask = int(worlds), None
        else:
            if self.cache is None:
                raise ValueError("begin(ctx, mask) replaces some worlds' caches; call begin(ctx, W) first")
            sel = np.asarray(worlds)
            if sel.dtype != bool:  # world indices
                m = np.zeros(self.worlds, bool)
                m[sel.astype(np.int64)] = True
                sel = m
            mask = jnp.asarray(sel, bool)
            W = int(mask.shape[0])
            if self.worlds != W:
                raise ValueError(f"mask has {W} worlds, the cached context {self.worlds}")
        if ctx["points"].ndim == 4:  # shared context: add the world axis
            ctx = jax.tree.map(lambda x: jnp.broadcast_to(x, (W,) + x.shape), ctx)
        elif ctx["points"].shape[0] != W:
            raise ValueError(f"context has {ctx['points'].shape[0]} worlds, expected {W}")
        cache = self._begin(self.params, ctx)
        self.cache = cache if mask is None else self._merge(mask, cache, self.cache)
        self.worlds = W

    def act(self, obs, key: jax.Array):
        """(EE targets [W, H, 4, 4], gripper [W, H], done [W]) for W worlds; one key for the call."""
        if self.cache is None:
            raise RuntimeError("act() before begin(): no demo context cached")
        o = _obs_dict(obs)
        W = o["points"].shape[0]
        if W != self.worlds:
            raise ValueError(f"observation has {W} worlds, the cached context {self.worlds}")
        return self._act(self.params, self.cache, o, jax.random.split(key, W))
