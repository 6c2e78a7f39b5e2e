"""Narrow pseudo-task families whose action the context demos determine (jit + vmap, fixed shapes).

Used by `benchmarks/policy_learn.py` to ask one question cheaply: does the policy's recipe learn to
act *from its context*? It is deliberately self-contained (its own placements and plans; only the
geometry, waypoint selection and cloud rendering are shared with `pseudo.py`), so that changes to
the general pseudo-demo generator do not change this family, and before / after numbers compare.

Family "place" (one *instance* = a part, a goal object and a placement):
  - the part is held from the start (closed grip, rigidly attached top-down at its top);
  - the instance's placement is an EE pose in the GOAL object's frame: an (x, y) offset on the
    goal's top and a yaw `rel_yaw` (drawn per instance, +-`rel_yaw_deg`), so two instances with
    different placements need different actions from the same-looking start;
  - a *layout* (one per demo) re-draws the goal's place and yaw (+-`goal_yaw_deg`) and the start
    pose (top-down, yaw +-`start_yaw_deg`); the plan is start -> above the target -> target ->
    release (open, held `hold_steps`) -> retreat up, at <= 1 cm / 3 deg per step (lerp + slerp);
  - N layouts are the context (L waypoints each, `waypoints.select`), one more is the live demo
    from which `samples_per_task` samples are drawn.
Goals are box-like meshes whose footprint is visibly elongated (aspect >= `goal_aspect`), and all
yaws the policy must read (goal relative to any EE frame on a plan) stay within +-90 deg, so the
goal's 180-deg symmetry never makes the placement ambiguous.

Output of `sample_batch` / `sample_pairs` (B tasks, S samples each): the layout of
`pseudo.sample_batch` (demo: points [B, N, L, P, 3] EE frame, valid, T [B, N, L, 4, 4] world EE
poses, g [B, N, L], mask [B, N]; cur: points [B, S, P, 3], valid, g [B, S]; T_gt [B, S, T, 4, 4],
g_gt [B, S, T]; ok [B]) plus "rel_yaw" [B] rad and "offset" [B, 2] m, the instances' placements.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo, waypoints
from radar_mjx.policy.config import IPConfig
from radar_mjx.policy.programs import Rand, n_steps, rotz
from radar_mjx.policy.pseudo import CAMERAS, render

# meshes.KINDS indices: parts are small primitives, goals box-like (their yaw is visible).
PART_KINDS = (0, 1, 2, 3, 4, 5, 9)    # box, cylinder, sphere, capsule, cone, hull, union
GOAL_KINDS = (0, 7, 8)                # box, lidbox, twobox


@dataclasses.dataclass(frozen=True)
class PlaceConfig:
    samples_per_task: int = 4
    """S live samples per task."""
    t_max: int = 128
    """Trajectory buffer (steps); the longest plan is ~75 steps."""
    n_surface: int = 256
    """Bank surface samples used per object (the first ones, a uniform subsample)."""
    rel_yaw_deg: float = 75.0
    """Instance placement yaw relative to the goal, uniform in +-this (deg)."""
    rel_offset_m: float = 0.04
    """Instance placement (x, y) offset on the goal, uniform in +-min(this, half the goal's extent) (m)."""
    goal_yaw_deg: float = 40.0
    """Goal yaw per layout, uniform in +-this (deg)."""
    start_yaw_deg: float = 30.0
    """Start EE yaw per layout (top-down), uniform in +-this (deg)."""
    goal_lo: tuple[float, float] = (0.4, -0.2)
    """Goal placement box, min (x, y) m."""
    goal_hi: tuple[float, float] = (0.6, 0.2)
    """Goal placement box, max (x, y) m."""
    start_lo: tuple[float, float, float] = (0.3, -0.3, 0.2)
    """Start TCP position box, min (x, y, z) m."""
    start_hi: tuple[float, float, float] = (0.7, 0.3, 0.35)
    """Start TCP position box, max (x, y, z) m."""
    pre_height_m: float = 0.06
    """The waypoint above the target (m)."""
    retreat_m: float = 0.06
    """Retreat height after the release (m)."""
    hold_steps: int = 2
    """Steps the release holds the pose."""
    max_part_m: float = 0.10
    """Largest extent of a part (m)."""
    goal_aspect: float = 1.4
    """Least footprint aspect ratio of a goal."""
    min_goal_m: float = 0.06
    """Least largest footprint extent of a goal (m)."""

    def __post_init__(self):
        # Both below 90 also keep every plan's turn below 180 deg, so the slerp's short way is the plan's.
        if max(self.rel_yaw_deg, self.goal_yaw_deg + self.start_yaw_deg) >= 90.0:
            raise ValueError("the goal's yaw in an EE frame must stay within +-90 deg (its 180-deg symmetry): "
                             "need rel_yaw_deg < 90 and goal_yaw_deg + start_yaw_deg < 90")
        if self.hold_steps < 1 or self.samples_per_task < 1:
            raise ValueError("hold_steps and samples_per_task must be >= 1")


def pools(bank_np: dict, fc: PlaceConfig) -> dict:
    """Bank indices of the family's parts and goals (host side): {"part": [n] int32, "goal": [m] int32}."""
    ext, kind = np.asarray(bank_np["extents"]), np.asarray(bank_np["kind"])
    foot = ext[:, :2]
    aspect = foot.max(1) / np.maximum(foot.min(1), 1e-6)
    part = np.flatnonzero(np.isin(kind, PART_KINDS) & (ext.max(1) <= fc.max_part_m))
    goal = np.flatnonzero(np.isin(kind, GOAL_KINDS) & (aspect >= fc.goal_aspect) & (foot.max(1) >= fc.min_goal_m))
    if part.size == 0 or goal.size == 0:
        raise ValueError(f"mesh bank has {part.size} parts and {goal.size} goals for the place family; need >= 1 each")
    return {"part": jnp.asarray(part, jnp.int32), "goal": jnp.asarray(goal, jnp.int32)}


def family_bank(bank: dict, fc: PlaceConfig) -> dict:
    """The device bank (`pseudo.bank_to_device`) cut to `fc.n_surface` samples per object."""
    return {**bank, "points": bank["points"][:, :fc.n_surface], "normals": bank["normals"][:, :fc.n_surface]}


# ----------------------------------------------------------------------------------------------
# Instances, layouts, plans
# ----------------------------------------------------------------------------------------------


def sample_instance(key, bank: dict, pool: dict, fc: PlaceConfig, like: dict | None = None) -> dict:
    """One instance: ids [2] (part, goal), T_EP [4, 4] (part in the EE frame while held),
    T_GE [4, 4] (target EE pose in the goal frame), rel_yaw [] rad, offset [2] m. `like`: keep
    that instance's objects and grasp and draw only a new placement."""
    r = Rand(key, n_uniform=6, n_normal=1)
    part = pool["part"][r.randint(0, pool["part"].shape[0])]
    goal = pool["goal"][r.randint(0, pool["goal"].shape[0])]
    grasp_yaw = r.uniform(-jnp.pi / 2, jnp.pi / 2)
    if like is not None:
        part, goal = like["ids"][0], like["ids"][1]
    ep, eg = bank["extents"][part], bank["extents"][goal]
    z_grasp = jnp.maximum(ep[2] - 0.015, ep[2] / 2)   # TCP height above the part's bottom
    T_EP = geo.pose_inv(geo.make_pose(geo.top_down(grasp_yaw), jnp.stack([0.0, 0.0, z_grasp])))
    if like is not None:
        T_EP = like["T_EP"]
    rel_yaw = jnp.deg2rad(r.uniform(-fc.rel_yaw_deg, fc.rel_yaw_deg))
    offset = r.uniform(-1.0, 1.0, (2,)) * jnp.minimum(fc.rel_offset_m, 0.5 * eg[:2])
    T_GE = geo.make_pose(geo.top_down(rel_yaw), jnp.concatenate([offset, (eg[2] + z_grasp + 0.005)[None]]))
    return {"ids": jnp.stack([part, goal]).astype(jnp.int32), "T_EP": T_EP, "T_GE": T_GE,
            "rel_yaw": rel_yaw, "offset": offset}


def sample_layout(key, fc: PlaceConfig) -> dict:
    """One layout: goal [4, 4] (world pose on the table), start [4, 4] (world EE pose, top-down)."""
    r = Rand(key, n_uniform=7, n_normal=1)
    xy = r.uniform(jnp.array(fc.goal_lo), jnp.array(fc.goal_hi), (2,))
    goal = geo.make_pose(rotz(jnp.deg2rad(r.uniform(-fc.goal_yaw_deg, fc.goal_yaw_deg))),
                         jnp.concatenate([xy, jnp.zeros(1)]))
    p = r.uniform(jnp.array(fc.start_lo), jnp.array(fc.start_hi), (3,))
    start = geo.make_pose(geo.top_down(jnp.deg2rad(r.uniform(-fc.start_yaw_deg, fc.start_yaw_deg))), p)
    return {"goal": goal, "start": start}


def plan(inst: dict, lay: dict, cfg: IPConfig, fc: PlaceConfig) -> dict:
    """Segments of a demo: T0, T1 [4, 4, 4], n [4] steps, grip [4] (during the segment), length []."""
    target = lay["goal"] @ inst["T_GE"]
    up = lambda T, h: geo.make_pose(T[:3, :3], T[:3, 3] + jnp.array([0.0, 0.0, h]))  # noqa: E731
    pre, retreat = up(target, fc.pre_height_m), up(target, fc.retreat_m)
    T0 = jnp.stack([lay["start"], pre, target, target])
    T1 = jnp.stack([pre, target, target, retreat])
    n = jnp.stack([n_steps(lay["start"], pre, cfg), n_steps(pre, target, cfg), jnp.int32(fc.hold_steps),
                   n_steps(target, retreat, cfg)])
    return {"T0": T0, "T1": T1, "n": n, "grip": jnp.array([-1.0, -1.0, 1.0, 1.0]), "length": 1 + jnp.sum(n)}


def state_at(pl: dict, inst: dict, lay: dict, t):
    """(T_WE [4, 4], grip [], object poses [2, 4, 4] (part, goal)) at step t (clipped to the plan)."""
    t = jnp.clip(t, 0, pl["length"] - 1)
    c = jnp.cumsum(pl["n"])
    s = jnp.minimum(jnp.sum(t > c), c.shape[0] - 1)   # segment s holds steps c[s-1]+1 .. c[s]
    u = (t - (c[s] - pl["n"][s])) / jnp.maximum(pl["n"][s], 1)
    T = geo.interpolate(pl["T0"][s], pl["T1"][s], u.astype(jnp.float32))
    grip = pl["grip"][s]
    held = T @ inst["T_EP"]
    placed = pl["T1"][1] @ inst["T_EP"]
    part = jnp.where(grip < 0, held, placed)
    return T, grip, jnp.stack([part, lay["goal"]])


# ----------------------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------------------


def _cloud(key, bank, inst, objs, cfg: IPConfig):
    pts, valid = render(key, bank, inst["ids"], jnp.ones((2,), bool), objs, cfg.n_points, CAMERAS)
    return pts, valid


def context_demo(key, bank, inst, lay, cfg: IPConfig, fc: PlaceConfig):
    """One context demo: points [L, P, 3] (each in its waypoint's EE frame), valid [L, P], T [L, 4, 4], g [L]."""
    pl = plan(inst, lay, cfg, fc)
    T, g, _ = jax.vmap(lambda t: state_at(pl, inst, lay, t))(jnp.arange(fc.t_max))
    idx = waypoints.select(T, g, pl["length"], cfg.n_waypoints, trans_step_m=cfg.trans_step_m,
                           rot_step_deg=cfg.rot_step_deg)
    Tw, gw, objs = jax.vmap(lambda t: state_at(pl, inst, lay, t))(idx)
    pts, valid = jax.vmap(lambda k, o: _cloud(k, bank, inst, o, cfg))(jax.random.split(key, cfg.n_waypoints), objs)
    return geo.to_frame(pts, Tw), valid, Tw, gw


def live_samples(key, bank, inst, lay, u, cfg: IPConfig, fc: PlaceConfig):
    """Live samples at t = floor(u * length) for u [S] in [0, 1): cur points [S, P, 3] (EE frame),
    valid [S, P], g [S]; targets T_gt [S, T, 4, 4] (T_t^-1 T_{t+j}, final pose past the end), g_gt [S, T]."""
    pl = plan(inst, lay, cfg, fc)
    t = jnp.minimum(jnp.floor(u * pl["length"]).astype(jnp.int32), pl["length"] - 1)
    j = jnp.arange(1, cfg.horizon + 1)

    def one(t, k):
        T_t, g_t, objs = state_at(pl, inst, lay, t)
        T_f, g_f, _ = jax.vmap(lambda tt: state_at(pl, inst, lay, tt))(t + j)
        pts, valid = _cloud(k, bank, inst, objs, cfg)
        return geo.to_frame(pts, T_t), valid, g_t, geo.relative(T_t, T_f), g_f

    return jax.vmap(one)(t, jax.random.split(key, u.shape[0]))


def record(key, bank, inst, ctx_lays, live_lay, u, cfg: IPConfig, fc: PlaceConfig) -> dict:
    """One task's training record (unbatched layout of `sample_batch`); ctx_lays has a leading [N] axis."""
    k_ctx, k_live = jax.random.split(key)
    N = cfg.n_demos
    d_pts, d_valid, d_T, d_g = jax.vmap(lambda k, lay: context_demo(k, bank, inst, lay, cfg, fc))(
        jax.random.split(k_ctx, N), ctx_lays)
    c_pts, c_valid, c_g, T_gt, g_gt = live_samples(k_live, bank, inst, live_lay, u, cfg, fc)
    return {"demo": {"points": d_pts, "valid": d_valid, "T": d_T, "g": d_g, "mask": jnp.ones((N,), bool)},
            "cur": {"points": c_pts, "valid": c_valid, "g": c_g}, "T_gt": T_gt, "g_gt": g_gt,
            "ok": jnp.asarray(True), "rel_yaw": inst["rel_yaw"], "offset": inst["offset"]}


def sample_task(key, bank, pool, cfg: IPConfig, fc: PlaceConfig) -> dict:
    """One task: a fresh instance, N context layouts and a live layout."""
    k_inst, k_lay, k_u, k_rec = jax.random.split(key, 4)
    inst = sample_instance(k_inst, bank, pool, fc)
    lays = jax.vmap(lambda k: sample_layout(k, fc))(jax.random.split(k_lay, cfg.n_demos + 1))
    ctx = jax.tree.map(lambda x: x[:-1], lays)
    live = jax.tree.map(lambda x: x[-1], lays)
    u = jax.random.uniform(k_u, (fc.samples_per_task,))
    return record(k_rec, bank, inst, ctx, live, u, cfg, fc)


def sample_batch(key, bank: dict, pool: dict, n_tasks: int, cfg: IPConfig, fc: PlaceConfig) -> dict:
    """`n_tasks` independent tasks (module docstring layout). Jittable; the same key gives the same batch.
    `bank`: `family_bank(...)`; `pool`: `pools(...)`."""
    return jax.vmap(lambda k: sample_task(k, bank, pool, cfg, fc))(jax.random.split(key, n_tasks))


def sample_pairs(key, bank: dict, pool: dict, n_pairs: int, cfg: IPConfig, fc: PlaceConfig) -> dict:
    """2 n_pairs tasks; tasks 2i and 2i + 1 share the part, the goal, the live layout and the
    sample times but are two instances (independent placements, own context layouts), so the
    same-looking live samples need different actions. `partner(B)` gives each task's pair."""
    def pair(key):
        k_a, k_b, k_lay, k_u, k_rec = jax.random.split(key, 5)
        a = sample_instance(k_a, bank, pool, fc)
        b = sample_instance(k_b, bank, pool, fc, like=a)
        lays = jax.vmap(lambda k: sample_layout(k, fc))(jax.random.split(k_lay, 2 * cfg.n_demos + 1))
        live = jax.tree.map(lambda x: x[-1], lays)
        u = jax.random.uniform(k_u, (fc.samples_per_task,))
        ka, kb = jax.random.split(k_rec)
        ra = record(ka, bank, a, jax.tree.map(lambda x: x[:cfg.n_demos], lays), live, u, cfg, fc)
        rb = record(kb, bank, b, jax.tree.map(lambda x: x[cfg.n_demos:-1], lays), live, u, cfg, fc)
        return jax.tree.map(lambda x, y: jnp.stack([x, y]), ra, rb)

    out = jax.vmap(pair)(jax.random.split(key, n_pairs))
    return jax.tree.map(lambda x: x.reshape((2 * n_pairs,) + x.shape[2:]), out)


def partner(n_tasks: int) -> np.ndarray:
    """Index of each task's pair in a `sample_pairs` batch: [B] (0 <-> 1, 2 <-> 3, ...)."""
    return np.arange(n_tasks) ^ 1


def strip(batch: dict) -> dict:
    """The training record without the family's diagnostics (rel_yaw, offset)."""
    return {k: v for k, v in batch.items() if k not in ("rel_yaw", "offset")}
