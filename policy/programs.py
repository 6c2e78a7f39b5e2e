"""Pseudo-demo waypoint programs (Instant Policy section 3.4): the program families of `pseudo.py`
written as K waypoints in the objects' frames, plus the small pose and random-number helpers the
generator shares. See `pseudo.py` for the families and the demos made from a program."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo
from radar_mjx.policy.config import IPConfig

if TYPE_CHECKING:
    from radar_mjx.policy.pseudo import PseudoConfig

N_TEMPLATES = 5
PICK_PLACE, PUSH = 1, 2           # families whose goal is another object (slot 1; pick-place: slot 2 marks it)
# Mesh-bank kinds (meshes.KINDS indices) the lid template uses: bases and lids.
BASE_KINDS = (7, 10, 11, 12)      # lidbox, container, tray, hingebox
LID_KIND = 13                     # lid
RANDOM = 5


# ----------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------


class Rand:
    """A block of uniforms and normals drawn with two PRNG calls, handed out in order.

    Each `jax.random` call inlines a threefry hash into the HLO; drawing blocks keeps the
    generator's program (and its compile time) small. The order of the draws is static.
    """

    def __init__(self, key: jax.Array, n_uniform: int = 48, n_normal: int = 16):
        ku, kn = jax.random.split(key)
        self._u = jax.random.uniform(ku, (n_uniform,))
        self._z = jax.random.normal(kn, (n_normal,))
        self._i = self._j = 0

    def uniform(self, lo=0.0, hi=1.0, shape=()):
        n = int(np.prod(shape))
        if self._i + n > self._u.shape[0]:
            raise ValueError("Rand: out of uniforms; raise n_uniform")
        v = self._u[self._i:self._i + n].reshape(shape)
        self._i += n
        return lo + (jnp.asarray(hi) - lo) * v

    def normal(self, shape=()):
        n = int(np.prod(shape))
        if self._j + n > self._z.shape[0]:
            raise ValueError("Rand: out of normals; raise n_normal")
        v = self._z[self._j:self._j + n].reshape(shape)
        self._j += n
        return v

    def bernoulli(self, p=0.5, shape=()):
        return self.uniform(shape=shape) < p

    def randint(self, lo, hi, shape=()):
        """Integers in [lo, hi) (hi may be traced)."""
        v = jnp.floor(self.uniform(lo, hi, shape)).astype(jnp.int32)
        return jnp.clip(v, lo, jnp.asarray(hi) - 1)

    def unit(self):
        v = self.normal((3,))
        return v / jnp.maximum(jnp.linalg.norm(v), 1e-9)

    def rotation(self, max_angle):
        """Rotation about a uniform random axis by an angle uniform in [0, max_angle]."""
        return geo.so3_exp(self.unit() * self.uniform(0.0, max_angle))


def rotz(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, l = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, o], -1), jnp.stack([s, c, o], -1), jnp.stack([o, o, l], -1)], -2)


def rotate_about(T, point, axis, angle):
    """Pose T [4, 4] rotated by `angle` about the line through `point` along unit `axis`."""
    R = geo.so3_exp(axis * angle)
    return geo.make_pose(R @ T[:3, :3], R @ (T[:3, 3] - point) + point)


def offset_local(T, d):
    """T moved by d [3] expressed in its own frame."""
    return geo.make_pose(T[:3, :3], T[:3, 3] + T[:3, :3] @ d)


def offset_world(T, d):
    return geo.make_pose(T[:3, :3], T[:3, 3] + d)


def up_offset(h):
    return jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), h])


FLIP = geo.make_pose(rotz(jnp.asarray(jnp.pi)), jnp.zeros(3))   # 180 deg about the EE's own z (approach) axis


def _support(T, e, d):
    """Half-width [] of a bounding box (extents e [3], pose T [4, 4]) along the unit xy direction d [2]."""
    local = T[:2, :2].T @ d
    return jnp.abs(e[0] / 2 * local[0]) + jnp.abs(e[1] / 2 * local[1])


def aimed_frame(rest, ext, ref, aim):
    """The frame a goal-directed waypoint is written in (`_program`): at slot ref's rest position,
    z up, x towards slot aim's position. rest [n, 4, 4] object poses, ext [n, 3] extents (m).
    Returns (F [4, 4], ref's support along x [] m, free gap [] m between ref's and aim's bounding
    boxes along x)."""
    c, a = rest[ref][:2, 3], rest[aim][:2, 3]
    v = a - c
    dist = jnp.linalg.norm(v)
    d = jnp.where(dist > 1e-6, v / jnp.maximum(dist, 1e-9), jnp.array([1.0, 0.0]))
    F = geo.make_pose(rotz(jnp.arctan2(d[1], d[0])), jnp.stack([c[0], c[1], rest[ref][2, 3]]))
    s_ref = _support(rest[ref], ext[ref], d)
    return F, s_ref, dist - s_ref - _support(rest[aim], ext[aim], d)


def waypoint_pose(prog, i, rest, ext, P, noise, flips, decided):
    """World pose [4, 4] of program waypoint i in one demo: rest [n, 4, 4] object rest poses,
    ext [n, 3], P [4, 4] the EE pose before it, noise [4, 4] the demo's waypoint noise; flips,
    decided [K] bool the symmetry groups' choices so far. Returns (W, flips, decided, short []
    bool: a goal-directed waypoint found less than 5 mm of free gap to reach across)."""
    ref, aim = prog["ref"][i], prog["aim"][i]
    F, s_ref, gap = aimed_frame(rest, ext, ref, jnp.maximum(aim, 0))
    shift = jnp.stack([prog["sup"][i] * s_ref + prog["reach"][i] * gap, 0.0, 0.0])
    base = jnp.where(aim >= 0, F @ geo.make_pose(jnp.eye(3), shift), rest[ref])
    W = base @ prog["pose"][i] @ noise
    grp = prog["flip"][i]
    gi = jnp.maximum(grp, 0)
    W_f = W @ FLIP
    nearer = geo.rot_angle(P[:3, :3].T @ W_f[:3, :3]) < geo.rot_angle(P[:3, :3].T @ W[:3, :3])
    sym = (grp >= 0) & (i < prog["n"])
    f = jnp.where(decided[gi], flips[gi], nearer)
    W = jnp.where(sym & f, W_f, W)
    flips = flips.at[gi].set(jnp.where(sym, f, flips[gi]))
    decided = decided.at[gi].set(decided[gi] | sym)
    return W, flips, decided, (aim >= 0) & (prog["reach"][i] > 0) & (gap < 0.005)


def n_steps(T0, T1, cfg: IPConfig):
    d = jnp.linalg.norm(T1[:3, 3] - T0[:3, 3])
    a = geo.rot_angle(T0[:3, :3].T @ T1[:3, :3])
    n = jnp.maximum(jnp.ceil(d / cfg.trans_step_m - 1e-4), jnp.ceil(a / jnp.deg2rad(cfg.rot_step_deg) - 1e-4))
    return jnp.maximum(n, 1).astype(jnp.int32)


# ----------------------------------------------------------------------------------------------
# Scenes: placements and start poses
# ----------------------------------------------------------------------------------------------


def place_objects(r: Rand, ext, pcfg: PseudoConfig, tries: int = 8, ring=False):
    """Object poses [n_obj, 4, 4] on the table, yaw random, avoiding overlaps (bounding circles).
    ring [] bool: slot 1 (a push goal) goes around slot 0 with a free gap of pcfg.goal_gap_m
    between their bounding circles, in a random direction."""
    n = ext.shape[0]
    lo, hi = jnp.array(pcfg.workspace_lo), jnp.array(pcfg.workspace_hi)
    cand = r.uniform(lo, hi, (n, tries, 2))
    yaw = r.uniform(-jnp.pi, jnp.pi, (n,))
    rad = 0.5 * jnp.linalg.norm(ext[:, :2], axis=-1)
    ang = r.uniform(-jnp.pi, jnp.pi, (tries,))
    dist = rad[0] + rad[1 % n] + r.uniform(pcfg.goal_gap_m[0], pcfg.goal_gap_m[1], (tries,))
    placed = []
    for i in range(n):
        c = cand[i]
        if i == 1:
            c = jnp.where(ring, placed[0] + dist[:, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1), c)
        ok = jnp.ones((tries,), bool)
        for j, pj in enumerate(placed):
            ok &= jnp.linalg.norm(c - pj, axis=-1) > rad[i] + rad[j] + 0.01
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), tries - 1)
        placed.append(c[pick])
    xy = jnp.stack(placed)
    return geo.make_pose(rotz(yaw), jnp.concatenate([xy, jnp.zeros((n, 1))], -1))


def start_pose(r: Rand, pcfg: PseudoConfig):
    """Start TCP pose: a box position, top-down within start_yaw_deg of the robot's home yaw (the
    finger axis along world x, `top_down(0)`), tilted up to start_tilt_deg."""
    p = r.uniform(jnp.array(pcfg.start_lo), jnp.array(pcfg.start_hi), (3,))
    yaw = jnp.deg2rad(pcfg.start_yaw_deg) * r.uniform(-1.0, 1.0)
    R = r.rotation(jnp.deg2rad(pcfg.start_tilt_deg)) @ geo.top_down(yaw)
    return geo.make_pose(R, p)


# ----------------------------------------------------------------------------------------------
# Programs: K waypoints in object frames
# ----------------------------------------------------------------------------------------------


def _program(ref, poses, grips, push, n, g0, lid=False, lid0=0.0, hinge_p=None, hinge_a=None, aim=None, sup=None,
             reach=None, flip=None):
    """A program dict: ref [K] slot per waypoint, pose [K, 4, 4] (in the slot's rest frame, or in
    the aimed frame where aim >= 0), grip [K], push [K], n [] used waypoints, g0 [] start grip;
    lid [] (slot 1 is a lid hinged on slot 0's top: hinge point hinge_p [3] and axis hinge_a [3]
    in the lid's frame, opened lid0 [] rad at the start).

    Goal-directed waypoints (`pseudo.aimed_frame`): aim [K] slot (-1: none) makes the pose relative
    to the frame at ref's rest position whose x points at aim's position (z up), shifted along x
    by sup [K] x ref's support (its bounding box's half-width along x) plus reach [K] x the free gap
    between ref and aim along x; so a push can end where the part touches the goal whatever the
    layout of the demo. flip [K] symmetry group (-1: none): the parallel gripper is the same
    turned 180 deg about its axis, so each demo takes, for the whole group, the variant whose
    first waypoint is the nearer turn from the pose before it (the rotation a demo shows is then
    the scene's, not a coin flip)."""
    z3 = jnp.zeros(3)
    K = len(poses)
    arr = lambda v, d, t: jnp.full((K,), d, t) if v is None else jnp.asarray(v, t)  # noqa: E731
    return {"ref": jnp.asarray(ref, jnp.int32), "pose": jnp.stack(poses), "grip": jnp.asarray(grips, jnp.float32),
            "push": jnp.asarray(push, bool), "n": jnp.asarray(n, jnp.int32), "g0": jnp.asarray(g0, jnp.float32),
            "lid": jnp.asarray(lid, bool), "lid0": jnp.asarray(lid0, jnp.float32),
            "hinge_p": z3 if hinge_p is None else hinge_p, "hinge_a": z3 if hinge_a is None else hinge_a,
            "aim": arr(aim, -1, jnp.int32), "sup": arr(sup, 0.0, jnp.float32), "reach": arr(reach, 0.0, jnp.float32),
            "flip": arr(flip, 0, jnp.int32)}


def _pad(lst, K):
    return lst + [lst[-1]] * (K - len(lst))


def _grasp(r: Rand, e):
    """Top-down grasp pose in the object frame for extents e [3] (fingers across the shorter side;
    which of the two 180-deg variants a demo uses is the flip rule's); returns (pose, TCP height)."""
    ex, ey, ez = e[0], e[1], e[2]
    yaw = jnp.where(ex < ey, 0.0, jnp.pi / 2) + jnp.deg2rad(10.0) * r.normal()
    xy = r.uniform(-0.2, 0.2, (2,)) * jnp.minimum(ex, ey) / 2
    z = jnp.maximum(ez - r.uniform(0.01, 0.03), ez / 2)
    return geo.make_pose(geo.top_down(yaw), jnp.stack([xy[0], xy[1], z])), z


def _approach(r: Rand, T, lo=0.06, hi=0.12):
    return offset_local(T, up_offset(-r.uniform(lo, hi)))


def _tpl_grasp(r: Rand, ext, K):
    g, _ = _grasp(r, ext[0])
    lift = offset_world(g, up_offset(r.uniform(0.06, 0.15)))
    poses = [_approach(r, g), g, lift]
    return _program(_pad([0, 0, 0], K), _pad(poses, K), _pad([1.0, -1.0, -1.0], K), [False] * K, 3, 1.0)


def _tpl_pick_place(r: Rand, ext, K):
    """Grasp slot 0, lift, place it on top of slot 1 (the goal) or next to it, then release and
    retreat. The place pose is written in the frame the goal and slot 2 (a marker) define (x from
    the goal towards the marker): both are in every cloud, so the place position and yaw are the
    scene's; next to the goal means on the side at 0 / 90 / 180 / 270 deg from the marker."""
    g, zg = _grasp(r, ext[0])
    lift = offset_world(g, up_offset(r.uniform(0.06, 0.15)))
    e1 = ext[1]
    yaw = r.uniform(-jnp.pi / 2, jnp.pi / 2)
    on_top = r.bernoulli()
    phi = (jnp.pi / 2) * r.randint(0, 4)
    r0 = 0.5 * jnp.linalg.norm(ext[0][:2])
    r1 = 0.5 * jnp.linalg.norm(e1[:2])
    side = (r0 + r1 + r.uniform(0.01, 0.03)) * jnp.stack([jnp.cos(phi), jnp.sin(phi)])
    xy = jnp.where(on_top, r.uniform(-0.01, 0.01, (2,)), side)
    z = jnp.where(on_top, e1[2], 0.0) + zg + 0.005
    place = geo.make_pose(geo.top_down(yaw), jnp.stack([xy[0], xy[1], z]))
    pre = offset_world(place, up_offset(r.uniform(0.05, 0.12)))
    retreat = _approach(r, place)
    poses = [_approach(r, g), g, lift, pre, place, retreat]
    return _program(_pad([0, 0, 0, 1, 1, 1], K), _pad(poses, K), _pad([1.0, -1.0, -1.0, -1.0, 1.0, 1.0], K),
                    [False] * K, 6, 1.0, aim=_pad([-1, -1, -1, 2, 2, 2], K), flip=_pad([0, 0, 0, 1, 1, 1], K))


def _tpl_push(r: Rand, ext, K):
    """Push slot 0 (the part) straight at slot 1 (the goal) until it touches it or stops up to
    2 cm short: closed (or open) gripper above, pre-push, contact with the part's far side from
    the goal, push, retreat up. The waypoints are in the aimed frame (x from the part towards the
    goal), shifted by the part's support and the free gap of each demo's own layout."""
    e = ext[0]
    z = jnp.minimum(r.uniform(0.01, 0.03), 0.8 * e[2])
    R = geo.top_down(jnp.asarray(-jnp.pi / 2))  # hand x along the push direction (+x of the aimed frame)
    contact = geo.make_pose(R, jnp.stack([jnp.asarray(-0.005), 0.0, z]))
    pre = offset_world(contact, jnp.stack([-r.uniform(0.02, 0.05), 0.0, 0.0]))
    high = offset_world(pre, up_offset(r.uniform(0.05, 0.12)))
    end = offset_world(contact, jnp.stack([-r.uniform(0.0, 0.02), 0.0, 0.0]))
    retreat = offset_world(end, up_offset(r.uniform(0.05, 0.1)))
    g0 = jnp.where(r.bernoulli(), 1.0, -1.0)
    poses = [high, pre, contact, end, retreat]
    # The end and the retreat reach across the gap: after the push the gap is what `end` left
    # of it, so the retreat lands above the end.
    return _program(_pad([0] * 5, K), _pad(poses, K), _pad([-1.0] * 5, K),
                    _pad([False, False, False, True, False], K), 5, g0, aim=_pad([1] * 5, K),
                    sup=_pad([-1.0] * 5, K), reach=_pad([0.0, 0.0, 0.0, 1.0, 1.0], K))


def _tpl_arc(r: Rand, ext, K):
    e = ext[0]
    g, _ = _grasp(r, e)
    vertical = r.bernoulli(0.4)
    along_x = r.bernoulli()
    sgn = jnp.where(r.bernoulli(), 1.0, -1.0)
    zero = jnp.zeros_like(sgn)
    # Horizontal hinge on the top edge at -sgn * half-extent, along x or y; vertical hinge at a corner.
    hx = jnp.where(along_x, jnp.stack([zero, -sgn * e[1] / 2, e[2]]), jnp.stack([-sgn * e[0] / 2, zero, e[2]]))
    ax_h = jnp.where(along_x, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    hv = jnp.stack([-sgn * e[0] / 2, -e[1] / 2, zero])
    point = jnp.where(vertical, hv, hx)
    axis = jnp.where(vertical, jnp.array([0.0, 0.0, 1.0]), ax_h)
    # Grasp near the edge opposite a horizontal hinge.
    gp = jnp.where(along_x, jnp.stack([zero, sgn * 0.3 * e[1], zero]), jnp.stack([sgn * 0.3 * e[0], zero, zero]))
    g = offset_world(g, jnp.where(vertical, jnp.zeros(3), gp))
    theta = jnp.deg2rad(jnp.where(vertical, r.uniform(30.0, 100.0), r.uniform(30.0, 80.0)))
    # Horizontal hinges lift the far edge: sign such that the grasp point goes up.
    up = jnp.cross(axis, g[:3, 3] - point)[2]
    theta = jnp.where(vertical, theta * jnp.where(r.bernoulli(), 1.0, -1.0), theta * jnp.where(up >= 0, 1.0, -1.0))
    arcs = [rotate_about(g, point, axis, theta * f) for f in (1 / 3, 2 / 3, 1.0)]
    retreat = offset_world(arcs[-1], up_offset(r.uniform(0.05, 0.08)))
    poses = [_approach(r, g), g] + arcs + [retreat]
    return _program([0] * K, _pad(poses, K), _pad([1.0, -1.0, -1.0, -1.0, 1.0, 1.0], K), [False] * K, 6, 1.0)


def _tpl_lid(r: Rand, ext, K):
    """Open or close a lid: slot 1 lies on slot 0's top, hinged along one of its top edges (x or
    y); grasp near the far edge, three waypoints on the arc (40-100 deg), release, retreat up.
    Closing starts with the lid open by the arc's angle and turns it back down."""
    e = ext[1]
    g, _ = _grasp(r, e)
    along_x = r.bernoulli()
    sgn = jnp.where(r.bernoulli(), 1.0, -1.0)
    zero = jnp.zeros_like(sgn)
    point = jnp.where(along_x, jnp.stack([zero, -sgn * e[1] / 2, zero]), jnp.stack([-sgn * e[0] / 2, zero, zero]))
    axis = jnp.where(along_x, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    gp = jnp.where(along_x, jnp.stack([zero, sgn * 0.35 * e[1], zero]), jnp.stack([sgn * 0.35 * e[0], zero, zero]))
    g = offset_world(g, gp)
    theta = jnp.deg2rad(r.uniform(40.0, 100.0))
    theta = theta * jnp.where(jnp.cross(axis, g[:3, 3] - point)[2] >= 0, 1.0, -1.0)  # the far edge goes up
    close = r.bernoulli()
    turn = jnp.where(close, -theta, theta)
    arcs = [rotate_about(g, point, axis, turn * f) for f in (1 / 3, 2 / 3, 1.0)]
    retreat = offset_world(arcs[-1], up_offset(r.uniform(0.05, 0.08)))
    poses = [_approach(r, g), g] + arcs + [retreat]
    return _program([1] * K, _pad(poses, K), _pad([1.0, -1.0, -1.0, -1.0, 1.0, 1.0], K), [False] * K, 6, 1.0,
                    lid=True, lid0=jnp.where(close, theta, 0.0), hinge_p=point, hinge_a=axis)


def _tpl_random(r: Rand, bank, ids, n_present, K):
    n = r.randint(2, K + 1)
    obj = r.randint(0, n_present, (K,))
    S = bank["points"].shape[1]
    si = r.randint(0, S, (K,))
    p = bank["points"][ids[obj], si]  # [K, 3] object frame
    nrm = bank["normals"][ids[obj], si]
    p = p + nrm * r.uniform(0.0, 0.05, (K, 1))
    w = r.uniform(shape=(K, 1))
    z = -(w * nrm + (1 - w) * jnp.array([0.0, 0.0, 1.0]))
    z = jnp.where(jnp.linalg.norm(z, axis=-1, keepdims=True) < 1e-3, jnp.array([0.0, 0.0, -1.0]), z)
    R = geo.frame_from_z(z, r.uniform(-jnp.pi, jnp.pi, (K,)))
    poses = geo.make_pose(R, p)
    g0 = jnp.where(r.bernoulli(), 1.0, -1.0)
    grips = jnp.where(r.bernoulli(0.5, (K,)), 1.0, -1.0)
    # Guarantee a toggle among the first n waypoints: flip waypoint k onward if there is none.
    k = r.randint(0, n)
    none = jnp.all(jnp.where(jnp.arange(K) < n, grips == g0, True))
    grips = jnp.where(none & (jnp.arange(K) >= k), -g0, grips)
    return _program(obj, list(poses), grips, jnp.zeros((K,), bool), n, g0, flip=jnp.arange(K))


def sample_program(key, bank, ids, n_present, kind, pcfg: PseudoConfig):
    """One waypoint program (dict of [K] arrays) of family `kind` (0..4) for objects ids [n_obj]."""
    K = pcfg.max_waypoints
    ext = bank["extents"][ids]
    r = Rand(key, n_uniform=160, n_normal=16)
    progs = [_tpl_grasp(r, ext, K), _tpl_pick_place(r, ext, K), _tpl_push(r, ext, K),
             _tpl_arc(r, ext, K), _tpl_lid(r, ext, K), _tpl_random(r, bank, ids, n_present, K)]
    prog = jax.tree.map(lambda *xs: jnp.stack(xs)[kind], *progs)
    # Hook grips: some template tasks close partially (the open_lid expert's 0.2 command).
    partial = (kind < RANDOM) & r.bernoulli(pcfg.p_partial_grip)
    prog["grip"] = jnp.where(partial & (prog["grip"] < 0), pcfg.partial_grip, prog["grip"])
    return prog
