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
  4 random       2-6 waypoints at surface points pushed out along the normal, approach between
                 -normal and straight down, random roll, random grips with >= 1 toggle
Augmentations: `p_recover` of the live samples start from a perturbed pose (<= 4 cm, 15 deg) and
their targets return to the reference at the step spacing first (recovery); `p_flip` of the
samples get their *input* grip flipped; `p_one_demo` of the tasks mask all but one context demo.

Clouds: every object's bank samples moved by its pose, back-face culled against the virtual
cameras (a sample is kept when its normal faces at least one), then P drawn without replacement
by Gumbel-top-k over the kept ones; slots beyond the kept count repeat valid slots and are
invalid (the `envs.observation` padding rule). Then expressed in the EE frame of that step
(`geometry.to_frame`, the same call the executor makes).

Output of `sample_batch` (B tasks, S samples per task), the layout `train.py` consumes:
  demo: points [B, N, L, P, 3] (EE frame), valid [B, N, L, P], T [B, N, L, 4, 4] (world EE poses),
        g [B, N, L] (+1 open, -1 closed), mask [B, N] bool
  cur:  points [B, S, P, 3] (EE frame), valid [B, S, P], g [B, S] (input grip, maybe flipped)
  T_gt [B, S, T, 4, 4] (targets in the current EE frame), g_gt [B, S, T]
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo, waypoints
from radar_mjx.policy.config import IPConfig

# Virtual depth cameras [C, 3] m, world frame: the values of `radar_mjx.envs.observation.
# DEFAULT_CAMERAS` (copied, since `policy` does not import the env package beyond its math).
CAMERAS = ((1.3, 0.0, 0.9), (0.3, 0.9, 0.9), (0.3, -0.9, 0.9))

N_TEMPLATES = 4
RANDOM = 4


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

    def __post_init__(self):
        if self.max_waypoints < 6:
            raise ValueError(f"max_waypoints must be >= 6 (the longest template), got {self.max_waypoints}")
        if len(self.object_count_probs) != self.n_objects:
            raise ValueError("object_count_probs needs one probability per object count 1..n_objects")


def bank_to_device(bank: dict) -> dict:
    """The arrays of a mesh bank that the generator uses, as jnp float32."""
    return {k: jnp.asarray(bank[k], jnp.float32) for k in ("points", "normals", "extents")}


# ----------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------


class _Rand:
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
            raise ValueError("_Rand: out of uniforms; raise n_uniform")
        v = self._u[self._i:self._i + n].reshape(shape)
        self._i += n
        return lo + (jnp.asarray(hi) - lo) * v

    def normal(self, shape=()):
        n = int(np.prod(shape))
        if self._j + n > self._z.shape[0]:
            raise ValueError("_Rand: out of normals; raise n_normal")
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


def _pose(R, p):
    return geo.make_pose(R, p)


def _rotz(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, l = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, o], -1), jnp.stack([s, c, o], -1), jnp.stack([o, o, l], -1)], -2)


def _rotate_about(T, point, axis, angle):
    """Pose T [4, 4] rotated by `angle` about the line through `point` along unit `axis`."""
    R = geo.so3_exp(axis * angle)
    return _pose(R @ T[:3, :3], R @ (T[:3, 3] - point) + point)


def _offset_local(T, d):
    """T moved by d [3] expressed in its own frame."""
    return _pose(T[:3, :3], T[:3, 3] + T[:3, :3] @ d)


def _offset_world(T, d):
    return _pose(T[:3, :3], T[:3, 3] + d)


def _up(h):
    return jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), h])


def _n_steps(T0, T1, cfg: IPConfig):
    d = jnp.linalg.norm(T1[:3, 3] - T0[:3, 3])
    a = geo.rot_angle(T0[:3, :3].T @ T1[:3, :3])
    n = jnp.maximum(jnp.ceil(d / cfg.trans_step_m - 1e-4), jnp.ceil(a / jnp.deg2rad(cfg.rot_step_deg) - 1e-4))
    return jnp.maximum(n, 1).astype(jnp.int32)


# ----------------------------------------------------------------------------------------------
# Programs: K waypoints in object frames
# ----------------------------------------------------------------------------------------------


def _program(ref, poses, grips, push, n, g0):
    return {"ref": jnp.asarray(ref, jnp.int32), "pose": jnp.stack(poses), "grip": jnp.asarray(grips, jnp.float32),
            "push": jnp.asarray(push, bool), "n": jnp.asarray(n, jnp.int32), "g0": jnp.asarray(g0, jnp.float32)}


def _pad(lst, K):
    return lst + [lst[-1]] * (K - len(lst))


def _grasp(r: _Rand, e):
    """Top-down grasp pose in the object frame for extents e [3]; returns (pose, TCP height)."""
    ex, ey, ez = e[0], e[1], e[2]
    yaw = jnp.where(ex < ey, 0.0, jnp.pi / 2) + jnp.deg2rad(10.0) * r.normal()
    yaw = yaw + jnp.pi * r.bernoulli()
    xy = r.uniform(-0.2, 0.2, (2,)) * jnp.minimum(ex, ey) / 2
    z = jnp.maximum(ez - r.uniform(0.01, 0.03), ez / 2)
    return _pose(geo.top_down(yaw), jnp.stack([xy[0], xy[1], z])), z


def _approach(r: _Rand, T, lo=0.06, hi=0.12):
    return _offset_local(T, _up(-r.uniform(lo, hi)))


def _tpl_grasp(r: _Rand, ext, K):
    g, _ = _grasp(r, ext[0])
    lift = _offset_world(g, _up(r.uniform(0.06, 0.15)))
    poses = [_approach(r, g), g, lift]
    return _program(_pad([0, 0, 0], K), _pad(poses, K), _pad([1.0, -1.0, -1.0], K), [False] * K, 3, 1.0)


def _tpl_pick_place(r: _Rand, ext, K):
    g, zg = _grasp(r, ext[0])
    lift = _offset_world(g, _up(r.uniform(0.06, 0.15)))
    e1 = ext[1]
    yaw = r.uniform(-jnp.pi, jnp.pi)
    on_top = r.bernoulli()
    phi = r.uniform(-jnp.pi, jnp.pi)
    r0 = 0.5 * jnp.linalg.norm(ext[0][:2])
    r1 = 0.5 * jnp.linalg.norm(e1[:2])
    side = (r0 + r1 + 0.02) * jnp.stack([jnp.cos(phi), jnp.sin(phi)])
    xy = jnp.where(on_top, r.uniform(-0.01, 0.01, (2,)), side)
    z = jnp.where(on_top, e1[2], 0.0) + zg + 0.005
    place = _pose(geo.top_down(yaw), jnp.stack([xy[0], xy[1], z]))
    pre = _offset_world(place, _up(r.uniform(0.05, 0.12)))
    retreat = _approach(r, place)
    poses = [_approach(r, g), g, lift, pre, place, retreat]
    return _program(_pad([0, 0, 0, 1, 1, 1], K), _pad(poses, K), _pad([1.0, -1.0, -1.0, -1.0, 1.0, 1.0], K),
                    [False] * K, 6, 1.0)


def _tpl_push(r: _Rand, ext, K):
    e = ext[0]
    phi = r.uniform(-jnp.pi, jnp.pi)
    d = jnp.stack([jnp.cos(phi), jnp.sin(phi), 0.0])
    rd = jnp.abs(e[0] / 2 * d[0]) + jnp.abs(e[1] / 2 * d[1])
    z = jnp.minimum(r.uniform(0.01, 0.03), 0.8 * e[2])
    R = geo.top_down(phi - jnp.pi / 2)  # hand x along the push direction
    contact = _pose(R, _up(z) - d * (rd + 0.005))
    pre = _offset_world(contact, -d * r.uniform(0.02, 0.05))
    high = _offset_world(pre, _up(r.uniform(0.05, 0.12)))
    end = _offset_world(contact, d * r.uniform(0.05, 0.15))
    retreat = _offset_world(end, _up(r.uniform(0.05, 0.1)))
    g0 = jnp.where(r.bernoulli(), 1.0, -1.0)
    poses = [high, pre, contact, end, retreat]
    return _program(_pad([0] * 5, K), _pad(poses, K), _pad([-1.0] * 5, K),
                    _pad([False, False, False, True, False], K), 5, g0)


def _tpl_arc(r: _Rand, ext, K):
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
    g = _offset_world(g, jnp.where(vertical, jnp.zeros(3), gp))
    theta = jnp.deg2rad(jnp.where(vertical, r.uniform(30.0, 100.0), r.uniform(30.0, 80.0)))
    # Horizontal hinges lift the far edge: sign such that the grasp point goes up.
    up = jnp.cross(axis, g[:3, 3] - point)[2]
    theta = jnp.where(vertical, theta * jnp.where(r.bernoulli(), 1.0, -1.0), theta * jnp.where(up >= 0, 1.0, -1.0))
    arcs = [_rotate_about(g, point, axis, theta * f) for f in (1 / 3, 2 / 3, 1.0)]
    retreat = _offset_world(arcs[-1], _up(r.uniform(0.05, 0.08)))
    poses = [_approach(r, g), g] + arcs + [retreat]
    return _program([0] * K, _pad(poses, K), _pad([1.0, -1.0, -1.0, -1.0, 1.0, 1.0], K), [False] * K, 6, 1.0)


def _tpl_random(r: _Rand, bank, ids, n_present, K):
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
    return {"ref": obj.astype(jnp.int32), "pose": poses, "grip": grips, "push": jnp.zeros((K,), bool),
            "n": n.astype(jnp.int32), "g0": g0}


def sample_program(key, bank, ids, n_present, kind, pcfg: PseudoConfig):
    """One waypoint program (dict of [K] arrays) of family `kind` (0..4) for objects ids [n_obj]."""
    K = pcfg.max_waypoints
    ext = bank["extents"][ids]
    r = _Rand(key, n_uniform=128, n_normal=16)
    progs = [_tpl_grasp(r, ext, K), _tpl_pick_place(r, ext, K), _tpl_push(r, ext, K),
             _tpl_arc(r, ext, K), _tpl_random(r, bank, ids, n_present, K)]
    return jax.tree.map(lambda *xs: jnp.stack(xs)[kind], *progs)


# ----------------------------------------------------------------------------------------------
# Demos: placement, segments, dense states
# ----------------------------------------------------------------------------------------------


def _place_objects(r: _Rand, ext, pcfg: PseudoConfig, tries: int = 8):
    """Object poses [n_obj, 4, 4] on the table, yaw random, avoiding overlaps (bounding circles)."""
    n = ext.shape[0]
    lo, hi = jnp.array(pcfg.workspace_lo), jnp.array(pcfg.workspace_hi)
    cand = r.uniform(lo, hi, (n, tries, 2))
    yaw = r.uniform(-jnp.pi, jnp.pi, (n,))
    rad = 0.5 * jnp.linalg.norm(ext[:, :2], axis=-1)
    placed = []
    for i in range(n):
        ok = jnp.ones((tries,), bool)
        for j, pj in enumerate(placed):
            ok &= jnp.linalg.norm(cand[i] - pj, axis=-1) > rad[i] + rad[j] + 0.01
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), tries - 1)
        placed.append(cand[i, pick])
    xy = jnp.stack(placed)
    return geo.make_pose(_rotz(yaw), jnp.concatenate([xy, jnp.zeros((n, 1))], -1))


def _start_pose(r: _Rand, pcfg: PseudoConfig):
    p = r.uniform(jnp.array(pcfg.start_lo), jnp.array(pcfg.start_hi), (3,))
    R = r.rotation(jnp.deg2rad(pcfg.start_tilt_deg)) @ geo.top_down(r.uniform(-jnp.pi, jnp.pi))
    return _pose(R, p)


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
    r = _Rand(key, n_uniform=ids.shape[0] * 17 + 8, n_normal=6 * K + 8)
    objs = _place_objects(r, ext, pcfg)
    objs0 = objs
    rest = objs
    start = _start_pose(r, pcfg)
    tn = pcfg.wp_noise_m * r.normal((K, 3))
    rn = jnp.deg2rad(pcfg.wp_noise_deg) * r.normal((K, 3))
    slots = jnp.arange(ids.shape[0])

    def waypoint(carry, i):
        objs, rest, att, rel, P, g = carry
        valid = i < prog["n"]
        ref = prog["ref"][i]
        W = rest[ref] @ prog["pose"][i] @ geo.make_pose(geo.so3_exp(rn[i]), tn[i])
        push = prog["push"][i] & valid
        flat = W[:3, 3].at[2].set(P[2, 3])
        W = jnp.where(push, geo.make_pose(P[:3, :3], flat), W)  # pushes slide on the table: no turn, no lift
        a_move = jnp.where(push, ref, att)
        r_move = jnp.where(push, geo.pose_inv(P) @ objs[ref], rel)
        seg_move = (P, W, jnp.where(valid, _n_steps(P, W, cfg), 0), g, a_move, r_move, objs)
        objs = jnp.where((slots == a_move)[:, None, None] & valid, (W @ r_move)[None], objs)
        rest = jnp.where((slots == ref)[:, None, None] & push, objs, rest)
        # grip toggle at the waypoint: a close grabs the nearest object within the capture radius
        g_new = jnp.where(valid, prog["grip"][i], g)
        toggled = g_new != g
        closing, opening = toggled & (g_new < 0), toggled & (g_new > 0)
        pts, _ = _surface_world(bank, ids, objs)
        dmin = jnp.min(jnp.linalg.norm(pts - W[:3, 3], axis=-1), axis=-1)
        dmin = jnp.where(present, dmin, jnp.inf)
        cand = jnp.argmin(dmin).astype(jnp.int32)
        grab = closing & (dmin[cand] < pcfg.capture_radius_m)
        released = opening & (att >= 0)
        rest = jnp.where((slots == att)[:, None, None] & released, objs, rest)
        att = jnp.where(grab, cand, jnp.where(opening, -1, att))
        rel = jnp.where(grab, geo.pose_inv(W) @ objs[cand], rel)
        seg_toggle = (W, W, jnp.where(toggled, 1, 0), g_new, att, rel, objs)
        segs = jax.tree.map(lambda a, b: jnp.stack([a, b]), seg_move, seg_toggle)
        return (objs, rest, att, rel, jnp.where(valid, W, P), g_new), segs

    carry = (objs, rest, jnp.array(-1, jnp.int32), jnp.eye(4), start, prog["g0"])
    _, segs = jax.lax.scan(waypoint, carry, jnp.arange(K))
    names = ("T0", "T1", "n", "grip", "att", "rel", "objs")
    out = {k: v.reshape((2 * K,) + v.shape[2:]) for k, v in zip(names, segs)}
    out["n"] = out["n"].astype(jnp.int32)
    out.update(start=start, g0=prog["g0"], objs0=objs0,
               length=jnp.minimum(1 + jnp.sum(out["n"]), pcfg.t_max).astype(jnp.int32))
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


def render(key, bank, ids, present, objs, P: int, cameras=CAMERAS):
    """Culled, segmented cloud of the scene: points [P, 3] world (m), valid [P] bool."""
    pts, nrm = _surface_world(bank, ids, objs)  # [n, S, 3]
    cams = jnp.asarray(cameras, jnp.float32)
    vis = jnp.any(jnp.einsum("nsd,nscd->nsc", nrm, cams[None, None] - pts[:, :, None]) > 0, -1)
    ok = (vis & present[:, None]).reshape(-1)
    pts = pts.reshape(-1, 3)
    scores = jnp.where(ok, jax.random.gumbel(key, ok.shape), -jnp.inf)
    _, order = jax.lax.top_k(scores, P)
    n_valid = jnp.minimum(jnp.sum(ok), P)
    slot = jnp.arange(P)
    idx = order[slot % jnp.maximum(n_valid, 1)]
    return pts[idx], slot < n_valid


def dense_track(demo: dict, t_max: int):
    """Poses [t_max, 4, 4] and grips [t_max] of every buffer step (clipped past the end)."""
    T, g, _, _, _ = jax.vmap(lambda t: state_at(demo, t))(jnp.arange(t_max))
    return T, g


# ----------------------------------------------------------------------------------------------
# Tasks and batches
# ----------------------------------------------------------------------------------------------


def sample_task(key, bank: dict, cfg: IPConfig, pcfg: PseudoConfig) -> dict:
    """One pseudo-task -> one training record (unbatched layout of `sample_batch`)."""
    N, L, P, H, S = cfg.n_demos, cfg.n_waypoints, cfg.n_points, cfg.horizon, pcfg.samples_per_task
    n_obj = pcfg.n_objects
    k_task, k_prog, k_demo, k_ctx, k_live = jax.random.split(key, 5)
    r = _Rand(k_task, n_uniform=n_obj + 4, n_normal=1)
    ids = r.randint(0, bank["points"].shape[0], (n_obj,))
    kind = jnp.where(r.uniform() < pcfg.p_template, r.randint(0, N_TEMPLATES), RANDOM)
    cdf = jnp.cumsum(jnp.asarray(pcfg.object_count_probs))
    n_present = 1 + jnp.sum(r.uniform() > cdf[:-1])
    n_present = jnp.where(kind == 1, jnp.maximum(n_present, 2), n_present)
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
        pts, valid = jax.vmap(lambda k, o: render(k, bank, ids, present, o, P, pcfg.cameras))(
            jax.random.split(key, L), objs)
        return geo.to_frame(pts, T), valid, T, g

    d_pts, d_valid, d_T, d_g = jax.vmap(context_one)(ctx_demos, jax.random.split(k_ctx, N))

    # Live samples.
    def live_one(key):
        k_r, k_c = jax.random.split(key)
        r = _Rand(k_r, n_uniform=8, n_normal=6)
        t = r.randint(0, live["length"])
        T_t, g_t, objs, att, rel = state_at(live, t)
        recover = r.uniform() < pcfg.p_recover
        delta = geo.make_pose(r.rotation(jnp.deg2rad(pcfg.recover_max_deg)),
                              r.unit() * r.uniform(0.005, pcfg.recover_max_m))
        delta = jnp.where(recover, delta, jnp.eye(4))
        n_r = jnp.where(recover, _n_steps(jnp.eye(4), delta, cfg), 0)
        T_cur = T_t @ delta
        slots = jnp.arange(objs.shape[0])
        objs = jnp.where((slots == att)[:, None, None], (T_cur @ rel)[None], objs)
        j = jnp.arange(1, H + 1)
        back = T_t @ geo.interpolate(jnp.broadcast_to(delta, (H, 4, 4)), jnp.broadcast_to(jnp.eye(4), (H, 4, 4)),
                                     jnp.clip(j / jnp.maximum(n_r, 1), 0.0, 1.0))
        T_ref, g_ref, _, _, _ = jax.vmap(lambda tt: state_at(live, tt))(t + jnp.maximum(j - n_r, 0))
        T_tgt = jnp.where((j <= n_r)[:, None, None], back, T_ref)
        g_tgt = jnp.where(j <= n_r, g_t, g_ref)
        pts, valid = render(k_c, bank, ids, present, objs, P, pcfg.cameras)
        g_in = jnp.where(r.uniform() < pcfg.p_flip, -g_t, g_t)
        return geo.to_frame(pts, T_cur), valid, g_in, geo.relative(T_cur, T_tgt), g_tgt

    c_pts, c_valid, c_g, T_gt, g_gt = jax.vmap(live_one)(jax.random.split(k_live, S))
    return {"demo": {"points": d_pts, "valid": d_valid, "T": d_T, "g": d_g, "mask": d_mask},
            "cur": {"points": c_pts, "valid": c_valid, "g": c_g},
            "T_gt": T_gt, "g_gt": g_gt, "kind": kind}


def sample_batch(key, bank: dict, n_tasks: int, cfg: IPConfig, pcfg: PseudoConfig) -> dict:
    """`n_tasks` independent pseudo-tasks (see the module docstring for the layout). Jittable;
    the same key gives the same batch."""
    return jax.vmap(lambda k: sample_task(k, bank, cfg, pcfg))(jax.random.split(key, n_tasks))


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
        r = _Rand(k_r, n_uniform=n_obj * 19 + 8, n_normal=4)
        ids = r.randint(0, bank["points"].shape[0], (n_obj,))
        cdf = jnp.cumsum(jnp.asarray(pcfg.object_count_probs))
        n_present = 1 + jnp.sum(r.uniform() > cdf[:-1])
        present = jnp.arange(n_obj) < n_present
        objs = _place_objects(r, bank["extents"][ids], pcfg)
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
