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

from radar_mjx.policy import context, geometry as geo, waypoints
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


def _rot_log(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> rotation vectors [..., 3] (rad)."""
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    ang = np.arccos(c)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(ang)
    k = np.where(s > 1e-6, ang / np.maximum(2 * s, 1e-12), 0.5)
    return v * k[..., None]


def _rot_exp(w: np.ndarray) -> np.ndarray:
    """Rotation vectors [..., 3] -> matrices [..., 3, 3] (Rodrigues)."""
    th = np.linalg.norm(w, axis=-1, keepdims=True)
    k = w / np.maximum(th, 1e-12)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    th = th[..., None]
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def interp_poses(poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Poses [T, 4, 4] at fractional steps t [n]: translation lerp, rotation slerp (geodesic)."""
    T = len(poses)
    t = np.clip(np.asarray(t, np.float64), 0, T - 1)
    a = np.floor(t).astype(int)
    b = np.minimum(a + 1, T - 1)
    u = (t - a)[:, None]
    Pa, Pb = poses[a].astype(np.float64), poses[b].astype(np.float64)
    out = np.tile(np.eye(4), (len(t), 1, 1))
    out[:, :3, 3] = (1 - u) * Pa[:, :3, 3] + u * Pb[:, :3, 3]
    rel = _rot_log(np.swapaxes(Pa[:, :3, :3], -1, -2) @ Pb[:, :3, :3])
    out[:, :3, :3] = Pa[:, :3, :3] @ _rot_exp(rel * u)
    return out


def step_sizes(poses: np.ndarray, trans_step_m: float = 0.01, rot_step_deg: float = 3.0) -> np.ndarray:
    """Per-step size [T - 1] of a pose track in normalisation units: max(|dp| / 1 cm, angle / 3 deg)."""
    d = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=-1) / trans_step_m
    R = np.swapaxes(poses[:-1, :3, :3], -1, -2) @ poses[1:, :3, :3]
    a = np.linalg.norm(_rot_log(R), axis=-1) / np.deg2rad(rot_step_deg)
    return np.maximum(d, a)


def toggles(grips: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """Indices c [n_toggles] where the grip changes (grips[c] differs from grips[c - 1] by > tol)."""
    grips = np.asarray(grips, np.float64)
    return np.nonzero(np.abs(np.diff(grips)) > tol)[0] + 1


def wait_runs(poses: np.ndarray, grips: np.ndarray, slow_units: float = 0.25, trans_step_m: float = 0.01,
              rot_step_deg: float = 3.0) -> list[tuple[int, int]]:
    """The waits at grip toggles of one demo (poses [n, 4, 4], grips [n]): maximal runs (a, b) of
    steps a..b-1 whose every step t -> t + 1 is slower than slow_units (1 unit = 1 cm / 3 deg)
    and that contain the toggle's step c - 1 -> c or the step after it; merged where they touch."""
    n = len(poses)
    if n < 2:
        return []
    slow = step_sizes(np.asarray(poses, np.float64), trans_step_m, rot_step_deg) < slow_units   # [n - 1]
    runs = []
    for c in toggles(grips):
        if not (slow[c - 1] or (c < n - 1 and slow[c])):
            continue
        a = c - 1 if slow[c - 1] else c
        while a > 0 and slow[a - 1]:
            a -= 1
        b = c if slow[c - 1] else c + 1
        while b < n - 1 and slow[b]:
            b += 1
        if runs and a <= runs[-1][1]:
            runs[-1] = (runs[-1][0], max(b, runs[-1][1]))
        else:
            runs.append((a, b))
    return runs


def hold_mask(demo_set: dict, slow_units: float = 0.25) -> np.ndarray:
    """[D, Tn] bool: step t of demo d is in a wait at a grip toggle (`wait_runs`), the real-demo
    counterpart of the pseudo-demos' grip holds (`pseudo.sample_batch`'s `hold`)."""
    D, Tn = np.shape(demo_set["grips"])
    out = np.zeros((D, Tn), bool)
    for d in range(D):
        n = int(demo_set["length"][d])
        for a, b in wait_runs(demo_set["poses"][d, :n], demo_set["grips"][d, :n], slow_units):
            out[d, a:b] = True
    return out


def wait_keep(poses: np.ndarray, grips: np.ndarray, slow_units: float = 0.25, trans_step_m: float = 0.01,
              rot_step_deg: float = 3.0) -> np.ndarray:
    """Indices [m] of one demo's steps (poses [n, 4, 4], grips [n]) to keep so that each wait at a
    grip toggle (`wait_runs`) shrinks to the toggle itself: inside a wait only the steps c - 1
    and c of each toggle are sure to stay; another wait step goes when the step that replaces
    it (from the last kept step to the next one) stays <= 1 unit (1 cm / 3 deg)."""
    n = len(poses)
    drop = np.zeros(n, bool)
    keep_c = set()
    for c in toggles(grips):
        keep_c.update((c - 1, c))
    poses = np.asarray(poses, np.float64)
    for a, b in wait_runs(poses, grips, slow_units, trans_step_m, rot_step_deg):
        last = a - 1 if a > 0 else a
        for i in range(a, b + 1):
            if i in keep_c or i in (0, n - 1) or i == last:
                last = i
                continue
            pair = poses[[last, min(i + 1, n - 1)]]
            if step_sizes(pair, trans_step_m, rot_step_deg)[0] <= 1.0 - 1e-6:
                drop[i] = True
            else:
                last = i
    return np.nonzero(~drop)[0]


def compress_waits(demo_set: dict, slow_units: float = 0.25, cfg: IPConfig | None = None) -> dict:
    """A demo set whose waits at grip toggles keep 1-2 steps (`wait_keep`), as the pseudo-demos'
    grip holds: the executor waits for the fingers at run time (executor.settle_and_done), and a
    long wait in the data teaches motion the policy cannot time (nothing in its input says where
    in the wait it is). Kept steps keep their clouds, poses and grips; arrays keep their shape,
    past each demo's new length the last step repeats (points invalid)."""
    ts = (cfg.trans_step_m, cfg.rot_step_deg) if cfg is not None else (0.01, 3.0)
    out = {k: np.array(v) for k, v in demo_set.items()}
    for d in range(len(out["length"])):
        n = int(demo_set["length"][d])
        idx = wait_keep(demo_set["poses"][d, :n], demo_set["grips"][d, :n], slow_units, *ts)
        m = len(idx)
        if m == n:     # no wait to shrink: the demo stays as it is, padding included
            continue
        for k in ("points", "valid", "poses", "grips"):
            out[k][d, :m] = demo_set[k][d, idx]
            out[k][d, m:] = demo_set[k][d, idx[-1]]
        out["valid"][d, m:] = False
        out["length"][d] = m
    return out


def respace_times(poses: np.ndarray, grips: np.ndarray, time_s: np.ndarray | None = None, *,
                  trans_step_m: float = 0.01, rot_step_deg: float = 3.0, hold_s: float = 0.5,
                  hold_steps: int = 1) -> np.ndarray:
    """Fractional recorded-step times [n] of a re-spaced demo whose every step is <= 1 unit
    (1 cm / 3 deg), adding interpolated steps where the recording is coarser and thinning where
    it is denser.

    The track is cut at every grip change (both the step before and the step of the change are
    kept) and at the ends; each piece is sampled uniformly in a path measure that counts, per
    recorded step, max(|dp| / trans_step, angle / rot_step, dt / hold_s * hold_steps): the last
    term keeps a stationary wait (the expert's ~0.5 s for the fingers after a toggle) as about
    `hold_steps` steps, the length of the pseudo-demos' grip hold. Sub-steps of one recorded
    step are proportional (lerp + slerp), so no output step exceeds 1 unit.
    """
    poses = np.asarray(poses, np.float64)
    n = len(poses)
    if n == 1:
        return np.zeros(1)
    seg = step_sizes(poses, trans_step_m, rot_step_deg)
    if time_s is not None:
        seg = np.maximum(seg, np.diff(np.asarray(time_s, np.float64)) / hold_s * hold_steps)
    grips = np.asarray(grips)
    change = np.nonzero(grips[1:] != grips[:-1])[0] + 1
    bounds = sorted({0, n - 1, *change.tolist(), *(change - 1).tolist()})
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    out = [0.0]
    for b0, b1 in zip(bounds[:-1], bounds[1:]):
        length = cum[b1] - cum[b0]
        k = max(1, int(np.ceil(length - 1e-9)))
        if length <= 1e-12:
            out.append(float(b1))
            continue
        targets = cum[b0] + length * np.arange(1, k + 1) / k
        # invert the piecewise-linear measure: recorded step i + fraction
        i = np.clip(np.searchsorted(cum, targets, side="left") - 1, b0, b1 - 1)
        frac = np.where(seg[i] > 0, (targets - cum[i]) / np.maximum(seg[i], 1e-12), 1.0)
        ts = i + np.clip(frac, 0.0, 1.0)
        ts[-1] = b1
        out.extend(ts.tolist())
    return np.asarray(out)


def respace_indices(poses: np.ndarray, grips: np.ndarray, trans_step_m: float = 0.01,
                    rot_step_deg: float = 3.0) -> np.ndarray:
    """Integer subsequence of a dense recording with steps of at most one unit where the
    recording allows (kept for recordings whose steps are all finer than 1 cm / 3 deg; coarser
    ones need `respace_times`, which adds interpolated steps)."""
    t = respace_times(poses, grips, trans_step_m=trans_step_m, rot_step_deg=rot_step_deg)
    return np.unique(np.round(t).astype(np.int32))


def from_episodes(episodes, cfg: IPConfig, *, t_max: int = 256, seed: int = 0, hold_steps: int = 1,
                  skip_long: bool = False) -> dict:
    """Recorded episodes (library demos, factory episodes) -> a demo set (the layout above).

    Each episode is re-spaced to <= 1 cm / 3 deg steps (`respace_times`: interpolated steps are
    added where the recording is coarser; a stationary wait becomes ~hold_steps steps, 1 like the
    pseudo-demos' grip holds); an episode that still needs more than t_max steps
    is refused (ValueError) rather than cut mid-motion, or with skip_long left out (the
    returned set then lacks it; its count is `out["skipped_long"]`, not one of KEYS). Each step's cloud is the relevant
    objects' cloud at that step (`context.cloud_at`: the nearest stored cloud moved with its
    bodies), cfg.n_points slots, padding invalid. Grips are continuous (+1 open .. -1 closed).
    Episodes with the same skills and relevant object kinds share a `task` id, so their context
    is drawn from each other as in training.
    """
    episodes = list(episodes)
    if not episodes:
        raise ValueError("from_episodes needs at least one episode")
    rng = np.random.default_rng(seed)
    P, D = cfg.n_points, len(episodes)
    out = {"points": np.zeros((D, t_max, P, 3), np.float16), "valid": np.zeros((D, t_max, P), bool),
           "poses": np.tile(np.eye(4, dtype=np.float32), (D, t_max, 1, 1)), "grips": np.ones((D, t_max), np.float32),
           "length": np.zeros(D, np.int32), "task": np.zeros(D, np.int32)}
    kinds: dict = {}
    too_long: list[int] = []
    for d, ep in enumerate(episodes):
        objs = {o.get("id"): o.get("kind") for o in ep.meta.get("objects", [])}
        ids = context.relevant_ids(ep)
        key = (tuple(ep.meta.get("skills", ())), tuple(objs.get(i) for i in ids))
        out["task"][d] = kinds.setdefault(key, len(kinds))
        poses = np.asarray(ep.ee_pose, np.float64)
        grips = context.grip_pm(ep.grip_cmd)
        ts = respace_times(poses, grips, ep.time_s, trans_step_m=cfg.trans_step_m, rot_step_deg=cfg.rot_step_deg,
                           hold_steps=hold_steps)
        if len(ts) > t_max and skip_long:
            too_long.append(d)
            continue
        if len(ts) > t_max:
            raise ValueError(f"episode {ep.meta.get('demo_id', d)} needs {len(ts)} steps at 1 cm / 3 deg, "
                             f"more than t_max={t_max}: raise t_max rather than cut it mid-motion")
        n = len(ts)
        cp = np.zeros((t_max, P, 3), np.float32)
        cv = np.zeros((t_max, P), bool)
        for i, t in enumerate(ts):
            cp[i], cv[i] = context.cloud_at(ep, t, ids, P, rng)
        anchor = context.anchor_cloud(ep, ids, min(128, P // 2))   # back-to-initial: the goal is visible
        if anchor is not None:    # one batched call for all steps, padded to t_max: one compile for every demo
            A = len(anchor[1])
            cp, cv = (np.asarray(a) for a in _add_anchor(cp, cv, np.broadcast_to(anchor[0], (t_max, A, 3)),
                                                         np.broadcast_to(anchor[1], (t_max, A)),
                                                         np.arange(t_max) < n))
        out["points"][d, :n], out["valid"][d, :n] = cp[:n], cv[:n]
        out["poses"][d, :n] = interp_poses(poses, ts)
        out["grips"][d, :n] = grips[np.floor(ts + 1e-9).astype(int)]
        out["length"][d] = n
        out["poses"][d, n:], out["grips"][d, n:] = out["poses"][d, n - 1], out["grips"][d, n - 1]
    if too_long:
        keep = np.setdiff1d(np.arange(D), too_long)
        out = {k: v[keep] for k, v in out.items()}
    out["skipped_long"] = len(too_long)
    return out


_add_anchor = jax.jit(context.add_anchor)


def save(path, demo_set: dict) -> None:
    """Write a demo set atomically (npz, float16 points)."""
    import os

    tmp = str(path) + ".tmp.npz"
    np.savez_compressed(tmp, **{k: demo_set[k] for k in KEYS})
    os.replace(tmp, path)


def fit_points(demo_set: dict, n: int) -> dict:
    """A demo set with n cloud slots per step: stored clouds with fewer points (compact task data,
    e.g. 128) are padded with invalid slots, larger ones keep their first n (random) points."""
    P = demo_set["points"].shape[2]
    if P == n:
        return demo_set
    out = dict(demo_set)
    if P > n:
        out["points"], out["valid"] = demo_set["points"][:, :, :n], demo_set["valid"][:, :, :n]
        return out
    pad = [(0, 0), (0, 0), (0, n - P)]
    out["points"] = np.pad(demo_set["points"], pad + [(0, 0)])
    out["valid"] = np.pad(demo_set["valid"], pad)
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
                "cur": {"points": c_pts, "valid": c_valid, "g": c_g}, "T_gt": T_gt, "g_gt": g_gt,
                "ok": jnp.asarray(True)}

    return jax.vmap(one)(jax.random.split(key, n_tasks))
