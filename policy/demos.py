"""Real demonstrations as arrays: the file layout, re-spacing, and sampling into training records.

A demo set is one npz (e.g. written from the affordance library or a run folder) with D demos
padded to Tn steps:

    points [D, Tn, P, 3]  world-frame segmented clouds (m; only the relevant objects' points)
    valid  [D, Tn, P]     bool, False for padding slots / masked points
    poses  [D, Tn, 4, 4]  world EE (tcp) poses
    grips  [D, Tn]        +1 open, -1 closed
    length [D]            valid steps per demo
    task   [D]            int; demos with the same id are interchangeable as context

Steps should be spaced about 1 cm / 3 deg like the pseudo-demos (`respace_indices` picks such a
subsequence from a densely recorded demo). `sample_batch` returns the same layout as
`pseudo.sample_batch` (context from other demos of the same task, waypoints by
`waypoints.select`, live samples with the same grip-flip and recovery augmentations), so the two
can be concatenated along the task axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo, waypoints
from radar_mjx.policy.config import IPConfig

KEYS = ("points", "valid", "poses", "grips", "length", "task")


def load(path) -> dict:
    """Read a demo-set npz -> dict of numpy arrays (points float32)."""
    with np.load(path) as z:
        missing = [k for k in KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{path}: demo set lacks {missing} (needs {list(KEYS)})")
        d = {k: z[k] for k in KEYS}
    d["points"] = d["points"].astype(np.float32)
    d["poses"] = d["poses"].astype(np.float32)
    d["grips"] = d["grips"].astype(np.float32)
    d["valid"] = d["valid"].astype(bool)
    d["length"] = d["length"].astype(np.int32)
    d["task"] = d["task"].astype(np.int32)
    return d


def respace_indices(poses: np.ndarray, grips: np.ndarray, trans_step_m: float = 0.01,
                    rot_step_deg: float = 3.0) -> np.ndarray:
    """Indices of a subsequence of a dense recording whose consecutive poses are at most one step
    (1 cm / 3 deg) apart, as long as the recording allows: greedily keep the last index still
    within a step of the previous kept one; keep every grip change and the final index."""
    n = len(poses)
    keep = [0]
    rot_step = np.deg2rad(rot_step_deg)

    def far(i, j):
        d = np.linalg.norm(poses[j, :3, 3] - poses[i, :3, 3]) / trans_step_m
        R = poses[i, :3, :3].T @ poses[j, :3, :3]
        a = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)) / rot_step
        return max(d, a) > 1.0 + 1e-6

    last = 0
    for j in range(1, n):
        if grips[j] != grips[last] or far(last, j):
            if j - 1 > last:  # the last index still within a step (or before the grip change)
                keep.append(j - 1)
                last = j - 1
            if grips[j] != grips[last] or far(last, j):  # still too far: the recording is coarser
                keep.append(j)
                last = j
    if last != n - 1:
        keep.append(n - 1)
    return np.asarray(keep, np.int32)


def from_episodes(episodes, cfg: IPConfig, *, t_max: int = 256, seed: int = 0) -> dict:
    """Recorded episodes (library demos, factory episodes) -> a demo set (the layout above).

    Each episode is re-spaced to ~1 cm / 3 deg steps (`respace_indices`) and truncated to t_max;
    each kept step gets the subtask's object and destination points of the stored cloud nearest
    it (cfg.n_points, padding invalid). Episodes with the same skills and relevant object kinds
    share a `task` id, so their context is drawn from each other as in training.
    """
    from radar_mjx.policy import context   # grip conventions, relevant ids

    episodes = list(episodes)
    if not episodes:
        raise ValueError("from_episodes needs at least one episode")
    rng = np.random.default_rng(seed)
    P, D = cfg.n_points, len(episodes)
    out = {"points": np.zeros((D, t_max, P, 3), np.float16), "valid": np.zeros((D, t_max, P), bool),
           "poses": np.tile(np.eye(4, dtype=np.float32), (D, t_max, 1, 1)), "grips": np.ones((D, t_max), np.float32),
           "length": np.zeros(D, np.int32), "task": np.zeros(D, np.int32)}
    kinds: dict = {}
    for d, ep in enumerate(episodes):
        objs = {o.get("id"): o.get("kind") for o in ep.meta.get("objects", [])}
        ids = context.relevant_ids(ep)
        key = (tuple(ep.meta.get("skills", ())), tuple(objs.get(i) for i in ids))
        out["task"][d] = kinds.setdefault(key, len(kinds))
        poses = np.asarray(ep.ee_pose, np.float32)
        grips = context.grip_pm(ep.grip_cmd)
        idx = respace_indices(poses, grips)[:t_max]
        near = np.abs(np.asarray(ep.points_step)[None, :] - idx[:, None]).argmin(1)
        for i, j in enumerate(near):
            sel = np.nonzero(np.isin(ep.point_ids[j], ids))[0]
            if len(sel) > P:
                sel = rng.choice(sel, P, replace=False)
            out["points"][d, i, :len(sel)] = ep.points[j][sel]
            out["valid"][d, i, :len(sel)] = True
        n = len(idx)
        out["poses"][d, :n], out["grips"][d, :n], out["length"][d] = poses[idx], grips[idx], n
        out["poses"][d, n:], out["grips"][d, n:] = poses[idx[-1]], grips[idx[-1]]   # hold the last pose
    return out


def save(path, demo_set: dict) -> None:
    """Write a demo set atomically (npz, float16 points)."""
    import os

    tmp = str(path) + ".tmp.npz"
    np.savez_compressed(tmp, **{k: demo_set[k] for k in KEYS})
    os.replace(tmp, path)


def load_source(path, cfg: IPConfig, *, t_max: int = 256) -> dict:
    """A demo set from an npz (`save`), an affordance-library folder (index.json) or a run folder
    of factory episodes (*.mcap below it; stored episodes are validated ones)."""
    import glob
    import os

    path = str(path)
    if os.path.isfile(path):
        return load(path)
    if not os.path.isdir(path):
        raise ValueError(f"--real-demos {path}: no such file or folder")
    from radar_mjx.datasets.episode import read_episode

    if os.path.exists(os.path.join(path, "index.json")):
        from radar_mjx.datasets.library import Library

        lib = Library.load(path)
        eps = [lib.episode(d.id) for d in lib.list()]
    else:
        files = sorted(glob.glob(os.path.join(path, "**", "*.mcap"), recursive=True))
        eps = [read_episode(f) for f in files]
    if not eps:
        raise ValueError(f"--real-demos {path}: no episodes found (expected a library folder or a run folder)")
    out = from_episodes(eps, cfg, t_max=t_max)
    out["points"] = out["points"].astype(np.float32)
    return out


def to_device(demo_set: dict) -> dict:
    """jnp arrays of a demo set (for passing into a jitted training step)."""
    return {k: jnp.asarray(v) for k, v in demo_set.items()}


def sample_batch(key, real: dict, n_tasks: int, cfg: IPConfig, *, samples_per_task: int = 4,
                 p_flip: float = 0.1, p_recover: float = 0.3, recover_max_m: float = 0.04,
                 recover_max_deg: float = 15.0) -> dict:
    """n_tasks training records from real demos (layout of `pseudo.sample_batch`)."""
    N, L, H = cfg.n_demos, cfg.n_waypoints, cfg.horizon
    D = real["length"].shape[0]
    same = (real["task"][:, None] == real["task"][None, :]) & ~jnp.eye(D, dtype=bool)

    def one(key):
        k_live, k_ctx, k_s = jax.random.split(key, 3)
        d = jax.random.randint(k_live, (), 0, D)
        scores = jnp.where(same[d], jax.random.gumbel(k_ctx, (D,)), -jnp.inf)
        top, ctx = jax.lax.top_k(scores, N)
        mask = top > -jnp.inf
        ctx = jnp.where(mask, ctx, d)
        mask = mask.at[0].set(True)  # a task with a single demo uses itself as context

        def context_one(c):
            idx = waypoints.select(real["poses"][c], real["grips"][c], real["length"][c], L,
                                   trans_step_m=cfg.trans_step_m, rot_step_deg=cfg.rot_step_deg)
            T = real["poses"][c, idx]
            return geo.to_frame(real["points"][c, idx], T), real["valid"][c, idx], T, real["grips"][c, idx]

        d_pts, d_valid, d_T, d_g = jax.vmap(context_one)(ctx)

        def live_one(key):
            ks = jax.random.split(key, 6)
            n = real["length"][d]
            t = jax.random.randint(ks[0], (), 0, n)
            T_t, g_t = real["poses"][d, t], real["grips"][d, t]
            recover = jax.random.uniform(ks[1]) < p_recover
            axis = jax.random.normal(ks[2], (3,))
            axis = axis / jnp.linalg.norm(axis)
            ang = jax.random.uniform(ks[3], (), maxval=jnp.deg2rad(recover_max_deg))
            dirn = jax.random.normal(ks[4], (3,))
            dirn = dirn / jnp.linalg.norm(dirn)
            delta = geo.make_pose(geo.so3_exp(axis * ang), dirn * jax.random.uniform(ks[5], (), minval=0.005,
                                                                                      maxval=recover_max_m))
            delta = jnp.where(recover, delta, jnp.eye(4))
            dd = jnp.linalg.norm(delta[:3, 3]) / cfg.trans_step_m
            da = geo.rot_angle(delta[:3, :3]) / jnp.deg2rad(cfg.rot_step_deg)
            n_r = jnp.where(recover, jnp.maximum(jnp.ceil(jnp.maximum(dd, da)), 1), 0).astype(jnp.int32)
            T_cur = T_t @ delta
            j = jnp.arange(1, H + 1)
            back = T_t @ geo.interpolate(jnp.broadcast_to(delta, (H, 4, 4)), jnp.broadcast_to(jnp.eye(4), (H, 4, 4)),
                                         jnp.clip(j / jnp.maximum(n_r, 1), 0.0, 1.0))
            tt = jnp.clip(t + jnp.maximum(j - n_r, 0), 0, n - 1)
            T_tgt = jnp.where((j <= n_r)[:, None, None], back, real["poses"][d, tt])
            g_tgt = jnp.where(j <= n_r, g_t, real["grips"][d, tt])
            g_in = jnp.where(jax.random.uniform(jax.random.fold_in(key, 9)) < p_flip, -g_t, g_t)
            return (geo.to_frame(real["points"][d, t], T_cur), real["valid"][d, t], g_in,
                    geo.relative(T_cur, T_tgt), g_tgt)

        c_pts, c_valid, c_g, T_gt, g_gt = jax.vmap(live_one)(jax.random.split(k_s, samples_per_task))
        return {"demo": {"points": d_pts, "valid": d_valid, "T": d_T, "g": d_g, "mask": mask},
                "cur": {"points": c_pts, "valid": c_valid, "g": c_g}, "T_gt": T_gt, "g_gt": g_gt}

    return jax.vmap(one)(jax.random.split(key, n_tasks))
