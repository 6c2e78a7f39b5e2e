"""Hand-written AdamW (decoupled weight decay), warm-up + cosine schedule, global-norm clipping.

An optimizer is a pair of pure functions over pytrees (jax.example_libraries.optimizers style):

    init, update = adamw(schedule, weight_decay=1e-2, clip_norm=1.0)
    state = init(params)                                   # {"count", "mu", "nu"}
    params, state, stats = update(grads, state, params)    # stats: {"lr", "grad_norm"}

The step is optax's `adamw` chain preceded by `clip_by_global_norm`:
    g   <- g * min(1, clip / (||g||_2 + 1e-6))                      (global norm over all leaves)
    mu  <- b1 mu + (1 - b1) g,      nu <- b2 nu + (1 - b2) g^2
    p   <- p - lr_t * ( mu / (1 - b1^t) / (sqrt(nu / (1 - b2^t)) + eps) + wd * mask * p )
with t = count + 1 and lr_t = schedule(count). Decay is multiplied by the learning rate (as in
optax and PyTorch) and applies only where the mask is True: by default weight matrices (leaves
named "w" or "e"), not biases, norm gains or embedding tables.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

DECAYED_LEAVES = ("w", "e")


def warmup_cosine(peak, warmup_steps, total_steps, final) -> Callable:
    """lr(step): linear 0 -> peak over warmup_steps, then cosine peak -> final at total_steps (flat after).

    The arguments may be traced scalars (so a jitted step need not recompile when they change).
    """
    def lr(step):
        s = jnp.asarray(step, jnp.float32)
        w = jnp.maximum(jnp.asarray(warmup_steps, jnp.float32), 1.0)
        span = jnp.maximum(jnp.asarray(total_steps, jnp.float32) - warmup_steps, 1.0)
        warm = peak * jnp.minimum(1.0, (s + 1.0) / w)
        frac = jnp.clip((s - warmup_steps) / span, 0.0, 1.0)
        cos = final + 0.5 * (peak - final) * (1.0 + jnp.cos(jnp.pi * frac))
        return jnp.where(s < warmup_steps, warm, cos)
    return lr


def default_decay_mask(params) -> dict:
    """True for leaves whose dict key is in DECAYED_LEAVES ("w" dense weights, "e" edge projections)."""
    def mask(path, _):
        last = path[-1]
        name = getattr(last, "key", getattr(last, "name", None))
        return name in DECAYED_LEAVES
    return jax.tree_util.tree_map_with_path(mask, params)


def global_norm(tree) -> jax.Array:
    """sqrt of the sum of squares of every leaf (float32)."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(jnp.float32))) for x in jax.tree.leaves(tree)))


def _check_structure(a, b, what: str) -> None:
    sa, sb = jax.tree.structure(a), jax.tree.structure(b)
    if sa != sb:
        raise TypeError(f"adamw: the {what} tree does not match the parameter tree:\n  {sb}\nvs\n  {sa}")


def adamw(schedule: Callable | float, *, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8,
          weight_decay: float = 1e-2, clip_norm: float | None = 1.0,
          decay_mask: Callable | None = default_decay_mask):
    """(init, update) of AdamW; schedule is lr(step) or a constant; clip_norm None = no clipping.
    weight_decay and clip_norm may be traced scalars. See the module docstring."""
    lr_fn = schedule if callable(schedule) else (lambda _: jnp.asarray(schedule, jnp.float32))

    def init(params):
        zeros = jax.tree.map(lambda p: jnp.zeros(p.shape, jnp.float32), params)
        return {"count": jnp.zeros((), jnp.int32), "mu": zeros, "nu": jax.tree.map(jnp.copy, zeros)}

    def update(grads, state, params):
        _check_structure(params, grads, "gradient")
        _check_structure(params, state["mu"], "first-moment")
        gn = global_norm(grads)
        scale = 1.0 if clip_norm is None else jnp.minimum(1.0, clip_norm / (gn + 1e-6))
        grads = jax.tree.map(lambda g: g.astype(jnp.float32) * scale, grads)
        t = state["count"] + 1
        lr = lr_fn(state["count"])
        mu = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, state["mu"], grads)
        nu = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, state["nu"], grads)
        mask = decay_mask(params) if decay_mask else jax.tree.map(lambda _: True, params)
        c1 = 1 - b1 ** t.astype(jnp.float32)
        c2 = 1 - b2 ** t.astype(jnp.float32)

        def new(p, m, v, d):
            step = (m / c1) / (jnp.sqrt(v / c2) + eps)
            return (p - lr * (step + jnp.where(d, weight_decay, 0.0) * p)).astype(p.dtype)

        params = jax.tree.map(new, params, mu, nu, mask)
        return params, {"count": t, "mu": mu, "nu": nu}, {"lr": lr, "grad_norm": gn}

    return init, update
