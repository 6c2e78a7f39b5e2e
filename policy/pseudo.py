"""Online pseudo-demonstration generator in JAX (jit + vmap): Instant Policy section 3.4 / note 9.3.

One *pseudo-task* = a few objects from the mesh bank (`meshes.py`) and a waypoint program written
in the objects' frames. Each of its N + 1 demos re-samples the object placements (x, y, yaw on
the table z = 0) and the start pose, then moves the EE through the waypoints at <= 1 cm / 3 deg
per step (lerp + slerp) into a fixed T_max buffer. A grip close attaches the nearest object
within `capture_radius_m` of the TCP rigidly to the EE; an open releases it; push segments carry
their object. N demos become the context (L waypoints each, `waypoints.select`); the last one is
the *live* demo from which `samples_per_task` training samples are drawn at random steps t, with
targets T_t^-1 T_{t+j} (j = 1..T, padded with the final pose) and grips g_{t+j}.

Program families (`p_template` of the tasks use the templates, equally often; the rest are random):
  0 grasp        pre-grasp (open), top-down grasp (close), lift
  1 pick-place   pre-grasp, grasp, lift, above the target object, place on / beside it (open), retreat
  2 push         closed gripper above, pre-push, contact, push 5-15 cm (a pure translation; the
                 object is carried), retreat
  3 arc          pre-grasp, grasp, three waypoints on an arc about a horizontal (30-80 deg, lifting
                 the far edge) or vertical (+-30-100 deg) hinge at the object's edge (the object
                 turns with it), release, retreat upwards
  4 lid          slot 1 (a `lid` plate of the bank) lies on slot 0 (a container, tray or box),
                 hinged at one top edge: grasp near the far edge, three arc waypoints (40-100 deg),
                 release, retreat; half the tasks open it, half start open and close it
  5 random       2-6 waypoints at surface points pushed out along the normal, approach between
                 -normal and straight down, random roll, random grips with >= 1 toggle
Grips are continuous (+1 open, -1 closed): `p_partial_grip` of the template tasks close to the
hook grip `partial_grip` (-0.6, the open_lid expert's 0.2). A toggle holds the pose for
`grip_hold_steps` steps (1: the executor waits for the fingers at run time). Plans fit the T_max
buffer: a long one starts closer to its first waypoint, then holds its toggles shorter (down to 5
steps); one that still does not fit is marked `ok` False and left out of the loss (never cut
mid-motion).
Augmentations: `p_recover` of the live samples start from a perturbed pose (<= 4 cm, 15 deg) and
their targets return to the reference at the step spacing first (recovery); `p_flip` of the
samples get their *input* grip flipped; `p_one_demo` of the tasks mask all but one context demo.

Clouds: every object's bank samples moved by its pose, back-face culled against the virtual
cameras (a sample is kept when its normal faces at least one), then up to a random budget
U{valid_points_lo..valid_points_hi} (48-320 of P = 512: library demo waypoints hold 60-260 valid
points, live observations ~256) drawn without replacement by Gumbel-top-k over the kept ones; slots beyond the kept count repeat valid slots and are
invalid (the `envs.observation` padding rule). Then expressed in the EE frame of that step
(`geometry.to_frame`, the same call the executor makes).

Output of `sample_batch` (B tasks, S samples per task), the layout `train.py` consumes:
  demo: points [B, N, L, P, 3] (EE frame), valid [B, N, L, P], T [B, N, L, 4, 4] (world EE poses),
        g [B, N, L] (+1 open, -1 closed), mask [B, N] bool
  cur:  points [B, S, P, 3] (EE frame), valid [B, S, P], g [B, S] (input grip, maybe flipped)
  T_gt [B, S, T, 4, 4] (targets in the current EE frame), g_gt [B, S, T]
  ok [B] bool (every demo fits the buffer; False tasks get zero loss weight)
  diagnostics (`train_steps.strip_batch` drops them): kind [B], need [B, N + 1] steps each demo's
  plan needs, t [B, S] the live samples' steps, hold [B, S] bool (the live demo does not move
  from step t to t + 1 before its end: a grip hold), first_rot [B, N + 1] rotation (rad) of each
  demo's first move (start pose to its first waypoint)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from radar_mjx.policy import geometry as geo, waypoints
from radar_mjx.policy.config import IPConfig
from radar_mjx.policy.programs import (BASE_KINDS, LID_KIND, N_TEMPLATES, PICK_PLACE, PUSH, RANDOM, Rand, n_steps,
                                       place_objects, rotate_about, sample_program, start_pose, up_offset,
                                       waypoint_pose)

# Virtual depth cameras [C, 3] m, world frame: the values of `radar_mjx.envs.observation.
# DEFAULT_CAMERAS` (copied, since `policy` does not import the env package beyond its math).
CAMERAS = ((1.3, 0.0, 0.9), (0.3, 0.9, 0.9), (0.3, -0.9, 0.9))



@dataclasses.dataclass(frozen=True)
class PseudoConfig:
    n_objects: int = 3
    """Object slots per scene (1..n_objects present)."""
    object_count_probs: tuple[float, ...] = (0.2, 0.6, 0.2)
    """Probability of 1, 2, 3 present objects (pick-place forces >= 2)."""
    samples_per_task: int = 4
    """S live samples drawn from each task's live demo (the context is encoded once for them)."""
    t_max: int = 256
    """Trajectory buffer steps; longer demos are truncated."""
    max_waypoints: int = 6
    """K program waypoints."""
    p_template: float = 0.5
    """Fraction of tasks from the templates (the rest are random waypoint tasks)."""
    p_flip: float = 0.1
    """Fraction of samples whose input grip state is flipped."""
    p_recover: float = 0.3
    """Fraction of samples that start perturbed and recover to the reference."""
    p_one_demo: float = 0.5
    """Fraction of tasks with a single context demo (the others use all n_demos)."""
    workspace_lo: tuple[float, float] = (0.35, -0.25)
    """Object placement box, min (x, y) m."""
    workspace_hi: tuple[float, float] = (0.65, 0.25)
    """Object placement box, max (x, y) m."""
    start_lo: tuple[float, float, float] = (0.3, -0.3, 0.15)
    """Start TCP position box, min (x, y, z) m."""
    start_hi: tuple[float, float, float] = (0.7, 0.3, 0.4)
    """Start TCP position box, max (x, y, z) m."""
    start_tilt_deg: float = 20.0
    """Max tilt of the start orientation away from top-down."""
    start_yaw_deg: float = 75.0
    """Start yaw within +- this of the home yaw (finger axis along world x, as the robot's home
    pose and every library demo start). With the flip rule (programs._program) a first move then
    turns < 90 deg the way the scene says; a full-circle start made its direction a coin flip."""
    goal_gap_m: tuple[float, float] = (0.04, 0.20)
    """Push tasks: free gap (m) between the part's and the goal's bounding circles at placement."""
    capture_radius_m: float = 0.03
    """A close attaches the nearest object if a surface sample lies within this of the TCP."""
    wp_noise_m: float = 0.002
    """Per-demo noise on each program waypoint (std, m)."""
    wp_noise_deg: float = 2.0
    """Per-demo noise on each program waypoint (std, deg)."""
    recover_max_m: float = 0.04
    """Max translation of a recovery perturbation (m)."""
    recover_max_deg: float = 15.0
    """Max rotation of a recovery perturbation (deg)."""
    cameras: tuple[tuple[float, float, float], ...] = CAMERAS
    """Virtual cameras for back-face culling, world frame (m)."""
    valid_points_lo: int = 48
    """Fewest valid points of a training cloud: each cloud keeps U{lo..hi} of its visible points
    (clipped to P), as library demo waypoints hold 60-260 and live observations ~256 of 512."""
    valid_points_hi: int = 320
    """Most valid points of a training cloud (see valid_points_lo)."""
    grip_hold_steps: int = 1
    """Steps a grip toggle holds the pose. 1: the executor waits for the fingers at run time
    (executor.settle_and_done, the expert's ~0.5 s), since a longer hold is not observable from
    the policy's input (nothing says where in the hold it is); `demo_sources.load_source` shrinks the
    real demos' waits the same way (`demos.compress_waits`)."""
    p_partial_grip: float = 0.15
    """Fraction of template tasks whose closes are the partial hook grip (`partial_grip`)."""
    partial_grip: float = -0.6
    """The hook grip in the policy convention (the open_lid expert's command 0.2 = 2 * 0.2 - 1)."""

    def __post_init__(self):
        if self.max_waypoints < 6:
            raise ValueError(f"max_waypoints must be >= 6 (the longest template), got {self.max_waypoints}")
        if len(self.object_count_probs) != self.n_objects:
            raise ValueError("object_count_probs needs one probability per object count 1..n_objects")
        if not 1 <= self.valid_points_lo <= self.valid_points_hi:
            raise ValueError("need 1 <= valid_points_lo <= valid_points_hi")
        if self.grip_hold_steps < 1:
            raise ValueError(f"grip_hold_steps must be >= 1, got {self.grip_hold_steps}")


def bank_to_device(bank: dict) -> dict:
    """The arrays of a mesh bank that the generator uses: geometry as jnp float32, kind int32."""
    out = {k: jnp.asarray(bank[k], jnp.float32) for k in ("points", "normals", "extents")}
    if "kind" in bank:
        out["kind"] = jnp.asarray(bank["kind"], jnp.int32)
    return out


# ----------------------------------------------------------------------------------------------
# Demos: placement, segments, dense states
# ----------------------------------------------------------------------------------------------


def _surface_world(bank, ids, objs):
    """Bank samples of each object slot moved by objs [n, 4, 4]: points, normals [n, S, 3]."""
    pts = geo.transform(objs, bank["points"][ids])
    nrm = jnp.einsum("nij,nsj->nsi", objs[:, :3, :3], bank["normals"][ids])
    return pts, nrm


def make_demo(key, bank, ids, present, prog, cfg: IPConfig, pcfg: PseudoConfig) -> dict:
    """One demo of a program: segment arrays (2K segments: move to waypoint i, then toggle at it).

    Returns {"T0", "T1" [2K, 4, 4], "n" [2K] steps, "grip" [2K], "att" [2K] attached slot or -1,
    "rel" [2K, 4, 4] (attached object in the EE frame), "objs" [2K, n_obj, 4, 4] (poses at the
    segment start), "start" [4, 4], "g0" [], "objs0" [n_obj, 4, 4], "length" [] steps}.
    """
    K = pcfg.max_waypoints
    ext = bank["extents"][ids]
    r = Rand(key, n_uniform=ids.shape[0] * 17 + 24, n_normal=6 * K + 8)
    objs = place_objects(r, ext, pcfg, ring=jnp.any(prog["reach"] > 0))   # a push goal goes near its part
    # A lid program: slot 1 sits on slot 0's top, turned open by lid0 about its hinge.
    lid_pose = objs[0] @ geo.make_pose(jnp.eye(3), up_offset(ext[0][2]))
    lid_pose = lid_pose @ rotate_about(jnp.eye(4), prog["hinge_p"], prog["hinge_a"], prog["lid0"])
    objs = jnp.where(prog["lid"] & (jnp.arange(ids.shape[0]) == 1)[:, None, None], lid_pose[None], objs)
    objs0 = objs
    rest = objs
    start = start_pose(r, pcfg)
    tn = pcfg.wp_noise_m * r.normal((K, 3))
    rn = jnp.deg2rad(pcfg.wp_noise_deg) * r.normal((K, 3))
    slots = jnp.arange(ids.shape[0])

    def waypoint(carry, i):
        objs, rest, att, rel, P, g, flips, decided, bad = carry
        valid = i < prog["n"]
        ref = prog["ref"][i]
        push = prog["push"][i] & valid
        noise = geo.make_pose(geo.so3_exp(rn[i]), tn[i])
        W, flips, decided, short = waypoint_pose(prog, i, rest, ext, P, noise, flips, decided)
        bad = bad | (push & short)        # no room left to push: the task is left out of the loss
        flat = W[:3, 3].at[2].set(P[2, 3])
        W = jnp.where(push, geo.make_pose(P[:3, :3], flat), W)  # pushes slide on the table: no turn, no lift
        a_move = jnp.where(push, ref, att)
        r_move = jnp.where(push, geo.pose_inv(P) @ objs[ref], rel)
        seg_move = (P, W, jnp.where(valid, n_steps(P, W, cfg), 0), g, a_move, r_move, objs)
        objs = jnp.where((slots == a_move)[:, None, None] & valid, (W @ r_move)[None], objs)
        rest = jnp.where((slots == ref)[:, None, None] & push, objs, rest)
        # grip toggle at the waypoint: a close grabs the nearest object within the capture radius
        g_new = jnp.where(valid, prog["grip"][i], g)
        toggled = g_new != g
        closing, opening = toggled & (g_new < g), toggled & (g_new > g)
        pts, _ = _surface_world(bank, ids, objs)
        dmin = jnp.min(jnp.linalg.norm(pts - W[:3, 3], axis=-1), axis=-1)
        dmin = jnp.where(present, dmin, jnp.inf)
        cand = jnp.argmin(dmin).astype(jnp.int32)
        grab = closing & (dmin[cand] < pcfg.capture_radius_m)
        released = opening & (att >= 0)
        rest = jnp.where((slots == att)[:, None, None] & released, objs, rest)
        att = jnp.where(grab, cand, jnp.where(opening, -1, att))
        rel = jnp.where(grab, geo.pose_inv(W) @ objs[cand], rel)
        seg_toggle = (W, W, jnp.where(toggled, pcfg.grip_hold_steps, 0), g_new, att, rel, objs)
        segs = jax.tree.map(lambda a, b: jnp.stack([a, b]), seg_move, seg_toggle)
        return (objs, rest, att, rel, jnp.where(valid, W, P), g_new, flips, decided, bad), segs

    no = jnp.zeros((K,), bool)
    carry = (objs, rest, jnp.array(-1, jnp.int32), jnp.eye(4), start, prog["g0"], no, no, jnp.asarray(False))
    carry, segs = jax.lax.scan(waypoint, carry, jnp.arange(K))
    names = ("T0", "T1", "n", "grip", "att", "rel", "objs")
    out = {k: v.reshape((2 * K,) + v.shape[2:]) for k, v in zip(names, segs)}
    out["n"] = out["n"].astype(jnp.int32)
    return _fit_buffer(out, start, objs0, prog["g0"], ~carry[-1], cfg, pcfg)


def _fit_buffer(out: dict, start, objs0, g0, good, cfg: IPConfig, pcfg: PseudoConfig) -> dict:
    """A demo's segments (`make_demo`) fitted to the t_max buffer, with its start, length and
    fits (good [] and within the buffer)."""
    # Fit the buffer: a plan longer than t_max starts closer to its first waypoint (the start moves
    # along the first segment's own path), so no demo is cut mid-motion; one that still does not
    # fit is marked (`fits` False) and its task is left out of the loss.
    need = 1 + jnp.sum(out["n"])
    excess = need - pcfg.t_max
    n0 = out["n"][0]
    n0_new = jnp.maximum(n0 - jnp.maximum(excess, 0), 1)
    start_new = geo.interpolate(out["T1"][0], out["T0"][0], (n0_new / jnp.maximum(n0, 1)).astype(jnp.float32))
    start = jnp.where(excess > 0, start_new, start)
    out["T0"] = out["T0"].at[0].set(start)
    out["n"] = out["n"].at[0].set(jnp.where(excess > 0, n_steps(start, out["T1"][0], cfg), n0))
    need = 1 + jnp.sum(out["n"])
    # Still too long: shorten the grip holds (odd segments; a hold does not move) down to 5 steps.
    hold = (jnp.arange(out["n"].shape[0]) % 2 == 1) & (out["n"] > 0)
    n_hold = jnp.maximum(jnp.sum(hold), 1)
    cut = jnp.ceil(jnp.maximum(need - pcfg.t_max, 0) / n_hold).astype(jnp.int32)
    short = jnp.maximum(out["n"] - cut, jnp.minimum(out["n"], 5))
    out["n"] = jnp.where(hold, short, out["n"])
    need = 1 + jnp.sum(out["n"])
    out.update(start=start, g0=g0, objs0=objs0, need=need.astype(jnp.int32), fits=(need <= pcfg.t_max) & good,
               length=jnp.minimum(need, pcfg.t_max).astype(jnp.int32))
    return out


def state_at(demo: dict, t: jax.Array):
    """(T_WE [4, 4], grip [], object poses [n_obj, 4, 4], attached slot [], rel [4, 4]) at step t."""
    t = jnp.clip(t, 0, demo["length"] - 1)
    c = jnp.cumsum(demo["n"])
    s = jnp.clip(jnp.searchsorted(c, t, side="left", method="compare_all"), 0, c.shape[0] - 1)
    m = t - (c[s] - demo["n"][s])
    u = m / jnp.maximum(demo["n"][s], 1)
    T = geo.interpolate(demo["T0"][s], demo["T1"][s], u.astype(jnp.float32))
    first = t == 0
    T = jnp.where(first, demo["start"], T)
    grip = jnp.where(first, demo["g0"], demo["grip"][s])
    att = jnp.where(first, -1, demo["att"][s])
    rel = demo["rel"][s]
    objs = jnp.where(first, demo["objs0"], demo["objs"][s])
    slots = jnp.arange(objs.shape[0])
    objs = jnp.where((slots == att)[:, None, None], (T @ rel)[None], objs)
    return T, grip, objs, att, rel


def render(key, bank, ids, present, objs, P: int, cameras=CAMERAS, cap=None):
    """Culled, segmented cloud of the scene: points [P, 3] world (m), valid [P] bool; at most
    `cap` [] int valid points (default P)."""
    pts, nrm = _surface_world(bank, ids, objs)  # [n, S, 3]
    cams = jnp.asarray(cameras, jnp.float32)
    vis = jnp.any(jnp.einsum("nsd,nscd->nsc", nrm, cams[None, None] - pts[:, :, None]) > 0, -1)
    ok = (vis & present[:, None]).reshape(-1)
    pts = pts.reshape(-1, 3)
    scores = jnp.where(ok, jax.random.gumbel(key, ok.shape), -jnp.inf)
    _, order = jax.lax.top_k(scores, P)
    n_valid = jnp.minimum(jnp.sum(ok), P if cap is None else jnp.clip(cap, 1, P))
    slot = jnp.arange(P)
    idx = order[slot % jnp.maximum(n_valid, 1)]
    return pts[idx], slot < n_valid


def point_cap(key, P: int, pcfg: PseudoConfig) -> jax.Array:
    """A random valid-point budget [] int32 ~ U{lo..hi} clipped to P (pcfg.valid_points_lo/hi)."""
    lo, hi = min(pcfg.valid_points_lo, P), min(pcfg.valid_points_hi, P)
    return jax.random.randint(key, (), lo, hi + 1)


def still_step(T0: jax.Array, T1: jax.Array, eps_m: float = 1e-5, eps_rad: float = 1e-4) -> jax.Array:
    """[] bool: the EE does not move from pose T0 to T1 [4, 4] (a grip hold, not a motion step)."""
    return (jnp.linalg.norm(T1[:3, 3] - T0[:3, 3]) < eps_m) & (geo.rot_angle(T0[:3, :3].T @ T1[:3, :3]) < eps_rad)


def dense_track(demo: dict, t_max: int):
    """Poses [t_max, 4, 4] and grips [t_max] of every buffer step (clipped past the end)."""
    T, g, _, _, _ = jax.vmap(lambda t: state_at(demo, t))(jnp.arange(t_max))
    return T, g


# ----------------------------------------------------------------------------------------------
# Tasks and batches
# ----------------------------------------------------------------------------------------------


def sample_task(key, bank: dict, cfg: IPConfig, pcfg: PseudoConfig, steps: jax.Array | None = None) -> dict:
    """One pseudo-task -> one training record (unbatched layout of `sample_batch`). steps [S]
    int32: the live samples' steps (clipped to the live demo; default random), so two calls with
    one key give the same task sampled at other steps (probes of consecutive chunks)."""
    N, L, P, H, S = cfg.n_demos, cfg.n_waypoints, cfg.n_points, cfg.horizon, pcfg.samples_per_task
    n_obj = pcfg.n_objects
    k_task, k_prog, k_demo, k_ctx, k_live = jax.random.split(key, 5)
    r = Rand(k_task, n_uniform=n_obj + 4, n_normal=1)
    ids = r.randint(0, bank["points"].shape[0], (n_obj,))
    kind = jnp.where(r.uniform() < pcfg.p_template, r.randint(0, N_TEMPLATES), RANDOM)
    cdf = jnp.cumsum(jnp.asarray(pcfg.object_count_probs))
    n_present = 1 + jnp.sum(r.uniform() > cdf[:-1])
    # Goals: a push needs its goal (slot 1), a pick-place its goal and marker (slots 1, 2), a lid its base.
    n_present = jnp.where((kind == PUSH) | (kind == 4), jnp.maximum(n_present, 2), n_present)
    n_present = jnp.where(kind == PICK_PLACE, jnp.maximum(n_present, min(3, n_obj)), n_present)
    # A lid task: slot 0 a base (container, tray, box), slot 1 a lid, when the bank has them.
    if "kind" in bank:
        kb = bank["kind"]
        base_ok = jnp.isin(kb, jnp.asarray(BASE_KINDS))
        lid_ok = kb == LID_KIND
        gb = jax.random.gumbel(jax.random.fold_in(k_task, 1), (2, kb.shape[0]))
        use = (kind == 4) & jnp.any(base_ok) & jnp.any(lid_ok)
        ids = jnp.where(use, ids.at[0].set(jnp.argmax(jnp.where(base_ok, gb[0], -jnp.inf)))
                        .at[1].set(jnp.argmax(jnp.where(lid_ok, gb[1], -jnp.inf))), ids)
    present = jnp.arange(n_obj) < n_present
    n_ctx = jnp.where(r.uniform() < pcfg.p_one_demo, 1, N)
    d_mask = jnp.arange(N) < n_ctx
    prog = sample_program(k_prog, bank, ids, n_present, kind, pcfg)
    demos = jax.vmap(lambda k: make_demo(k, bank, ids, present, prog, cfg, pcfg))(jax.random.split(k_demo, N + 1))
    ctx_demos = jax.tree.map(lambda x: x[:N], demos)
    live = jax.tree.map(lambda x: x[N], demos)

    # Context: L waypoints per demo, clouds in each waypoint's EE frame.
    def context_one(demo, key):
        Td, gd = dense_track(demo, pcfg.t_max)
        idx = waypoints.select(Td, gd, demo["length"], L, trans_step_m=cfg.trans_step_m,
                               rot_step_deg=cfg.rot_step_deg)
        T, g, objs, _, _ = jax.vmap(lambda t: state_at(demo, t))(idx)
        ks = jax.random.split(key, 2 * L).reshape(2, L, -1)
        caps = jax.vmap(lambda k: point_cap(k, P, pcfg))(ks[1])
        pts, valid = jax.vmap(lambda k, o, c: render(k, bank, ids, present, o, P, pcfg.cameras, c))(
            ks[0], objs, caps)
        return geo.to_frame(pts, T), valid, T, g

    d_pts, d_valid, d_T, d_g = jax.vmap(context_one)(ctx_demos, jax.random.split(k_ctx, N))

    # Live samples.
    def live_one(key, t_given):
        k_r, k_c = jax.random.split(key)
        r = Rand(k_r, n_uniform=8, n_normal=6)
        t = r.randint(0, live["length"])
        t = t if steps is None else jnp.clip(t_given, 0, live["length"] - 1)
        T_t, g_t, objs, att, rel = state_at(live, t)
        recover = r.uniform() < pcfg.p_recover
        delta = geo.make_pose(r.rotation(jnp.deg2rad(pcfg.recover_max_deg)),
                              r.unit() * r.uniform(0.005, pcfg.recover_max_m))
        delta = jnp.where(recover, delta, jnp.eye(4))
        n_r = jnp.where(recover, n_steps(jnp.eye(4), delta, cfg), 0)
        T_cur = T_t @ delta
        slots = jnp.arange(objs.shape[0])
        objs = jnp.where((slots == att)[:, None, None], (T_cur @ rel)[None], objs)
        j = jnp.arange(1, H + 1)
        back = T_t @ geo.interpolate(jnp.broadcast_to(delta, (H, 4, 4)), jnp.broadcast_to(jnp.eye(4), (H, 4, 4)),
                                     jnp.clip(j / jnp.maximum(n_r, 1), 0.0, 1.0))
        T_ref, g_ref, _, _, _ = jax.vmap(lambda tt: state_at(live, tt))(t + jnp.maximum(j - n_r, 0))
        T_tgt = jnp.where((j <= n_r)[:, None, None], back, T_ref)
        g_tgt = jnp.where(j <= n_r, g_t, g_ref)
        k_c, k_cap = jax.random.split(k_c)
        pts, valid = render(k_c, bank, ids, present, objs, P, pcfg.cameras, point_cap(k_cap, P, pcfg))
        g_in = jnp.where(r.uniform() < pcfg.p_flip, -g_t, g_t)
        T_next = state_at(live, t + 1)[0]
        hold = (t < live["length"] - 1) & still_step(T_t, T_next)
        return geo.to_frame(pts, T_cur), valid, g_in, geo.relative(T_cur, T_tgt), g_tgt, t, hold

    t_in = jnp.zeros((S,), jnp.int32) if steps is None else jnp.asarray(steps, jnp.int32)
    c_pts, c_valid, c_g, T_gt, g_gt, t, hold = jax.vmap(live_one)(jax.random.split(k_live, S), t_in)
    return {"demo": {"points": d_pts, "valid": d_valid, "T": d_T, "g": d_g, "mask": d_mask},
            "cur": {"points": c_pts, "valid": c_valid, "g": c_g},
            "T_gt": T_gt, "g_gt": g_gt, "ok": jnp.all(demos["fits"]), "kind": kind, "need": demos["need"],
            "t": t, "hold": hold,
            "first_rot": jax.vmap(lambda a, b: geo.rot_angle(a[:3, :3].T @ b[:3, :3]))(demos["T0"][:, 0], demos["T1"][:, 0])}


def sample_batch(key, bank: dict, n_tasks: int, cfg: IPConfig, pcfg: PseudoConfig,
                 steps: jax.Array | None = None) -> dict:
    """`n_tasks` independent pseudo-tasks (see the module docstring for the layout). Jittable;
    the same key gives the same batch. steps [n_tasks, S]: the live steps (`sample_task`)."""
    keys = jax.random.split(key, n_tasks)
    if steps is None:
        return jax.vmap(lambda k: sample_task(k, bank, cfg, pcfg))(keys)
    return jax.vmap(lambda k, s: sample_task(k, bank, cfg, pcfg, s))(keys, steps)


# ----------------------------------------------------------------------------------------------
# Occupancy pretraining scenes
# ----------------------------------------------------------------------------------------------


def sample_occupancy(key, bank: dict, bank_q: dict, n_scenes: int, n_queries: int, cfg: IPConfig,
                     pcfg: PseudoConfig) -> dict:
    """Scenes for encoder pretraining: the pseudo-task object layouts seen from a random EE-like
    frame (random SO(3) + position near the objects), a culled P-point cloud and occupancy
    queries of the present objects, all in that frame.

    bank_q: {"queries" [B, Q, 3], "occ" [B, Q]} (device arrays). Returns points [n, P, 3],
    valid [n, P], queries [n, n_queries, 3], occ [n, n_queries] bool.
    """
    def one(key):
        k_r, k_c, k_q = jax.random.split(key, 3)
        n_obj = pcfg.n_objects
        r = Rand(k_r, n_uniform=n_obj * 19 + 24, n_normal=4)   # place_objects draws 2 x 8 ring candidates too
        ids = r.randint(0, bank["points"].shape[0], (n_obj,))
        cdf = jnp.cumsum(jnp.asarray(pcfg.object_count_probs))
        n_present = 1 + jnp.sum(r.uniform() > cdf[:-1])
        present = jnp.arange(n_obj) < n_present
        objs = place_objects(r, bank["extents"][ids], pcfg)
        pts, valid = render(k_c, bank, ids, present, objs, cfg.n_points, pcfg.cameras)
        centre = jnp.sum(jnp.where(valid[:, None], pts, 0), 0) / jnp.maximum(jnp.sum(valid), 1)
        frame = geo.make_pose(r.rotation(jnp.pi), centre + r.uniform(-0.15, 0.15, (3,)))
        # Queries: uniformly from the present objects' query sets.
        Q = bank_q["queries"].shape[1]
        u = jax.random.uniform(k_q, (2, n_queries))
        slot = jnp.minimum(jnp.floor(u[0] * n_present), n_present - 1).astype(jnp.int32)
        qi = jnp.minimum(jnp.floor(u[1] * Q), Q - 1).astype(jnp.int32)
        q_local = bank_q["queries"][ids[slot], qi]
        q = jnp.einsum("nij,nj->ni", objs[slot, :3, :3], q_local) + objs[slot, :3, 3]
        occ = bank_q["occ"][ids[slot], qi]
        return geo.to_frame(pts, frame), valid, geo.to_frame(q, frame), occ

    p, v, q, o = jax.vmap(one)(jax.random.split(key, n_scenes))
    return {"points": p, "valid": v, "queries": q, "occ": o}
