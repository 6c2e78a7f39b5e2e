"""Small neural-network layers as `(init, apply)` pairs over nested dicts of arrays (no flax).

A layer is two functions: `*_init(key, ...) -> params` (a dict of arrays) and `apply(params, x)`.
Parameter leaf names carry their role, which the optimizer's decay mask reads
(`optim.default_decay_mask`): `w` (dense weight) and `e` (edge projection) are decayed; `b` (bias),
`g` (norm gain), `table` (embedding) and everything else are not.

Mixed precision: `dense` casts its input and weight to `dtype` (e.g. bfloat16) and accumulates in
float32 on the matmul (`preferred_element_type`), returning `dtype`; `layernorm` always computes in
float32 and returns the input dtype. Initialisation follows PyTorch's `nn.Linear` (uniform
+-1/sqrt(fan_in) for weight and bias), which is what the official Instant Policy was trained with.
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp


# ----------------------------------------------------------------------------------------------
# Dense, layer norm, activation
# ----------------------------------------------------------------------------------------------


def dense_init(key: jax.Array, d_in: int, d_out: int, *, bias: bool = True) -> dict:
    """Dense layer params {"w": [d_in, d_out], "b": [d_out]} (PyTorch nn.Linear init)."""
    bound = 1.0 / math.sqrt(d_in)
    kw, kb = jax.random.split(key)
    p = {"w": jax.random.uniform(kw, (d_in, d_out), jnp.float32, -bound, bound)}
    if bias:
        p["b"] = jax.random.uniform(kb, (d_out,), jnp.float32, -bound, bound)
    return p


def dense(p: dict, x: jax.Array, dtype=None) -> jax.Array:
    """x [..., d_in] @ w + b -> [..., d_out], computed in `dtype` (default: x's) with f32 accumulation."""
    dtype = dtype or x.dtype
    y = jnp.matmul(x.astype(dtype), p["w"].astype(dtype), preferred_element_type=jnp.float32)
    if "b" in p:
        y = y + p["b"]
    return y.astype(dtype)


def layernorm_init(d: int) -> dict:
    """LayerNorm params {"g": ones [d], "b": zeros [d]}."""
    return {"g": jnp.ones((d,), jnp.float32), "b": jnp.zeros((d,), jnp.float32)}


def layernorm(p: dict, x: jax.Array, eps: float = 1e-5) -> jax.Array:
    """LayerNorm over the last axis, computed in float32, returned in x's dtype."""
    xf = x.astype(jnp.float32)
    mu = jnp.mean(xf, -1, keepdims=True)
    var = jnp.mean(jnp.square(xf - mu), -1, keepdims=True)
    y = (xf - mu) * jax.lax.rsqrt(var + eps) * p["g"] + p["b"]
    return y.astype(x.dtype)


def gelu(x: jax.Array) -> jax.Array:
    """GELU, tanh approximation (as the official code)."""
    return jax.nn.gelu(x, approximate=True)


# ----------------------------------------------------------------------------------------------
# MLPs
# ----------------------------------------------------------------------------------------------


def mlp_init(key: jax.Array, sizes: Sequence[int], *, norm: bool = False) -> dict:
    """MLP params for layer sizes [d0, d1, ..., dn]: {"l0": dense, "n0": layernorm (if norm), ...}."""
    keys = jax.random.split(key, len(sizes) - 1)
    p = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        p[f"l{i}"] = dense_init(keys[i], a, b)
        if norm:
            p[f"n{i}"] = layernorm_init(b)
    return p


def mlp(p: dict, x: jax.Array, *, act_last: bool = False, dtype=None) -> jax.Array:
    """Dense -> [LayerNorm] -> GELU per layer; the last layer has no activation (nor norm) unless
    act_last, in which case it gets both (the official block MLP `Lin-LN-GELU-Lin-LN-GELU`)."""
    n = sum(1 for k in p if k.startswith("l"))
    for i in range(n):
        x = dense(p[f"l{i}"], x, dtype)
        if i < n - 1 or act_last:
            if f"n{i}" in p:
                x = layernorm(p[f"n{i}"], x)
            x = gelu(x)
    return x


# ----------------------------------------------------------------------------------------------
# Positional encodings
# ----------------------------------------------------------------------------------------------


def nerf_pe(x: jax.Array, n_freqs: int = 10) -> jax.Array:
    """NeRF-style encoding [..., d * (1 + 2 n_freqs)]: [x, sin(2^f x), cos(2^f x)] for f = 0..n-1.

    No factor pi (as the official code). For d = 3 and n = 10 the output is 63-d. Computed in f32.
    """
    xf = x.astype(jnp.float32)
    freqs = 2.0 ** jnp.arange(n_freqs, dtype=jnp.float32)  # [n]
    xb = xf[..., None, :] * freqs[:, None]  # [..., n, d]
    xb = xb.reshape(*x.shape[:-1], -1)
    return jnp.concatenate([xf, jnp.sin(xb), jnp.cos(xb)], -1)


def pe_dim(d: int, n_freqs: int = 10) -> int:
    """Width of `nerf_pe` for d-dim inputs."""
    return d * (1 + 2 * n_freqs)


def sinusoidal_embedding(t: jax.Array, dim: int, max_period: float = 1000.0) -> jax.Array:
    """Transformer timestep embedding [..., dim] of integer/float steps t [...] (dim even)."""
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    a = jnp.asarray(t, jnp.float32)[..., None] * freqs
    return jnp.concatenate([jnp.sin(a), jnp.cos(a)], -1)


def embedding_init(key: jax.Array, n: int, d: int) -> dict:
    """Embedding table {"table": [n, d]} ~ N(0, 1) (PyTorch nn.Embedding)."""
    return {"table": jax.random.normal(key, (n, d), jnp.float32)}
