"""Damped-least-squares inverse kinematics of the Panda tcp, in JAX.

`solve` runs a fixed number of DLS iterations for one world (one compile, no data-dependent loop);
`solve_batch` is its jit(vmap) over worlds and is meant to be called once per control step,
warm-started from the previous solution. Targets are tcp poses [4, 4] in the world frame (m).
The small linear algebra (6x6 SPD solves, 3x3 products) is written elementwise so XLA fuses it:
on CPU this is several times faster than LAPACK calls batched over worlds.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from radar_mjx.envs import math as rm
from radar_mjx.envs.kinematics import ArmChain, fk, jacobian


# The last iterations of each call take no null-space pull, so the returned q is a converged DLS
# point even where the self-motion along n bends the tcp away (near singularities, large pulls).
_SETTLE_ITERS = 2


def pose_error(T: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World-frame error of T to target [..., 4, 4]: position [..., 3] m, so3_log(R_t R^T) [..., 3] rad."""
    e_p = target[..., :3, 3] - T[..., :3, 3]
    e_r = rm.so3_log(rm.matmul(target[..., :3, :3], jnp.swapaxes(T[..., :3, :3], -1, -2)))
    return e_p, e_r


def _chol_solve(A: jax.Array, b: jax.Array) -> jax.Array:
    """x [n] with A x = b for symmetric positive definite A [n, n] (unrolled Cholesky, small n)."""
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(A[..., j, j] - sum(L[j][k] * L[j][k] for k in range(j)))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (A[..., i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
    y = [None] * n
    for i in range(n):  # L y = b
        y[i] = (b[..., i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = y
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x, -1)


def _dls(J: jax.Array, e: jax.Array, lam2: float) -> jax.Array:
    """Damped least-squares step [n] = J^T (J J^T + lam2 I)^-1 e for J [6, n], e [6]."""
    A = jnp.sum(J[:, None, :] * J[None, :, :], -1) + lam2 * jnp.eye(J.shape[0], dtype=J.dtype)
    return jnp.sum(J * _chol_solve(A, e)[:, None], 0)


def _null_vector(J: jax.Array) -> jax.Array:
    """Unit vector n [n] with J n = 0 for J [m, n], m < n: last column of Q in the QR of J^T.

    Householder QR, unrolled over the m reflections. Exact (J n ~ 1e-7 in float32) even when J is
    near singular, unlike a damped projector I - J^T (J J^T + l^2 I)^-1 J, which leaks there.
    """
    m, n = J.shape
    A = J.T  # [n, m]
    idx = jnp.arange(n)
    vs = []
    for k in range(m):
        x = jnp.where(idx >= k, A[:, k], 0.0)
        alpha = jnp.where(x[k] >= 0, 1.0, -1.0) * jnp.sqrt(jnp.sum(x * x))
        v = x + alpha * (idx == k)
        vn2 = jnp.sum(v * v)
        v = jnp.where(vn2 > 1e-30, v / jnp.sqrt(jnp.where(vn2 > 1e-30, vn2, 1.0)), 0.0)
        A = A - 2.0 * v[:, None] * jnp.sum(v[:, None] * A, 0)[None, :]
        vs.append(v)
    y = (idx == n - 1).astype(J.dtype)
    for v in reversed(vs):  # y = H_0 ... H_{m-1} e_{n-1}
        y = y - 2.0 * v * jnp.sum(v * y)
    return y


def _cap(dq: jax.Array, step_limit: float) -> jax.Array:
    """dq [n] scaled down so that max |dq| <= step_limit (rad)."""
    return dq * jnp.minimum(1.0, step_limit / jnp.maximum(jnp.max(jnp.abs(dq)), 1e-9))


def solve(
    chain: ArmChain,
    q_init: jax.Array,
    target: jax.Array,
    *,
    iters: int = 20,
    damping: float = 1e-2,
    rot_weight: float = 0.5,
    step_limit: float = 0.25,
    nullspace_gain: float = 0.05,
    limit_margin: float = 1e-3,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """DLS IK, one world: q_init [7] rad, tcp target [4, 4] world -> (q [7], pos_err [] m, rot_err [] rad).

    Each iteration weighs the 6-D error e = (e_p, rot_weight * e_r) (see `pose_error`) and the
    geometric Jacobian J alike and steps dq = J^T (J J^T + damping^2 I)^-1 e + n n^T g: the DLS
    step plus the pull g = nullspace_gain * (q_home - q) projected on the Jacobian's null vector n,
    so the redundant arm settles near q_home without moving the tcp (an exact solution is a fixed
    point; the last 2 iterations skip the pull). Joints that the capped step would push past a
    limit are frozen (their column zeroed) and the step re-solved with the others; the largest
    |dq| is capped at step_limit (rad) and q is clipped limit_margin (rad) inside the joint limits.
    damping must be > 0 (it keeps the 6x6 Cholesky solve positive definite at singularities).
    Errors are norms at the returned q.
    """
    q_init = jnp.asarray(q_init)
    dt = q_init.dtype
    target = jnp.asarray(target, dt)
    lo = jnp.asarray(chain.jnt_range[:, 0] + limit_margin, dt)
    hi = jnp.asarray(chain.jnt_range[:, 1] - limit_margin, dt)
    q_home = jnp.asarray(chain.q_home, dt)
    w = jnp.asarray([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight], dt)
    lam2 = damping * damping

    def step(i, q):
        T, J = jacobian(chain, q)
        e = w * jnp.concatenate(pose_error(T, target))
        Jw = w[:, None] * J  # [6, 7]
        dq = _cap(_dls(Jw, e, lam2), step_limit)
        # Freeze joints the capped step pushes past a limit; re-solve with the rest (no stall on a clip).
        blocked = ((q + dq > hi) & (dq > 0)) | ((q + dq < lo) & (dq < 0))
        free = jnp.where(blocked, 0.0, 1.0).astype(dt)
        Jf = Jw * free[None, :]
        n = free * _null_vector(Jf)  # Jf n = 0: moving along n leaves the tcp where it is
        gain = jnp.where(i < iters - _SETTLE_ITERS, nullspace_gain, 0.0)  # end on pure DLS steps
        dq = _dls(Jf, e, lam2) + n * jnp.sum(n * gain * (q_home - q))
        return jnp.clip(q + _cap(dq, step_limit), lo, hi)

    q = jax.lax.fori_loop(0, iters, step, jnp.clip(q_init, lo, hi))
    e_p, e_r = pose_error(fk(chain, q), target)
    return q, jnp.linalg.norm(e_p), jnp.linalg.norm(e_r)


@functools.partial(
    jax.jit,
    static_argnames=(
        "chain", "iters", "damping", "rot_weight", "step_limit", "nullspace_gain", "limit_margin",
    ),
)
def solve_batch(
    chain: ArmChain,
    q_init: jax.Array,
    target: jax.Array,
    *,
    iters: int = 20,
    damping: float = 1e-2,
    rot_weight: float = 0.5,
    step_limit: float = 0.25,
    nullspace_gain: float = 0.05,
    limit_margin: float = 1e-3,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`solve` over worlds: q_init [W, 7], target [W, 4, 4] -> (q [W, 7], pos_err [W], rot_err [W]).

    jit-compiled once per (chain, W, keyword values); chain and the keywords are static.
    """
    kw = dict(iters=iters, damping=damping, rot_weight=rot_weight, step_limit=step_limit,
              nullspace_gain=nullspace_gain, limit_margin=limit_margin)
    return jax.vmap(lambda q, T: solve(chain, q, T, **kw))(q_init, target)
