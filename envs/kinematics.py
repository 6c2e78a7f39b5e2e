"""Panda forward kinematics in JAX, built from an `mujoco.MjModel` by body/joint/site name.

`ArmChain.from_model(m)` reads the static chain link0 -> link1..link7 -> hand -> site `tcp` once
(numpy, hashable, so it can be closed over or passed as a static jit argument); `fk`, `fk_hand`,
`fk_all` and `jacobian` are pure jnp functions of the 7 arm joint angles q [7] (rad) for one world,
vmapped outside for many. All poses are [4, 4] in the world frame, metres.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from radar_mjx.envs import math as rm

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
ARM_BODIES = tuple(f"link{i}" for i in range(1, 8)) + ("hand",)  # bodies moved by the chain
BASE_BODY = "link0"
TCP_SITE = "tcp"
Q_HOME = (0.0, 0.3, 0.0, -1.57079, 0.0, 2.0, -0.7853)  # rest posture (rad), gripper down, yaw 0

# A limited Panda hinge spans at least ~3 rad; a span below this means the MJCF was compiled with
# angle="degree" (MuJoCo's default) while its ranges are written in radians.
_MIN_RANGE_SPAN_RAD = 0.2


@dataclasses.dataclass(frozen=True, eq=False)
class ArmChain:
    """Static Panda chain (numpy; never traced). Hash/eq by content, so it is a valid static arg.

    Attributes (link index i = link1..link7, hand):
      body_pos:   [8, 3] body position in its parent frame (m).
      body_quat:  [8, 4] body orientation in its parent frame (w, x, y, z).
      jnt_axis:   [7, 3] hinge axis of joint1..7 in its body frame (unit).
      jnt_pos:    [7, 3] hinge anchor of joint1..7 in its body frame (m).
      base_pos:   [3] link0 world position (m) at the model's qpos0.
      base_quat:  [4] link0 world orientation (w, x, y, z).
      jnt_range:  [7, 2] joint limits (rad), (lower, upper).
      qpos_adr:   [7] int addresses of joint1..7 in qpos.
      dof_adr:    [7] int addresses of joint1..7 in qvel / dof arrays.
      tcp_pos:    [3] tcp site position in the hand frame (m).
      tcp_quat:   [4] tcp site orientation in the hand frame (w, x, y, z).
      q_home:     [7] rest posture (rad).
    """

    body_pos: np.ndarray
    body_quat: np.ndarray
    jnt_axis: np.ndarray
    jnt_pos: np.ndarray
    base_pos: np.ndarray
    base_quat: np.ndarray
    jnt_range: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    tcp_pos: np.ndarray
    tcp_quat: np.ndarray
    q_home: np.ndarray

    def __post_init__(self):
        # Read-only arrays and a content key computed once: jit hashes static args on every call.
        for f in dataclasses.fields(self):
            a = np.array(getattr(self, f.name))
            a.flags.writeable = False
            object.__setattr__(self, f.name, a)
        key = tuple((f.name, a.dtype.str, a.shape, a.tobytes())
                    for f in dataclasses.fields(self) for a in [getattr(self, f.name)])
        object.__setattr__(self, "_key", key)
        object.__setattr__(self, "_hash", hash(key))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ArmChain) and (self is other or self._key == other._key)

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> "ArmChain":
        """Reads the chain by name; raises ValueError naming the body/joint that does not fit."""
        ids = [_id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ARM_BODIES]
        base = _id(m, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
        jids = [_id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ARM_JOINTS]
        site = _id(m, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE)

        parents = [base] + ids[:-1]
        for name, b, p in zip(ARM_BODIES, ids, parents):
            if m.body_parentid[b] != p:
                raise ValueError(f"body {name!r}: parent is {m.body(m.body_parentid[b]).name!r}, "
                                 f"expected {m.body(p).name!r}")
        for i, (name, j) in enumerate(zip(ARM_JOINTS, jids)):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"joint {name!r} is not a hinge")
            if m.jnt_bodyid[j] != ids[i]:
                raise ValueError(f"joint {name!r} is not on body {ARM_BODIES[i]!r}")
        for name, b in zip(ARM_BODIES, ids):
            if m.body_jntnum[b] != (1 if name != "hand" else 0):
                raise ValueError(f"body {name!r} has {m.body_jntnum[b]} joints, expected "
                                 f"{1 if name != 'hand' else 0}")
        if m.site_bodyid[site] != ids[-1]:
            raise ValueError(f"site {TCP_SITE!r} is not on body 'hand'")

        rng = np.array(m.jnt_range[jids], dtype=np.float64)
        limited = np.array(m.jnt_limited[jids], dtype=bool)
        rng[~limited] = (-2 * np.pi, 2 * np.pi)
        span = rng[:, 1] - rng[:, 0]
        if np.any(limited & (span < _MIN_RANGE_SPAN_RAD)):
            bad = [n for n, l, s in zip(ARM_JOINTS, limited, span) if l and s < _MIN_RANGE_SPAN_RAD]
            raise ValueError(
                f"joint ranges of {bad} span < {_MIN_RANGE_SPAN_RAD} rad ({rng[0]} for joint1): the "
                'MJCF was compiled with angle="degree" (the default); add <compiler angle="radian"/> '
                "or set MjSpec.compiler.degree = False")

        # link0 world pose from MuJoCo itself (covers a robot mounted under other fixed bodies).
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        return cls(
            body_pos=np.array(m.body_pos[ids], np.float64),
            body_quat=np.array(m.body_quat[ids], np.float64),
            jnt_axis=np.array(m.jnt_axis[jids], np.float64),
            jnt_pos=np.array(m.jnt_pos[jids], np.float64),
            base_pos=np.array(d.xpos[base], np.float64),
            base_quat=np.array(d.xquat[base], np.float64),
            jnt_range=rng,
            qpos_adr=np.array(m.jnt_qposadr[jids], np.int32),
            dof_adr=np.array(m.jnt_dofadr[jids], np.int32),
            tcp_pos=np.array(m.site_pos[site], np.float64),
            tcp_quat=np.array(m.site_quat[site], np.float64),
            q_home=np.array(Q_HOME, np.float64),
        )


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    if i < 0:
        raise ValueError(f"model has no {kind.name[6:].lower()} named {name!r}")
    return int(i)


def _frames(chain: ArmChain, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World rotations [9, 3, 3] and positions [9, 3] (m) of link1..7, hand, tcp for q [7] rad."""
    dt = q.dtype
    body_R = rm.quat_to_mat(jnp.asarray(chain.body_quat, dt))  # [8, 3, 3], constant-folded
    body_p = jnp.asarray(chain.body_pos, dt)
    jR = rm.axis_angle_to_mat(jnp.asarray(chain.jnt_axis, dt), q)  # [7, 3, 3]
    jpos = jnp.asarray(chain.jnt_pos, dt)
    R = rm.quat_to_mat(jnp.asarray(chain.base_quat, dt))
    p = jnp.asarray(chain.base_pos, dt)
    Rs, ps = [], []
    for i in range(8):
        p = p + rm.matvec(R, body_p[i])
        R = rm.matmul(R, body_R[i])
        if i < 7:  # hinge about jnt_axis through jnt_pos (body frame)
            if np.any(chain.jnt_pos[i]):
                p = p + rm.matvec(R, jpos[i] - rm.matvec(jR[i], jpos[i]))
            R = rm.matmul(R, jR[i])
        Rs.append(R)
        ps.append(p)
    ps.append(p + rm.matvec(R, jnp.asarray(chain.tcp_pos, dt)))
    Rs.append(rm.matmul(R, rm.quat_to_mat(jnp.asarray(chain.tcp_quat, dt))))
    return jnp.stack(Rs), jnp.stack(ps)


def fk_all(chain: ArmChain, q: jax.Array) -> jax.Array:
    """World poses [9, 4, 4] of link1..link7, hand, tcp for arm joints q [7] (rad)."""
    R, p = _frames(chain, jnp.asarray(q))
    return rm.make_pose(R, p)


def fk_hand(chain: ArmChain, q: jax.Array) -> jax.Array:
    """World pose [4, 4] of the hand body for arm joints q [7] (rad)."""
    return fk_all(chain, q)[7]


def fk(chain: ArmChain, q: jax.Array) -> jax.Array:
    """World pose [4, 4] of the tcp site for arm joints q [7] (rad)."""
    return fk_all(chain, q)[8]


def jacobian(chain: ArmChain, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """tcp world pose [4, 4] and geometric Jacobian [6, 7] of q [7] (rows: linear m/rad, angular; world)."""
    R, p = _frames(chain, jnp.asarray(q))
    dt = R.dtype
    axes = rm.matvec(R[:7], jnp.asarray(chain.jnt_axis, dt))  # [7, 3] world
    anchors = p[:7] + rm.matvec(R[:7], jnp.asarray(chain.jnt_pos, dt))
    jp = jnp.cross(axes, p[8] - anchors)  # [7, 3]
    J = jnp.concatenate([jp.T, axes.T], 0)  # [6, 7]
    return rm.make_pose(R[8], p[8]), J
