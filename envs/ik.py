"""Damped-least-squares inverse kinematics of the Panda tcp, in JAX.

`solve` runs a fixed number of DLS iterations for one world (one compile, no data-dependent loop);
`solve_batch` is its jit(vmap) over worlds and is meant to be called once per control step,
warm-started from the previous solution. Targets are tcp poses [4, 4] in the world frame (m).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from radar_mjx.envs import math as rm
from radar_mjx.envs.kinematics import ArmChain, fk, jacobian


def pose_error(T: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World-frame tcp error of pose T [4, 4] to target [4, 4]: position [3] m, so3_log(R_t R^T) [3] rad."""
    e_p = target[:3, 3] - T[:3, 3]
    e_r = rm.so3_log(target[:3, :3] @ T[:3, :3].T)
    return e_p, e_r


def _dls(J: jax.Array, e: jax.Array, lam2: float) -> jax.Array:
    """Damped least-squares step [n] = J^T (J J^T + lam2 I)^-1 e for J [6, n], e [6]."""
    A = J @ J.T + lam2 * jnp.eye(J.shape[0], dtype=J.dtype)
    return J.T @ jnp.linalg.solve(A, e)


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
    """DLS IK for one world: q_init [7] rad, target tcp pose [4, 4] world -> (q [7], pos_err [] m, rot_err [] rad).

    Each iteration takes the weighted 6-D error e = (e_p, rot_weight * e_r) (see `pose_error`) and the
    geometric Jacobian, solves dq = J^T (J J^T + damping^2 I)^-1 e, and adds a null-space pull
    nullspace_gain * (q_home - q) projected so it barely moves the tcp. Joints that the step would
    push past a limit are frozen and the step re-solved with the others, the largest |dq| is capped
    at step_limit (rad), and q is clipped limit_margin (rad) inside the joint limits. Errors are
    norms at the returned q.
    """
    q_init = jnp.asarray(q_init)
    dt = q_init.dtype
    target = jnp.asarray(target, dt)
    lo = jnp.asarray(chain.jnt_range[:, 0] + limit_margin, dt)
    hi = jnp.asarray(chain.jnt_range[:, 1] - limit_margin, dt)
    q_home = jnp.asarray(chain.q_home, dt)
    w = jnp.asarray([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight], dt)
    lam2 = damping * damping

    def step(_, q):
        T, J = jacobian(chain, q)
        e = w * jnp.concatenate(pose_error(T, target))
        Jw = w[:, None] * J  # [6, 7]
        # Null-space projector of the (lightly regularized) weighted Jacobian: N = I - J^+ J.
        N = jnp.eye(7, dtype=dt) - Jw.T @ jnp.linalg.solve(Jw @ Jw.T + 1e-6 * jnp.eye(6, dtype=dt), Jw)
        pull = nullspace_gain * (q_home - q)
        dq = _cap(_dls(Jw, e, lam2) + N @ pull, step_limit)
        # Freeze joints the capped step pushes past a limit; re-solve with the rest (no stall on a clip).
        blocked = ((q + dq > hi) & (dq > 0)) | ((q + dq < lo) & (dq < 0))
        free = (~blocked).astype(dt)
        Jf = Jw * free[None, :]
        Nf = jnp.eye(7, dtype=dt) - Jf.T @ jnp.linalg.solve(Jf @ Jf.T + 1e-6 * jnp.eye(6, dtype=dt), Jf)
        dq = _cap(_dls(Jf, e, lam2) + free * (Nf @ (free * pull)), step_limit)
        return jnp.clip(q + dq, lo, hi)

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
    """`solve` over worlds: q_init [W, 7] rad, target [W, 4, 4] world -> (q [W, 7], pos_err [W] m, rot_err [W] rad)."""
    kw = dict(iters=iters, damping=damping, rot_weight=rot_weight, step_limit=step_limit,
              nullspace_gain=nullspace_gain, limit_margin=limit_margin)
    return jax.vmap(lambda q, T: solve(chain, q, T, **kw))(q_init, target)
