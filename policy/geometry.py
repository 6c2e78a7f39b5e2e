"""Rigid-body geometry shared by the generator, the model, training and the executor.

Conventions: poses are homogeneous [..., 4, 4] (R in [:3, :3], translation in metres in [:3, 3]);
`T_AB` maps B-frame coordinates to the A frame. The EE frame is the Panda `tcp` site: z is the
approach axis, y the finger-closing axis. Grip state: +1 = open, -1 = closed.

Every cloud the network sees goes through `to_frame(points, T_WE)` (the exact inverse
R^T (p - t)); the generator and the executor both call it, so their data paths agree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs.math import make_pose, pose_inv, so3_exp, so3_log  # noqa: F401  (re-exported)

# Six gripper keypoints in the EE frame, metres (official Instant Policy layout): the TCP, a point
# behind it, the two finger sides, and the two finger tips ahead along the approach axis.
GRIPPER_KEYPOINTS = np.array(
    [[0.0, 0.0, 0.0], [0.0, 0.0, -0.06], [0.0, 0.06, 0.0], [0.0, -0.06, 0.0],
     [0.0, 0.06, 0.06], [0.0, -0.06, 0.06]], np.float32)


def transform(T: jax.Array, p: jax.Array) -> jax.Array:
    """Apply pose T [..., 4, 4] to points p [..., N, 3] -> [..., N, 3] (R p + t)."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    return jnp.einsum("...ij,...nj->...ni", R, p) + t[..., None, :]


def to_frame(points: jax.Array, T_WE: jax.Array) -> jax.Array:
    """World points [..., N, 3] -> frame E given its world pose T_WE [..., 4, 4]: R^T (p - t)."""
    R, t = T_WE[..., :3, :3], T_WE[..., :3, 3]
    return jnp.einsum("...ji,...nj->...ni", R, points - t[..., None, :])


def relative(T_a: jax.Array, T_b: jax.Array) -> jax.Array:
    """T_a^-1 T_b [..., 4, 4]: pose of b in the frame of a."""
    return pose_inv(T_a) @ T_b


def translation(t: jax.Array) -> jax.Array:
    """Pure translation pose [..., 4, 4] from t [..., 3] m."""
    eye = jnp.broadcast_to(jnp.eye(3, dtype=t.dtype), t.shape[:-1] + (3, 3))
    return make_pose(eye, t)


def rot_angle(R: jax.Array) -> jax.Array:
    """Rotation angle [...] (rad, in [0, pi]) of R [..., 3, 3], clipped acos of (tr - 1) / 2."""
    c = (jnp.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def pose_to_vec(T: jax.Array) -> jax.Array:
    """[..., 6] = (translation m, axis-angle rad) of T [..., 4, 4]."""
    return jnp.concatenate([T[..., :3, 3], so3_log(T[..., :3, :3])], -1)


def vec_to_pose(v: jax.Array) -> jax.Array:
    """Inverse of `pose_to_vec`: [..., 6] -> [..., 4, 4]."""
    return make_pose(so3_exp(v[..., 3:]), v[..., :3])


def interpolate(T0: jax.Array, T1: jax.Array, u: jax.Array) -> jax.Array:
    """Pose between T0 and T1 [..., 4, 4] at u [...] in [0, 1]: lerp of position, slerp of rotation."""
    R0, R1 = T0[..., :3, :3], T1[..., :3, :3]
    w = so3_log(jnp.swapaxes(R0, -1, -2) @ R1)
    R = R0 @ so3_exp(w * u[..., None])
    p = T0[..., :3, 3] * (1 - u[..., None]) + T1[..., :3, 3] * u[..., None]
    return make_pose(R, p)


def kabsch(a: jax.Array, b: jax.Array) -> jax.Array:
    """Least-squares rigid transform [..., 4, 4] mapping points a [..., N, 3] onto b [..., N, 3].

    Arun/Kabsch: H = sum (a - a_mean)(b - b_mean)^T = U S V^T, R = V diag(1, 1, det(V U^T)) U^T,
    t = b_mean - R a_mean. Works for coplanar (non-collinear) points such as GRIPPER_KEYPOINTS.
    """
    am, bm = jnp.mean(a, -2, keepdims=True), jnp.mean(b, -2, keepdims=True)
    H = jnp.einsum("...ni,...nj->...ij", a - am, b - bm)
    U, _, Vt = jnp.linalg.svd(H)
    V = jnp.swapaxes(Vt, -1, -2)
    d = jnp.sign(jnp.linalg.det(V @ jnp.swapaxes(U, -1, -2)))
    d = jnp.where(d == 0, 1.0, d)
    D = jnp.stack([jnp.ones_like(d), jnp.ones_like(d), d], -1)
    R = (V * D[..., None, :]) @ jnp.swapaxes(U, -1, -2)
    t = bm[..., 0, :] - jnp.einsum("...ij,...j->...i", R, am[..., 0, :])
    return make_pose(R, t)


def top_down(yaw: jax.Array) -> jax.Array:
    """Top-down EE orientation [..., 3, 3] (z = -world z) with finger axis y = (cos yaw, sin yaw, 0).

    Same convention as `radar_mjx.envs.math.down_grasp_rotation`.
    """
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    o, l = jnp.zeros_like(c), jnp.ones_like(c)
    x = jnp.stack([-s, c, o], -1)
    y = jnp.stack([c, s, o], -1)
    z = jnp.stack([o, o, -l], -1)
    return jnp.stack([x, y, z], -1)


def frame_from_z(z: jax.Array, roll: jax.Array) -> jax.Array:
    """Rotation [..., 3, 3] whose z column is the unit vector z [..., 3], rolled by `roll` rad about it."""
    z = z / jnp.linalg.norm(z, axis=-1, keepdims=True)
    ref = jnp.where(jnp.abs(z[..., :1]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    x = jnp.cross(ref, z)
    x = x / jnp.linalg.norm(x, axis=-1, keepdims=True)
    y = jnp.cross(z, x)
    c, s = jnp.cos(roll)[..., None], jnp.sin(roll)[..., None]
    x, y = c * x + s * y, -s * x + c * y
    return jnp.stack([x, y, z], -1)
