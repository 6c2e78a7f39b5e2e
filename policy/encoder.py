"""Geometry encoder (frozen after occupancy pretraining): P points -> M scene nodes with GEO features.

Two PointNet++-style set-abstraction levels, as in the official Instant Policy encoder but
smaller (research note 9.1): no radius ball query; every point is assigned to its nearest
farthest-point centroid (a Voronoi partition) and messages are mean-aggregated.

    SA1: c1 = FPS(p, 64);  h_j = MLP_msg(PE((p_j - c1[a_j]) * 20));  x1 = MLP_out(mean_{a_j = i} h_j)
    SA2: c2 = FPS(c1, 16); h_i = MLP_msg([x1_i, PE((c1_i - c2[a_i]) * 5)]); x2 = MLP_out(mean h)

Design notes:
- FPS is deterministic and gather-free apart from one point per iteration: a `fori_loop` of fixed
  length that starts at the first valid point and keeps the running min squared distance.
  Invalid points (valid=False) are never chosen and never aggregated; with fewer valid points
  than centroids the extra centroids repeat valid ones and receive no points (zero mean).
- Assignment is argmin over [P, n] squared distances turned into a one-hot matrix, so the
  aggregation is two einsums (static shapes, no scatter).
- Activations GELU(tanh), no normalisation (as official).

The occupancy decoder and loss used to pretrain the encoder live here too: each query goes to its
nearest of the M nodes, and a residual MLP on [feature, PE((c - q) * 10)] predicts the logit of
"inside an object". Binary cross-entropy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from radar_mjx.policy import layers
from radar_mjx.policy.config import IPConfig


def fps(points: jax.Array, valid: jax.Array, n: int) -> jax.Array:
    """Farthest-point sampling: indices [n] int32 into points [P, 3] (valid [P] bool).

    Starts at the first valid point; each step takes the valid point farthest from those chosen.
    """
    pts = points.astype(jnp.float32)
    d0 = jnp.where(valid, jnp.inf, -1.0)
    first = jnp.argmax(valid).astype(jnp.int32)

    def body(i, carry):
        idx, d, last = carry
        idx = idx.at[i].set(last)
        d = jnp.minimum(d, jnp.sum(jnp.square(pts - pts[last]), -1))
        return idx, d, jnp.argmax(d).astype(jnp.int32)

    idx, _, _ = jax.lax.fori_loop(0, n, body, (jnp.zeros((n,), jnp.int32), d0, first))
    return idx


def _assign(points: jax.Array, valid: jax.Array, centroids: jax.Array) -> jax.Array:
    """One-hot nearest-centroid assignment [P, n] float32 (rows of invalid points are zero)."""
    d = jnp.sum(jnp.square(points[:, None, :] - centroids[None, :, :]), -1)  # [P, n]
    a = jnp.argmin(d, -1)
    onehot = (a[:, None] == jnp.arange(centroids.shape[0])[None, :]) & valid[:, None]
    return onehot.astype(jnp.float32)


def _set_abstraction(p_msg, p_out, pts, valid, feats, centroids, scale, cfg: IPConfig):
    """One SA level: mean of messages over each centroid's Voronoi cell, then the global MLP."""
    A = _assign(pts, valid, centroids)  # [P, n]
    rel = pts - A @ centroids  # offset of each point from its centroid
    x = layers.nerf_pe(rel * scale, cfg.pe_freqs)
    if feats is not None:
        x = jnp.concatenate([feats.astype(jnp.float32), x], -1)
    h = layers.mlp(p_msg, x.astype(cfg.dtype), dtype=cfg.dtype)  # [P, C]
    count = jnp.sum(A, 0)  # [n]
    agg = jnp.einsum("pn,pc->nc", A.astype(h.dtype), h, preferred_element_type=jnp.float32)
    agg = agg / jnp.maximum(count, 1.0)[:, None]
    return layers.mlp(p_out, agg.astype(cfg.dtype), dtype=cfg.dtype), count > 0


def init(key: jax.Array, cfg: IPConfig) -> dict:
    """Encoder params {"sa1": {"msg", "out"}, "sa2": {"msg", "out"}}."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    pe = cfg.pe_dim
    return {
        "sa1": {"msg": layers.mlp_init(k1, (pe, *cfg.sa1_msg)),
                "out": layers.mlp_init(k2, (cfg.sa1_msg[-1], *cfg.sa1_out))},
        "sa2": {"msg": layers.mlp_init(k3, (cfg.sa1_out[-1] + pe, *cfg.sa2_msg)),
                "out": layers.mlp_init(k4, (cfg.sa2_msg[-1], *cfg.sa2_out))},
    }


def apply(params: dict, points: jax.Array, valid: jax.Array, cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """Encode one cloud: points [P, 3] m (any frame), valid [P] bool -> (node positions [M, 3] f32,
    node features [M, GEO] in cfg.dtype). Node positions are level-2 FPS samples of the points."""
    pts = points.astype(jnp.float32)
    c1 = pts[fps(pts, valid, cfg.sa1_centroids)]  # [n1, 3]
    x1, used1 = _set_abstraction(params["sa1"]["msg"], params["sa1"]["out"], pts, valid, None, c1,
                                 cfg.sa1_scale, cfg)
    c2 = c1[fps(c1, used1, cfg.scene_nodes)]  # [M, 3]
    x2, _ = _set_abstraction(params["sa2"]["msg"], params["sa2"]["out"], c1, used1, x1, c2,
                             cfg.sa2_scale, cfg)
    return c2, x2


# ----------------------------------------------------------------------------------------------
# Occupancy decoder (pretraining)
# ----------------------------------------------------------------------------------------------


def decoder_init(key: jax.Array, cfg: IPConfig) -> dict:
    """Occupancy decoder params {"inp", "r0".."r{n-1}" (each {"l0", "l1"}), "out"}."""
    keys = jax.random.split(key, cfg.occ_blocks + 2)
    h = cfg.occ_hidden
    p = {"inp": layers.dense_init(keys[0], cfg.geo_dim + cfg.pe_dim, h),
         "out": layers.dense_init(keys[1], h, 1)}
    for i in range(cfg.occ_blocks):
        p[f"r{i}"] = layers.mlp_init(keys[i + 2], (h, h, h))
    return p


def decoder_apply(params: dict, pos: jax.Array, feat: jax.Array, queries: jax.Array,
                  cfg: IPConfig) -> jax.Array:
    """Occupancy logits [Q] of queries [Q, 3] (same frame as the nodes pos [M, 3], feat [M, GEO])."""
    A = _assign(queries.astype(jnp.float32), jnp.ones(queries.shape[:1], bool), pos)  # [Q, M]
    f = A @ feat.astype(jnp.float32)
    rel = A @ pos - queries
    x = jnp.concatenate([f, layers.nerf_pe(rel * cfg.occ_scale, cfg.pe_freqs)], -1).astype(cfg.dtype)
    x = layers.dense(params["inp"], x, cfg.dtype)
    for i in range(cfg.occ_blocks):
        x = x + layers.mlp(params[f"r{i}"], layers.gelu(x), dtype=cfg.dtype)
    return layers.dense(params["out"], layers.gelu(x), cfg.dtype)[..., 0].astype(jnp.float32)


def occupancy_loss(enc_params: dict, dec_params: dict, batch: dict, cfg: IPConfig) -> jax.Array:
    """Mean binary cross-entropy over a batch: points [B, P, 3], valid [B, P], queries [B, Q, 3],
    occ [B, Q] bool (True = inside an object). All in one frame per sample."""
    def one(pts, valid, q, occ):
        pos, feat = apply(enc_params, pts, valid, cfg)
        logit = decoder_apply(dec_params, pos, feat, q, cfg)
        y = occ.astype(jnp.float32)
        return jnp.mean(jnp.maximum(logit, 0) - logit * y + jnp.log1p(jnp.exp(-jnp.abs(logit))))

    return jnp.mean(jax.vmap(one)(batch["points"], batch["valid"], batch["queries"], batch["occ"]))
