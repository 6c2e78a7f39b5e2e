"""Rotation and rigid-transform helpers in JAX.

Conventions (as in MuJoCo): quaternions are (w, x, y, z), rotation matrices act on column vectors
(v_world = R @ v_body), poses are homogeneous [4, 4] with R in [:3, :3] and translation (m) in [:3, 3].
Every function accepts leading batch dims ([..., 4], [..., 3, 3], ...) and is safe under vmap/jit/grad
(no Python branches on values; divisions guarded near zero).
"""

import jax
import jax.numpy as jnp

_TINY_SQ = 1e-30  # squared norms below this count as zero (above float32's smallest normal)


def _safe_norm(v: jax.Array) -> jax.Array:
    """Euclidean norm [...] over the last axis, with a zero-safe gradient."""
    sq = jnp.sum(v * v, axis=-1)
    ok = sq > _TINY_SQ
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _normalize(v: jax.Array) -> jax.Array:
    """v / |v| over the last axis; a zero vector is returned unchanged."""
    n = _safe_norm(v)[..., None]
    return v / jnp.where(n > 0, n, 1.0)


def skew(v: jax.Array) -> jax.Array:
    """Cross-product matrix [..., 3, 3] of v [..., 3]: skew(a) @ b = a x b."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def matmul(A: jax.Array, B: jax.Array) -> jax.Array:
    """A @ B over the last two dims, written as a broadcast multiply-sum (fuses well for 3x3/4x4)."""
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def matvec(A: jax.Array, v: jax.Array) -> jax.Array:
    """A @ v [..., n] for A [..., n, m], v [..., m], as a broadcast multiply-sum."""
    return jnp.sum(A * v[..., None, :], axis=-1)


def min_jerk(s: jax.Array) -> jax.Array:
    """Minimum-jerk time law: progress in [0, 1] at normalised time s in [0, 1] (zero velocity and
    acceleration at both ends)."""
    return s * s * s * (10 - 15 * s + 6 * s * s)


def quat_to_mat(q: jax.Array, *, normalize: bool = True) -> jax.Array:
    """Rotation matrix [..., 3, 3] of quaternion q [..., 4] (w, x, y, z); q is normalized first
    unless `normalize=False` (sensor quaternions, already unit: the point clouds skip the norm)."""
    if normalize:
        q = _normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r0 = jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1)
    r1 = jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1)
    r2 = jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)
    return jnp.stack([r0, r1, r2], -2)


def mat_to_quat(R: jax.Array) -> jax.Array:
    """Unit quaternion [..., 4] (w, x, y, z), w >= 0, of rotation R [..., 3, 3] (Shepperd's method)."""
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    t = jnp.stack(
        [
            1 + r00 + r11 + r22,
            1 + r00 - r11 - r22,
            1 - r00 + r11 - r22,
            1 - r00 - r11 + r22,
        ],
        -1,
    )  # [..., 4]: 4 * (w^2, x^2, y^2, z^2)
    # Candidate (unnormalized) quaternions, each well conditioned when its own t is largest.
    c0 = jnp.stack([t[..., 0], r21 - r12, r02 - r20, r10 - r01], -1)
    c1 = jnp.stack([r21 - r12, t[..., 1], r10 + r01, r02 + r20], -1)
    c2 = jnp.stack([r02 - r20, r10 + r01, t[..., 2], r21 + r12], -1)
    c3 = jnp.stack([r10 - r01, r02 + r20, r21 + r12, t[..., 3]], -1)
    cands = jnp.stack([c0, c1, c2, c3], -2)  # [..., 4 candidates, 4]
    onehot = jax.nn.one_hot(jnp.argmax(t, axis=-1), 4, dtype=R.dtype)  # select without a gather
    q = jnp.sum(onehot[..., :, None] * cands, axis=-2)
    q = _normalize(q)
    return jnp.where(q[..., :1] < 0, -q, q)


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b [..., 4] of quaternions (w, x, y, z): rotate by b, then by a."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: jax.Array) -> jax.Array:
    """Conjugate [..., 4] of quaternion q (w, x, y, z); the inverse for unit q."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def axis_angle_to_mat(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rodrigues rotation [..., 3, 3] about axis [..., 3] (normalized here) by angle [...] rad."""
    n = _normalize(axis)
    K = skew(n)
    s, c = jnp.sin(angle)[..., None, None], jnp.cos(angle)[..., None, None]
    eye = jnp.eye(3, dtype=K.dtype)
    return eye + s * K + (1 - c) * (n[..., :, None] * n[..., None, :] - eye)  # K^2 = n n^T - I


def so3_exp(w: jax.Array) -> jax.Array:
    """Rotation [..., 3, 3] of axis-angle vector w [..., 3] (rad); series form near zero."""
    th2 = jnp.sum(w * w, -1)
    small = th2 < 1e-8
    th2s = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2s)
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)  # sin(t)/t
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / th2s)  # (1-cos t)/t^2
    K = skew(w)
    return jnp.eye(3, dtype=K.dtype) + a[..., None, None] * K + b[..., None, None] * matmul(K, K)


def so3_log(R: jax.Array) -> jax.Array:
    """Axis-angle vector [..., 3] (rad, |w| <= pi) of rotation R [..., 3, 3]; robust near 0 and pi."""
    q = mat_to_quat(R)  # w >= 0, so the angle 2*atan2(|v|, w) lies in [0, pi]
    w, v = q[..., 0], q[..., 1:]
    s = _safe_norm(v)
    small = s < 1e-6
    ss = jnp.where(small, 1.0, s)
    # 2*atan2(s, w)/s -> 2/w (w ~ 1) as s -> 0.
    scale = jnp.where(small, 2.0 / jnp.maximum(w, 0.5), 2.0 * jnp.arctan2(ss, w) / ss)
    return scale[..., None] * v


def make_pose(R: jax.Array, p: jax.Array) -> jax.Array:
    """Homogeneous pose [..., 4, 4] from rotation R [..., 3, 3] and translation p [..., 3] (m)."""
    top = jnp.concatenate([R, p[..., :, None]], -1)  # [..., 3, 4]
    bottom = jnp.broadcast_to(
        jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4)
    )
    return jnp.concatenate([top, bottom], -2)


def pose_inv(T: jax.Array) -> jax.Array:
    """Inverse [..., 4, 4] of rigid transform T [..., 4, 4]: (R^T, -R^T p)."""
    R, p = T[..., :3, :3], T[..., :3, 3]
    Rt = jnp.swapaxes(R, -1, -2)
    return make_pose(Rt, -matvec(Rt, p))


def yaw_to_mat(yaw: jax.Array) -> jax.Array:
    """Rotation [..., 3, 3] about world z by yaw [...] rad."""
    yaw = jnp.asarray(yaw)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    o, l = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, o], -1), jnp.stack([s, c, o], -1), jnp.stack([o, o, l], -1)], -2)


def down_grasp_rotation(yaw: jax.Array) -> jax.Array:
    """Top-down grasp orientation [..., 3, 3] (world <- hand) for yaw [...] rad.

    Columns: hand x = (-sin yaw, cos yaw, 0), hand y (finger closing axis) = (cos yaw, sin yaw, 0),
    hand z (approach) = (0, 0, -1). yaw = 0 is the Panda's home orientation (fingers close along world x).
    """
    yaw = jnp.asarray(yaw)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    o, l = jnp.zeros_like(c), jnp.ones_like(c)
    x = jnp.stack([-s, c, o], -1)
    y = jnp.stack([c, s, o], -1)
    z = jnp.stack([o, o, -l], -1)
    return jnp.stack([x, y, z], -1)  # columns
