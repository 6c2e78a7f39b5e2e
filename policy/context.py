"""GNN demo context from recorded episodes (the affordance library or a run folder).

Builds `executor.DemoContext` for the IP-S policy exactly as training builds it from
pseudo-demos: L = cfg.n_waypoints waypoints picked by `waypoints.select` on the demo's EE
trajectory (start, end, grip toggles, path-length spread), each with the segmented cloud of the
subtask's relevant objects recorded nearest that step, P = cfg.n_points points.

    ctx = demo_context([lib.episode(i) for i in ids], cfg)           # N = cfg.n_demos demos
    ex.begin(ctx, worlds=W)

Conventions: world frame, metres; grips +1 = open, -1 = closed (episodes store the command as
1 open .. 0 closed).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import executor, waypoints
from radar_mjx.policy.config import IPConfig


def grip_pm(grip_cmd: np.ndarray) -> np.ndarray:
    """Episode gripper command (1 open .. 0 closed) -> policy convention (+1 open, -1 closed)."""
    return np.where(np.asarray(grip_cmd) > 0.5, 1.0, -1.0).astype(np.float32)


def grip_cmd(grip: np.ndarray) -> np.ndarray:
    """Policy grip (+1 open, -1 closed) -> the control command (1 open, 0 closed)."""
    return (np.asarray(grip) > 0).astype(np.float32)


def fit_points(points, valid, n: int):
    """[W, P, 3], [W, P] -> [W, n, 3], [W, n]: the first n valid points of each cloud (the clouds
    are already random samples), padding kept invalid; the policy's cloud size from any other."""
    if points.shape[1] == n:
        return points, valid
    idx = jax.vmap(lambda v: jax.lax.top_k(v.astype(jnp.float32) - jnp.arange(v.shape[0]) * 1e-6, n)[1])(valid)
    return jnp.take_along_axis(points, idx[..., None], 1), jnp.take_along_axis(valid, idx, 1)


def relevant_ids(ep) -> tuple[int, ...]:
    """Object ids an episode attends to (its point-cloud mask): `relevant_ids` of the metadata
    (library demos and factory episodes), else the subtask's object and destination."""
    if ep.meta.get("relevant_ids"):
        return tuple(int(i) for i in ep.meta["relevant_ids"] if int(i) > 0)
    sub = ep.meta["subtask"]
    return tuple(int(i) for i in (sub["obj_id"], sub.get("dest_id", 0)) if int(i) > 0)


def demo_arrays(ep, cfg: IPConfig, *, ids: tuple[int, ...] | None = None, seed: int = 0) -> dict:
    """One episode -> points [L, P, 3] f32, valid [L, P], poses [L, 4, 4] f32, grips [L] (+-1).

    ids: object ids kept in the clouds (default: the subtask's object and destination; pass
    every id for the unmasked ablation)."""
    ids = relevant_ids(ep) if ids is None else tuple(ids)
    poses = np.asarray(ep.ee_pose, np.float32)
    grips = grip_pm(ep.grip_cmd)
    idx = np.asarray(waypoints.select(jnp.asarray(poses), jnp.asarray(grips), jnp.asarray(len(poses)),
                                      n=cfg.n_waypoints))
    near = np.abs(np.asarray(ep.points_step)[None, :] - idx[:, None]).argmin(1)
    rng = np.random.default_rng(seed)
    P = cfg.n_points
    pts = np.zeros((len(idx), P, 3), np.float32)
    ok = np.zeros((len(idx), P), bool)
    for i, j in enumerate(near):
        sel = np.nonzero(np.isin(ep.point_ids[j], ids))[0]
        if len(sel) > P:
            sel = rng.choice(sel, P, replace=False)
        pts[i, :len(sel)] = ep.points[j][sel].astype(np.float32)
        ok[i, :len(sel)] = True
    return {"points": pts, "valid": ok, "poses": poses[idx], "grips": grips[idx]}


def demo_context(episodes, cfg: IPConfig, *, ids: tuple[int, ...] | None = None) -> executor.DemoContext:
    """N = cfg.n_demos episodes of one skill -> a shared DemoContext (fewer demos are repeated,
    as the context mask would otherwise leave the policy's demo slots empty)."""
    if not episodes:
        raise ValueError("demo_context needs at least one episode")
    eps = [episodes[i % len(episodes)] for i in range(cfg.n_demos)]
    arrs = [demo_arrays(ep, cfg, ids=ids, seed=k) for k, ep in enumerate(eps)]
    stack = {k: np.stack([a[k] for a in arrs]) for k in arrs[0]}
    return executor.DemoContext(points=jnp.asarray(stack["points"]), object_id=None,
                                poses=jnp.asarray(stack["poses"]), grips=jnp.asarray(stack["grips"]),
                                mask=jnp.ones(cfg.n_demos, bool), valid=jnp.asarray(stack["valid"]))
