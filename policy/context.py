"""GNN demo context from recorded episodes (the affordance library or a run folder).

Builds `DemoSet` for the IP-S policy exactly as training builds it from
pseudo-demos: L = cfg.n_waypoints waypoints picked by `waypoints.select` on the demo's EE
trajectory (start, end, grip toggles, path-length spread), each with the segmented cloud of the
subtask's relevant objects *at that step*: the stored cloud nearest the step (clouds are kept
every ~10 control steps) with each point moved rigidly by its body's pose change between the
cloud's step and the waypoint's step (`cloud_at`), so a carried object sits in the gripper
instead of up to 10 steps (~2.7 cm) behind it. P = cfg.n_points points.

    ctx = demo_context([lib.episode(i) for i in ids], cfg)           # N = cfg.n_demos demos
    ex.begin(ctx, worlds=W)

Conventions: world frame, metres; grips are continuous, +1 = open, -1 = closed (episodes store
the command as 1 open .. 0 closed); a partial grip such as the hook grip of open_lid (command 0.2)
is -0.6 here and comes back as 0.2 (`grip_pm` / `grip_cmd` are exact inverses on [0, 1]).

LIFO reset: when a subtask's destination is the object's initial place, the scene holds nothing
there; `add_anchor` writes the object's plan-start points into the policy's cloud (as the
retargeting executor gets them), so the goal is visible.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import waypoints
from radar_mjx.policy.config import IPConfig
from radar_mjx.envs.rows import first_matches


GRIP_SNAP = 0.08
"""Commands within this of 0 or 1 snap to fully closed / open (`grip_cmd`): a trained policy's
-0.9 means closed, not 5 % open; partial grips (0.2) lie well inside."""


class DemoSet(NamedTuple):
    """The N demos of one subtask, world frame: points [.., N, L, P, 3], valid [.., N, L, P] (or
    object_id [.., N, L, P] int, 0 = masked out), poses [.., N, L, 4, 4] EE (tcp) poses, grips
    [.., N, L] (+1 open, -1 closed, continuous), mask [.., N] (default all)."""

    points: jax.Array
    object_id: jax.Array | None
    poses: jax.Array
    grips: jax.Array
    mask: jax.Array | None = None
    valid: jax.Array | None = None


def grip_pm(grip_cmd):
    """Episode gripper command [...] (1 open .. 0 closed) -> policy grip 2 c - 1 (+1 open, -1
    closed), continuous: the open_lid hook grip 0.2 is -0.6 (numpy in, numpy out; jnp likewise)."""
    xp = jnp if isinstance(grip_cmd, jax.Array) else np
    return (2.0 * xp.clip(xp.asarray(grip_cmd, xp.float32), 0.0, 1.0) - 1.0).astype(xp.float32)


def grip_cmd(grip):
    """Policy grip [...] (+1 open, -1 closed, continuous) -> the control command (g + 1) / 2 in
    [0, 1], snapped to 0 / 1 within GRIP_SNAP (numpy in, numpy out; jnp likewise, jittable)."""
    xp = jnp if isinstance(grip, jax.Array) else np
    c = xp.clip((xp.asarray(grip, xp.float32) + 1.0) / 2.0, 0.0, 1.0)
    return xp.where(c < GRIP_SNAP, 0.0, xp.where(c > 1.0 - GRIP_SNAP, 1.0, c)).astype(xp.float32)


def add_anchor(points, valid, anchor_pts, anchor_ok, use):
    """Write anchor points into the free (invalid) slots of a masked cloud, one world at a time.

    points [W, P, 3] world m, valid [W, P]; anchor_pts [W, A, 3], anchor_ok [W, A] (the object's
    points at the plan start: its initial place); use [W] bool (the subtask's destination is the
    initial place). Returns (points, valid) [W, P, 3], [W, P]: where `use`, the k-th valid anchor
    point goes to the k-th invalid slot (as many as fit); if the cloud is full, the anchor takes
    the last min(A_valid, P // 3) slots so the goal is never invisible. Other worlds unchanged.
    Pure jnp, jittable, vmapped inside.
    """
    P = points.shape[1]

    def one(p, v, ap, aok, u):
        A = ap.shape[0]
        n_a = jnp.sum(aok)
        n_free = P - jnp.sum(v)
        # reserve: keep at least min(n_a, P // 3) anchor points, evicting the last valid slots.
        need = jnp.minimum(n_a, P // 3)
        evict = jnp.maximum(need - n_free, 0)
        rank_v = jnp.cumsum(v[::-1])[::-1]                 # 1 for the last valid slot, 2 before it ...
        v = v & ~(rank_v <= evict)
        free = ~v
        slot_rank = jnp.cumsum(free) - 1                   # k-th free slot
        a_order = first_matches(aok, A)                    # valid anchors first
        k = jnp.clip(slot_rank, 0, A - 1)
        src = a_order[k]
        take = free & (slot_rank < n_a) & u
        return jnp.where(take[:, None], ap[src], p), v | take

    out_p, out_v = jax.vmap(one)(jnp.asarray(points, jnp.float32), jnp.asarray(valid, bool),
                                 jnp.asarray(anchor_pts, jnp.float32), jnp.asarray(anchor_ok, bool),
                                 jnp.asarray(use, bool))
    keep = jnp.asarray(use, bool)[:, None]
    return jnp.where(keep[..., None], out_p, points), jnp.where(keep, out_v, valid)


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


def _quat_mat(q: np.ndarray) -> np.ndarray:
    """(w, x, y, z) quaternions [..., 4] -> rotation matrices [..., 3, 3] (normalised first)."""
    q = np.asarray(q, np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def body_poses_at(ep, t) -> np.ndarray:
    """Tracked-body poses [B, 4, 4] (world, m) at a possibly fractional control step t: positions
    lerped, quaternions nlerped (sign-aligned) between the two recorded steps around t."""
    T = len(ep.time_s)
    t = float(np.clip(t, 0, T - 1))
    a = int(np.floor(t))
    b = min(a + 1, T - 1)
    u = t - a
    pos = (1 - u) * ep.body_pos[a] + u * ep.body_pos[b]
    qa, qb = ep.body_quat[a], ep.body_quat[b]
    qb = np.where(np.sum(qa * qb, -1, keepdims=True) < 0, -qb, qb)
    R = _quat_mat((1 - u) * qa + u * qb)
    out = np.tile(np.eye(4), (len(ep.body_names), 1, 1))
    out[:, :3, :3], out[:, :3, 3] = R, pos
    return out


def object_bodies(ep) -> dict[int, list[int]]:
    """Object id -> rows of `ep.body_names` that belong to it (its own body and `<name>_*` parts,
    e.g. box and box_lid)."""
    out = {}
    for o in ep.meta.get("objects", []):
        name = o.get("name", "")
        out[int(o["id"])] = [b for b, bn in enumerate(ep.body_names) if bn == name or bn.startswith(name + "_")]
    return out


def cloud_at(ep, t, ids, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The segmented cloud of objects `ids` at control step t (float allowed): points [n, 3] f32
    world m, valid [n] bool (padding invalid).

    The stored cloud nearest t (clouds are kept every ~10 steps) is moved point by point with its
    body from the cloud's step to t: p_t = T_b(t) T_b(s)^-1 p_s, the body b of a point being the
    object's only body or, for objects with several (a box and its lid), the one whose origin is
    nearest the point at step s. At most n points are kept (a random subset)."""
    steps = np.asarray(ep.points_step)
    j = int(np.abs(steps - t).argmin())
    sel = np.nonzero(np.isin(ep.point_ids[j], ids))[0]
    if len(sel) > n:
        sel = np.sort(rng.choice(sel, n, replace=False))
    p = ep.points[j][sel].astype(np.float64)
    oid = ep.point_ids[j][sel]
    if abs(float(steps[j]) - float(t)) > 1e-9 and len(ep.body_names):
        Ts, Tt = body_poses_at(ep, steps[j]), body_poses_at(ep, t)
        move = Tt @ np.linalg.inv(Ts)                                   # [B, 4, 4]
        bodies = object_bodies(ep)
        for i in np.unique(oid):
            rows = bodies.get(int(i), [])
            if not rows:
                continue
            m = oid == i
            if len(rows) == 1:
                b = np.full(m.sum(), rows[0])
            else:
                d = np.linalg.norm(p[m][:, None] - Ts[rows, :3, 3][None], axis=-1)
                b = np.asarray(rows)[d.argmin(1)]
            p[m] = np.einsum("nij,nj->ni", move[b, :3, :3], p[m]) + move[b, :3, 3]
    pts = np.zeros((n, 3), np.float32)
    ok = np.zeros(n, bool)
    pts[:len(sel)], ok[:len(sel)] = p, True
    return pts, ok


def anchor_cloud(ep, ids, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The reset anchor of a back-to-initial demo (meta["anchor"]: the object's initial pos and
    quat): the object's points of the first stored cloud moved rigidly to that pose, points [n, 3]
    f32 world m, valid [n]; None when the episode has no anchor. The factory gives the live cloud
    the same thing (the object's cloud at plan start), so demo and observation agree."""
    a = ep.meta.get("anchor")
    sub = ep.meta.get("subtask", {})
    obj = int(sub.get("obj_id", 0))
    if not a or obj <= 0 or obj not in ids:
        return None
    rows = object_bodies(ep).get(obj, [])
    if not rows:
        return None
    sel = np.nonzero(ep.point_ids[0] == obj)[0][:n]
    T0 = body_poses_at(ep, ep.points_step[0])[rows[0]]
    Ta = np.eye(4)
    Ta[:3, :3], Ta[:3, 3] = _quat_mat(np.asarray(a["quat"], np.float64)), np.asarray(a["pos"], np.float64)
    M = Ta @ np.linalg.inv(T0)
    p = ep.points[0][sel].astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    pts, ok = np.zeros((n, 3), np.float32), np.zeros(n, bool)
    pts[:len(sel)], ok[:len(sel)] = p, True
    return pts, ok


def add_anchor_np(points: np.ndarray, valid: np.ndarray, anchor) -> tuple[np.ndarray, np.ndarray]:
    """Host version of `add_anchor` for one cloud (points [P, 3], valid [P]); anchor = (pts, ok)
    or None (unchanged)."""
    if anchor is None:
        return points, valid
    p, v = add_anchor(points[None], valid[None], anchor[0][None], anchor[1][None], np.ones(1, bool))
    return np.asarray(p[0]), np.asarray(v[0])


def demo_arrays(ep, cfg: IPConfig, *, ids: tuple[int, ...] | None = None, seed: int = 0) -> dict:
    """One episode -> points [L, P, 3] f32, valid [L, P], poses [L, 4, 4] f32, grips [L] (continuous,
    +1 open .. -1 closed); each waypoint's cloud is the objects' cloud at that very step (`cloud_at`).

    ids: object ids kept in the clouds (default: the subtask's object and destination; pass
    every id for the unmasked ablation)."""
    ids = relevant_ids(ep) if ids is None else tuple(ids)
    poses = np.asarray(ep.ee_pose, np.float32)
    grips = grip_pm(ep.grip_cmd)
    idx = np.asarray(waypoints.select(jnp.asarray(poses), jnp.asarray(grips), jnp.asarray(len(poses)),
                                      n=cfg.n_waypoints))
    rng = np.random.default_rng(seed)
    P = cfg.n_points
    pts = np.zeros((len(idx), P, 3), np.float32)
    ok = np.zeros((len(idx), P), bool)
    anchor = anchor_cloud(ep, ids, min(128, P))
    for i, t in enumerate(idx):
        pts[i], ok[i] = add_anchor_np(*cloud_at(ep, int(t), ids, P, rng), anchor)
    return {"points": pts, "valid": ok, "poses": poses[idx], "grips": grips[idx]}


def demo_context(episodes, cfg: IPConfig, *, ids: tuple[int, ...] | None = None) -> DemoSet:
    """N = cfg.n_demos episodes of one skill -> a shared DemoContext (fewer demos are repeated,
    as the context mask would otherwise leave the policy's demo slots empty)."""
    if not episodes:
        raise ValueError("demo_context needs at least one episode")
    eps = [episodes[i % len(episodes)] for i in range(cfg.n_demos)]
    arrs = [demo_arrays(ep, cfg, ids=ids, seed=k) for k, ep in enumerate(eps)]
    stack = {k: np.stack([a[k] for a in arrs]) for k in arrs[0]}
    return DemoSet(points=jnp.asarray(stack["points"]), object_id=None, poses=jnp.asarray(stack["poses"]),
                   grips=jnp.asarray(stack["grips"]), mask=jnp.ones(cfg.n_demos, bool), valid=jnp.asarray(stack["valid"]))
