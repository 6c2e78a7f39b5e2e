"""Demo-retargeting executor: imitate ONE retrieved demo from the current masked point cloud.

The demo is reduced to L waypoints (EE pose, gripper, time) plus the segmented clouds of its
reference objects at those waypoints. Each waypoint is expressed relative to one reference:

* `REF_OBJ`  - the manipulated object (approach and grasp; lid skills: the box),
* `REF_DEST` - the destination (after the grasp: container, tray, bottom block, or the
  object's own start pose for back-to-initial steps, given as an anchor cloud),
* `REF_PAIR` - the object/destination pair (pushing: translation of the object, yaw of the
  object -> destination direction).

At the start and at every re-estimation waypoint (gripper changes; for pushes every waypoint
in free space) the executor estimates the rigid transform from the demo's reference cloud
at that waypoint to the current one: centroid alignment, a coarse-to-fine yaw search over a
symmetric chamfer score, then translation refinement by nearest neighbours (ICP-style).
Waypoints are mapped with that transform and tracked with a minimum-jerk time law at the
demo's timing. The parallel gripper is
symmetric under a half turn about its z axis, so at begin the executor takes whichever of the
demo's hand orientation and its half turn needs the smaller wrist turn from the current hand
(a ~180 deg turn drives the last joint into its limit and the arm stalls there). A push pair
whose object is already near its destination keeps its previous rotation (the direction
between two nearby centroids is noise). After a grasp the object's offset in the hand is measured from the cloud and
corrected, so the object (not the hand) lands where the demo put it.

Cross-shape imitation (`Adapt`, optional): when the retrieved demo moved an object of another
shape (a demo of the nearest shape, envs.shapes), cloud registration between two different
shapes says nothing reliable about yaw or height, so the transforms come from the geometry:
  obj  - the demo object's centroid onto the current one; the fingers turned to close across the
         current cloud's narrowest horizontal width (the turn nearest the demo's, for round shapes);
         the TCP at the current object's grasp height (`obj_dz` = its grasp height - the demo's);
  dest - the registration's xy and yaw, but the height from the supports: the current support
         (container floor, flat top) minus the demo's (`dest_dz`), plus `obj_dz`; a return to the
         start pose (an anchor of another shape) is a pure translation;
  pair - a push starts farther back by the difference of the objects' half-widths (`push_dhalf`).
Without an Adapt, or with both flags off, every transform is the plain registration above.

Everything is batched over worlds with fixed shapes and jit-compiled; frames are world,
metres, quaternions (w,x,y,z). `batched_begin` / `batched_act` are the batched entry points; the
Executor protocol (policy/protocol.py) around them is policy/retarget_executor.py.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs.math import min_jerk, so3_exp, so3_log
from radar_mjx.envs.rows import first_matches
from radar_mjx.policy.rows import update_rows

REF_OBJ, REF_DEST, REF_PAIR = 0, 1, 2
YAW_COARSE = 36          # 10 deg grid, on COARSE_POINTS of each cloud
YAW_FINE = 11            # +-5 deg at 1 deg, on all points
COARSE_POINTS = 48
ICP_ITERS = 8
YAW_PRIOR = 0.003        # m of chamfer per rad of |yaw|: among near-ties (symmetric objects) prefer small turns
PAIR_MIN_DIST = 0.03    # m: below this object->destination distance a push direction is noise
BIG = 1e3


@dataclasses.dataclass(frozen=True)
class DemoContext:
    """One demo per world, as arrays with a leading world axis W.

    T [W,L,4,4] waypoint EE poses; grip [W,L] command in [0,1] (1 open); t [W,L] s from start;
    ref [W,L] int (REF_*); reest [W,L] bool (re-estimate the transform at this waypoint);
    obj_pts [W,L,Pd,3], obj_ok [W,L,Pd]: the manipulated object's cloud at each waypoint;
    dest_pts/dest_ok likewise for the destination (or the object's start cloud for
    back-to-initial demos).
    """

    T: jax.Array
    grip: jax.Array
    t: jax.Array
    ref: jax.Array
    reest: jax.Array
    obj_pts: jax.Array
    obj_ok: jax.Array
    dest_pts: jax.Array
    dest_ok: jax.Array


@dataclasses.dataclass(frozen=True)
class RetargetState:
    """Per-world executor state: the demo, the current waypoint transform per reference
    (T_ref [W,3,4,4]: demo -> scene for obj, dest, pair), the in-hand correction [W,3],
    the executor clock t [W] s, the index of the last re-estimated waypoint [W] and the
    gripper flip [W] (True: every demo hand orientation is turned 180 deg about the TCP z
    axis, an equivalent grasp for the symmetric parallel gripper, chosen at begin for the
    smaller wrist turn)."""

    demo: DemoContext
    T_ref: jax.Array
    hand_fix: jax.Array
    clock: jax.Array
    last: jax.Array
    flip: jax.Array


@dataclasses.dataclass(frozen=True)
class Adapt:
    """Per-world cross-shape settings (see the module docstring), arrays [W] (one world: []):
    cross_obj / cross_dest: the demo's object / destination has another shape than the current one;
    obj_dz: current grasp height - demo grasp height (m); dest_dz: current support height - demo
    support height (m); demo_axis: the demo hand's closing axis (hand y) at its grasp, world yaw (rad);
    anchor: the destination is the object's start pose; push_dhalf: current - demo half-width along
    a push (m)."""

    cross_obj: jax.Array
    cross_dest: jax.Array
    obj_dz: jax.Array
    dest_dz: jax.Array
    demo_axis: jax.Array
    anchor: jax.Array
    push_dhalf: jax.Array

    @staticmethod
    def none(w: int) -> "Adapt":
        """No adaptation for w worlds."""
        z = jnp.zeros(w)
        return Adapt(cross_obj=jnp.zeros(w, bool), cross_dest=jnp.zeros(w, bool), obj_dz=z, dest_dz=z, demo_axis=z,
                     anchor=jnp.zeros(w, bool), push_dhalf=z)


for _cls in (DemoContext, RetargetState, Adapt):
    jax.tree_util.register_dataclass(_cls, data_fields=[f.name for f in dataclasses.fields(_cls)], meta_fields=[])


# --- registration -----------------------------------------------------------------------

def _rotz(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2)


def _centroid(p, ok):
    w = ok.astype(p.dtype)
    return jnp.sum(p * w[..., None], -2) / jnp.maximum(jnp.sum(w, -1, keepdims=True), 1.0)


def _nn_dist(a, a_ok, b, b_ok):
    """For every point of a [N,3]: distance to the nearest valid point of b [M,3] -> ([N], index [N])."""
    d2 = jnp.sum(a * a, -1)[:, None] + jnp.sum(b * b, -1)[None, :] - 2.0 * a @ b.T
    d2 = jnp.where(b_ok[None, :], jnp.maximum(d2, 0.0), BIG)
    return jnp.sqrt(jnp.min(d2, -1) + 1e-12), jnp.argmin(d2, -1)


def _chamfer(a, a_ok, b, b_ok):
    da, _ = _nn_dist(a, a_ok, b, b_ok)
    db, _ = _nn_dist(b, b_ok, a, a_ok)
    wa, wb = a_ok.astype(a.dtype), b_ok.astype(b.dtype)
    return (jnp.sum(da * wa) / jnp.maximum(wa.sum(), 1) + jnp.sum(db * wb) / jnp.maximum(wb.sum(), 1)) / 2


def register(src, src_ok, dst, dst_ok):
    """Rigid yaw + translation taking cloud src [N,3] onto dst [M,3] -> T [4,4].

    Centroids are aligned, yaw is searched coarse-to-fine on the symmetric chamfer distance
    plus a small prior on |yaw| (a cup or cube has equally good yaws; the smallest turn wins),
    then the translation is refined with nearest-neighbour residuals. If either cloud is
    empty the identity is returned (the caller keeps its previous transform).
    """
    cs, cd = _centroid(src, src_ok), _centroid(dst, dst_ok)
    s0, d0 = src - cs, dst - cd

    def score(yaw):
        return _chamfer(s0 @ _rotz(yaw).T, src_ok, d0, dst_ok) + YAW_PRIOR * jnp.abs(yaw)

    def coarse_score(yaw):
        n = COARSE_POINTS
        return _chamfer(s0[:n] @ _rotz(yaw).T, src_ok[:n], d0[:n], dst_ok[:n]) + YAW_PRIOR * jnp.abs(yaw)

    coarse = jnp.linspace(-jnp.pi, jnp.pi, YAW_COARSE, endpoint=False)
    y0 = coarse[jnp.argmin(jax.vmap(coarse_score)(coarse))]
    fine = y0 + jnp.deg2rad(jnp.arange(YAW_FINE) - YAW_FINE // 2)
    yaw = fine[jnp.argmin(jax.vmap(score)(fine))]
    R = _rotz(yaw)
    t = cd - R @ cs

    def icp(t, _):
        moved = src @ R.T + t
        d, j = _nn_dist(moved, src_ok, dst, dst_ok)
        w = (src_ok & (d < 0.02)).astype(src.dtype)
        resid = jnp.sum((dst[j] - moved) * w[:, None], 0) / jnp.maximum(w.sum(), 1.0)
        return t + resid, None

    t, _ = jax.lax.scan(icp, t, None, length=ICP_ITERS)
    T = jnp.eye(4).at[:3, :3].set(R).at[:3, 3].set(t)
    valid = (src_ok.sum() > 3) & (dst_ok.sum() > 3)
    return jnp.where(valid, T, jnp.eye(4))


def pair_transform(obj_src, obj_src_ok, dest_src, dest_src_ok, obj_dst, obj_dst_ok, dest_dst, dest_dst_ok,
                   T_obj=None, R_prev=None):
    """Transform [4,4] that moves the demo object onto the current one and turns the demo
    object->destination direction (xy) onto the current one (for pushes). With T_obj (the
    object's cloud registration) the object's position comes from it rather than from the
    partial-view centroid, which shifts with the object's yaw.

    Once the object is near its destination (closer than PAIR_MIN_DIST in the demo or now,
    e.g. the retreat after the last push) that direction is centroid noise and would spin the
    hand at random; the rotation R_prev [3,3] (the previous estimate; identity if None) is
    kept there and only the translation follows the object."""
    a0, b0 = _centroid(obj_src, obj_src_ok), _centroid(dest_src, dest_src_ok)
    a1, b1 = _centroid(obj_dst, obj_dst_ok), _centroid(dest_dst, dest_dst_ok)
    if T_obj is not None:
        a1 = T_obj[:3, :3] @ a0 + T_obj[:3, 3]
    yaw0 = jnp.arctan2(b0[1] - a0[1], b0[0] - a0[0])
    yaw1 = jnp.arctan2(b1[1] - a1[1], b1[0] - a1[0])
    near = jnp.minimum(jnp.linalg.norm((b0 - a0)[:2]), jnp.linalg.norm((b1 - a1)[:2])) < PAIR_MIN_DIST
    R = jnp.where(near, jnp.eye(3) if R_prev is None else R_prev, _rotz(yaw1 - yaw0))
    t = a1 - R @ a0
    return jnp.eye(4).at[:3, :3].set(R).at[:3, 3].set(t)


# --- executor ---------------------------------------------------------------------------

def _select_cloud(points, ids, valid, obj_id, n):
    """The n points [n,3] of object obj_id in a cloud (first n matches; ok [n])."""
    m = valid & (ids == obj_id)
    take = first_matches(m, n)
    return points[take], m[take]



def _zmin(p, ok):
    return jnp.min(jnp.where(ok, p[:, 2], BIG))


AXIS_STEPS = 36            # candidate closing axes over [0, pi)
AXIS_PRIOR = 0.003         # m of width per rad of turn away from the demo's axis: ties go to the smaller turn


def narrow_axis(p, ok, prior):
    """Closing-axis yaw (rad, mod pi) across the narrowest horizontal width of cloud p [N,3] (valid ok
    [N]); near-ties (round or square footprints) go to the axis nearest `prior`."""
    a = jnp.linspace(0.0, jnp.pi, AXIS_STEPS, endpoint=False)
    proj = p[:, :2] @ jnp.stack([jnp.cos(a), jnp.sin(a)], 0)                  # [N, A]
    width = jnp.max(jnp.where(ok[:, None], proj, -BIG), 0) - jnp.min(jnp.where(ok[:, None], proj, BIG), 0)
    dev = jnp.abs(_wrap_half(a - prior))
    return a[jnp.argmin(width + AXIS_PRIOR * dev)]


def _wrap_half(x):
    """x wrapped to [-pi/2, pi/2) (an axis is the same line after a half turn)."""
    return jnp.mod(x + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def _cross_obj(src, src_ok, dst, dst_ok, ad: Adapt):
    """Geometric grasp transform [4,4] for a demo object of another shape (module docstring)."""
    cs, cd = _centroid(src, src_ok), _centroid(dst, dst_ok)
    th = _wrap_half(narrow_axis(dst, dst_ok, ad.demo_axis) - ad.demo_axis)
    R = _rotz(th)
    t = (cd - R @ cs).at[2].set(_zmin(dst, dst_ok) - _zmin(src, src_ok) + ad.obj_dz)
    return jnp.eye(4).at[:3, :3].set(R).at[:3, 3].set(t)


def _cross_dest(T_reg, src, src_ok, dst, dst_ok, ad: Adapt):
    """Destination transform [4,4] for a demo of another shape: registration xy/yaw (a translation for
    an anchor), height from the supports and the grasp (module docstring)."""
    cs, cd = _centroid(src, src_ok), _centroid(dst, dst_ok)
    T = jnp.where(ad.anchor, jnp.eye(4).at[:3, 3].set(cd - cs), T_reg)
    return T.at[2, 3].set(_zmin(dst, dst_ok) - _zmin(src, src_ok) + ad.dest_dz + ad.obj_dz)


def _estimate(demo: DemoContext, k, ref_next, cur_obj, cur_obj_ok, cur_dest, cur_dest_ok, T_prev=None,
              adapt: Adapt | None = None):
    """Transforms [3,4,4] (obj, dest, pair) from demo waypoint k to the current clouds.

    Only the reference used next (`ref_next`) is registered (one cloud registration per
    world); the other rows are identity and are not used by the caller. T_prev [3,4,4]: the
    transforms in use (the pair keeps its rotation where the push direction is degenerate).
    adapt: cross-shape settings of this world (None: plain registration).
    """
    to_dest = ref_next == REF_DEST
    eye = jnp.eye(4)
    pick = lambda a, b: jnp.where(to_dest, a, b)  # noqa: E731
    src, src_ok = pick(demo.dest_pts[k], demo.obj_pts[k]), pick(demo.dest_ok[k], demo.obj_ok[k])
    dst, dst_ok = pick(cur_dest, cur_obj), pick(cur_dest_ok, cur_obj_ok)
    T_reg = register(src, src_ok, dst, dst_ok)
    if adapt is not None:
        T_dest = jnp.where(adapt.cross_obj | adapt.cross_dest, _cross_dest(T_reg, src, src_ok, dst, dst_ok, adapt),
                           T_reg)
        T_obj = jnp.where(adapt.cross_obj, _cross_obj(src, src_ok, dst, dst_ok, adapt), T_reg)
        T_reg = jnp.where(to_dest, T_dest, T_obj)
    T_pair = pair_transform(demo.obj_pts[k], demo.obj_ok[k], demo.dest_pts[k], demo.dest_ok[k],
                            cur_obj, cur_obj_ok, cur_dest, cur_dest_ok, T_obj=jnp.where(to_dest, eye, T_reg),
                            R_prev=None if T_prev is None else T_prev[REF_PAIR, :3, :3])
    if adapt is not None:   # a wider object: the pusher starts farther back along the push
        d = (_centroid(cur_dest, cur_dest_ok) - _centroid(cur_obj, cur_obj_ok)).at[2].set(0.0)
        n = d / jnp.maximum(jnp.linalg.norm(d), 1e-6)
        T_pair = T_pair.at[:3, 3].add(jnp.where(adapt.cross_obj, -adapt.push_dhalf, 0.0) * n)
    return jnp.stack([jnp.where(to_dest, eye, T_reg), jnp.where(to_dest, T_reg, eye), T_pair])


def _interp_pose(Ta, Tb, s):
    """Pose between Ta and Tb [4,4] at s in [0,1]: lerp position, geodesic rotation."""
    Ra, Rb = Ta[:3, :3], Tb[:3, :3]
    R = Ra @ so3_exp(s * so3_log(Ra.T @ Rb))
    p = Ta[:3, 3] + s * (Tb[:3, 3] - Ta[:3, 3])
    return jnp.eye(4).at[:3, :3].set(R).at[:3, 3].set(p)


_FLIP = jnp.diag(jnp.array([-1.0, -1.0, 1.0]))  # 180 deg about the TCP z axis


def _demo_pose(demo: DemoContext, i, flip):
    """Demo waypoint i [4,4], its hand turned 180 deg about the TCP z axis where flip."""
    T = demo.T[i]
    return T.at[:3, :3].set(jnp.where(flip, T[:3, :3] @ _FLIP, T[:3, :3]))


def _mapped(state_T_ref, hand_fix, demo: DemoContext, i, flip):
    """Waypoint i mapped into the scene with the transform of its reference (the first
    segment too: starting it at the current hand instead was measured worse, close_box
    0.97 -> 0.90, as that path is no longer the demo's path relative to the object and
    clips the open lid)."""
    T = state_T_ref[demo.ref[i]] @ _demo_pose(demo, i, flip)
    fix = jnp.where(demo.ref[i] == REF_DEST, 1.0, 0.0) * hand_fix
    return T.at[:3, 3].add(fix)


def _rot_angle(Ra, Rb):
    """Angle (rad) of the rotation between Ra and Rb [3,3]."""
    c = (jnp.trace(Ra.T @ Rb) - 1.0) / 2.0
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def _world_begin(demo: DemoContext, ee, cur_obj, cur_obj_ok, cur_dest, cur_dest_ok, adapt: Adapt | None = None):
    T_ref = _estimate(demo, 0, demo.ref[0], cur_obj, cur_obj_ok, cur_dest, cur_dest_ok, adapt=adapt)
    # Gripper symmetry: of the demo's hand orientation and its 180 deg turn about the TCP z
    # axis (the same grasp for a parallel gripper), take the one whose first mapped waypoint
    # is closer to the current hand (a 150-180 deg wrist turn leaves the IK stuck at a limit).
    L = demo.t.shape[0]
    i1 = jnp.minimum(1, L - 1)
    R1 = (T_ref[demo.ref[i1]] @ demo.T[i1])[:3, :3]
    flip = _rot_angle(ee[:3, :3], R1 @ _FLIP) < _rot_angle(ee[:3, :3], R1)
    return RetargetState(demo=demo, T_ref=T_ref, hand_fix=jnp.zeros(3), clock=jnp.zeros(()),
                         last=jnp.zeros((), jnp.int32), flip=flip)


def _world_need(st: RetargetState, dt: float):
    """(need [] bool, k [] int): must waypoint k's transform be re-estimated in this call?"""
    demo = st.demo
    L = demo.t.shape[0]
    k = jnp.clip(jnp.sum(demo.t <= st.clock), 1, L - 1) - 1
    at_wp = jnp.abs(st.clock - demo.t[k]) < 0.5 * dt
    return demo.reest[k] & (k > st.last) & at_wp, k


def _world_act(st: RetargetState, ee, cur_obj, cur_obj_ok, cur_dest, cur_dest_ok, horizon: int, dt: float,
               T_new=None, adapt: Adapt | None = None):
    """One act() of one world. T_new [3,4,4]: transforms estimated at this call's waypoint (as
    `_estimate` gives them); computed here if None (the batched callers compute it only when
    some world needs it)."""
    demo = st.demo
    L = demo.t.shape[0]
    need, k_start = _world_need(st, dt)
    ref_next = demo.ref[jnp.minimum(k_start + 1, L - 1)]
    if T_new is None:
        T_new = _estimate(demo, k_start, ref_next, cur_obj, cur_obj_ok, cur_dest, cur_dest_ok, st.T_ref, adapt)
    # Only the reference used next is refreshed (the others keep their last estimate).
    use = jax.nn.one_hot(ref_next, 3, dtype=bool)
    T_ref = jnp.where((need & use)[:, None, None], T_new, st.T_ref)
    # In-hand correction at the grasp -> transport boundary: object offset from the TCP,
    # now versus in the demo (rotated into the scene).
    to_dest = (demo.ref[k_start] != REF_DEST) & (ref_next == REF_DEST)
    c_now = _centroid(cur_obj, cur_obj_ok)
    c_demo = _centroid(demo.obj_pts[k_start], demo.obj_ok[k_start])
    off_now = c_now - ee[:3, 3]
    T_k = _demo_pose(demo, k_start, st.flip)
    off_demo = T_k[:3, :3].T @ (c_demo - T_k[:3, 3])
    # Demo offset expressed with the current hand orientation.
    off_demo_now = ee[:3, :3] @ off_demo
    fix = jnp.where(need & to_dest & (cur_obj_ok.sum() > 3), off_demo_now - off_now, st.hand_fix)
    fix = fix.at[2].set(0.0)  # heights come from the destination; keep the correction planar
    last = jnp.where(need, k_start, st.last)
    st = dataclasses.replace(st, T_ref=T_ref, hand_fix=fix, last=last)

    # Next re-estimation waypoint after the current one bounds this call's horizon.
    idx = jnp.arange(L)
    later = demo.reest & (idx > k_start)
    t_stop = jnp.min(jnp.where(later, demo.t, demo.t[-1] + 10.0))
    times = jnp.minimum(st.clock + dt * (1 + jnp.arange(horizon)), t_stop)

    def target(tt):
        j = jnp.clip(jnp.sum(demo.t <= tt), 1, L - 1)
        t0, t1 = demo.t[j - 1], demo.t[j]
        s = jnp.clip((tt - t0) / jnp.maximum(t1 - t0, 1e-6), 0, 1)
        s = min_jerk(s)
        Ta = _mapped(T_ref, fix, demo, j - 1, st.flip)
        Tb = _mapped(T_ref, fix, demo, j, st.flip)
        T = _interp_pose(Ta, Tb, jnp.where(tt >= demo.t[-1], 1.0, s))
        return T, demo.grip[j]

    Ts, g = jax.vmap(target)(times)
    st = dataclasses.replace(st, clock=times[-1])
    done = st.clock >= demo.t[-1]
    return st, Ts, g, done


def batched_begin(mask, state, demo, ee, co, co_ok, cd, cd_ok, adapt: Adapt | None = None, rows: int | None = None):
    """Begin the worlds in `mask` [W] (others keep `state` bit for bit): the cloud registration runs
    for those worlds only, `rows` at a time (policy.rows.update_rows; none when no world begins).
    adapt: per-world cross-shape settings (None: none; the compiled graph is then the plain one)."""
    if adapt is None:
        return update_rows(_world_begin, mask, (demo, ee, co, co_ok, cd, cd_ok), state, rows=rows)
    return update_rows(_world_begin, mask, (demo, ee, co, co_ok, cd, cd_ok, adapt), state, rows=rows)


def batched_act(state, ee, co, co_ok, cd, cd_ok, horizon: int, dt: float, adapt: Adapt | None = None,
                rows: int | None = None):
    """act() for all worlds; the cloud registrations run only for the worlds that re-estimate now,
    `rows` at a time (policy.rows.update_rows). adapt: per-world cross-shape settings (None: none;
    the compiled graph is then the plain one)."""
    need, k = jax.vmap(lambda s: _world_need(s, dt))(state)
    L = state.demo.t.shape[1]
    ref_next = jnp.take_along_axis(state.demo.ref, jnp.minimum(k + 1, L - 1)[:, None], 1)[:, 0]
    w = need.shape[0]
    args = (state.demo, k, ref_next, co, co_ok, cd, cd_ok, state.T_ref) + (() if adapt is None else (adapt,))
    # Rows that do not re-estimate keep the identity: _world_act reads T_new only where `need`.
    T_new = update_rows(_estimate, need, args, jnp.tile(jnp.eye(4), (w, 3, 1, 1)), rows=rows)
    return jax.vmap(lambda s, e, a, b, c, d, t: _world_act(s, e, a, b, c, d, horizon, dt, t))(
        state, ee, co, co_ok, cd, cd_ok, T_new)


def demo_refs(skill: str, grip: np.ndarray, tcp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference kind [L] and re-estimation flags [L] of a demo's waypoints, by skill.

    tcp: [L, 3] waypoint TCP positions (m). pick_place/stack: waypoints follow the object up
    to the grasp and the straight lift after it (TCP within 3 cm in xy of the grasp point);
    the rest follow the destination, re-estimated at the switch (the object is then in the
    hand, so its offset in the hand is measured there too). push: the object/destination
    pair, re-estimated at every waypoint in free space (TCP >= 5 cm above its lowest point).
    Lid skills: the box, estimated once at the start.
    """
    L = len(grip)
    tcp = np.asarray(tcp, np.float64).reshape(L, -1)
    ref = np.zeros(L, np.int32)
    reest = np.zeros(L, bool)
    reest[0] = True
    closed = np.asarray(grip) < 0.5
    if skill in ("pick_place", "stack") and closed.any():
        g = int(np.argmax(closed))
        near = np.linalg.norm(tcp[:, :2] - tcp[g, :2], axis=-1) < 0.03
        last_obj = g
        while last_obj + 1 < L and near[last_obj + 1] and closed[last_obj + 1]:
            last_obj += 1
        ref[last_obj + 1:] = REF_DEST
        if last_obj + 1 < L:
            reest[last_obj] = True
    elif skill == "push":
        ref[:] = REF_PAIR
        reest |= tcp[:, -1] >= np.min(tcp[:, -1]) + 0.05
    return ref, reest
