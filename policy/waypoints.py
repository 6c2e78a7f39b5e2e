"""Demo waypoint selection: L indices into a recorded trajectory (start, end, grip toggles, then spread).

Used for the pseudo-demonstrations and for real demos alike, so the context the policy sees at
test time is built exactly as in training. Static shapes: a fixed loop of L picks over the
[T_max] trajectory buffer (jit/vmap friendly).

Rule: the mandatory indices are the first step, the last valid step and every step whose grip
differs from the previous one (earliest first if there are more than L); the remaining picks are
farthest-point samples along the path length, where one step of 1 cm or 3 degrees counts 1.
With fewer than L valid steps, indices repeat. The result is sorted ascending.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from radar_mjx.policy import geometry as geo


def path_length(poses: jax.Array, trans_step_m: float = 0.01, rot_step_deg: float = 3.0) -> jax.Array:
    """Cumulative path length [T] of poses [T, 4, 4] in steps (|dp| / trans_step + angle / rot_step)."""
    d = jnp.linalg.norm(poses[1:, :3, 3] - poses[:-1, :3, 3], axis=-1) / trans_step_m
    r = geo.rot_angle(jnp.swapaxes(poses[:-1, :3, :3], -1, -2) @ poses[1:, :3, :3])
    step = d + r / jnp.deg2rad(rot_step_deg)
    return jnp.concatenate([jnp.zeros((1,)), jnp.cumsum(step)])


def select(poses: jax.Array, grips: jax.Array, length: jax.Array, n: int = 10, *,
           trans_step_m: float = 0.01, rot_step_deg: float = 3.0) -> jax.Array:
    """Waypoint indices [n] int32 (ascending) of a trajectory: poses [T, 4, 4], grips [T] (+-1),
    with `length` [] valid steps (the rest of the buffer is ignored)."""
    T = grips.shape[0]
    t = jnp.arange(T)
    valid = t < length
    toggle = jnp.concatenate([jnp.zeros((1,), bool), grips[1:] != grips[:-1]]) & valid
    mandatory = (t == 0) | (t == length - 1) | toggle
    s = path_length(poses, trans_step_m, rot_step_deg)

    def pick(carry, _):
        chosen, mind = carry
        score = jnp.where(mandatory & ~chosen, 1e9 - t, jnp.where(valid & ~chosen, mind, -jnp.inf))
        i = jnp.argmax(score)
        ok = score[i] > -jnp.inf
        i = jnp.where(ok, i, 0)
        chosen = chosen.at[i].set(True)
        mind = jnp.minimum(mind, jnp.abs(s - s[i]))
        return (chosen, mind), i

    # Distances start large but finite: an infinite start would outrank the mandatory picks
    # (1e9 - t) on the first pick and drop the last mandatory index when there are n of them.
    init = (jnp.zeros((T,), bool), jnp.full((T,), 1e8))
    _, idx = jax.lax.scan(pick, init, None, length=n)
    return jnp.sort(idx).astype(jnp.int32)
