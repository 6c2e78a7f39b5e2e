"""Heterogeneous graph transformers sigma (local), phi (context) and psi (action) as dense blocks.

Every edge type of the Instant Policy graph is a dense bipartite block between node groups of
fixed size, so a layer is a handful of batched einsums with static shapes (research note 9.2).
Each edge type has its own Q/K/V/edge weights and its own softmax (PyG `to_hetero` semantics,
never one joint softmax); the outputs of all types that end at a node type are summed, plus one
skip ("root") matrix per destination node type, which is an exact re-parametrisation of the sum
of PyG's per-type root weights. A node with no incoming edges of a type gets nothing from it.

TransformerConv with edge features (Shi et al. 2020), per head h:
    alpha_ij = softmax_j( q_i . (k_j + W5 e_ij) / sqrt(d) ),   out_i = sum_j alpha_ij (v_j + W5 e_ij)
Edge-feature folding (exact): with u_i = W5^T q_i (per head, [E]),
    q_i . W5 e_ij = u_i . e_ij   and   sum_j alpha_ij W5 e_ij = W5 (sum_j alpha_ij e_ij),
so the [edges, D] tensor W5 e is never built; only the raw [dst, src, E] features are.
Edge features come in two layouts: per pair `[..., Nq, Nk, E]` (spatial edges; the demo and
rel_cond temporal edges, which also carry the dst keypoint's own displacement) or independent of
the destination node `[..., Nk, E]` (time_action edges depend on the two blocks' poses and the
source keypoint only), which saves a factor Nq of memory.

Block: x = HeteroConv(x); x = x + MLP_type(x), MLP = Lin-LN-GELU-Lin-LN-GELU; no pre-norm.

Which outputs are needed (exact pruning, used by model.py):
- demo nodes receive only from demo nodes, so their sigma/phi states are per-episode constants;
  the current gripper nodes read them through `cond` (K/V cached per phi layer);
- the last phi layer's demo outputs and the current block's psi inputs from psi reach nothing
  except through `rel_cond` keys/values, which are computed once per call;
- only the action gripper nodes of the last psi layer feed the heads.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from radar_mjx.policy import layers
from radar_mjx.policy.config import IPConfig

_NEG = -1e30


# ----------------------------------------------------------------------------------------------
# One edge type
# ----------------------------------------------------------------------------------------------


def attn_init(key: jax.Array, cfg: IPConfig, e_dim: int | None, *, const_edge: bool = False) -> dict:
    """Params of one edge type: q, k, v dense [D, D]; "e" [E, D] edge projection (no bias) when
    e_dim; "c" [D] value bias of a constant edge attribute (W5 c) when const_edge."""
    kq, kk, kv, ke = jax.random.split(key, 4)
    d = cfg.hidden
    p = {"q": layers.dense_init(kq, d, d), "k": layers.dense_init(kk, d, d), "v": layers.dense_init(kv, d, d)}
    if e_dim:
        bound = 1.0 / math.sqrt(e_dim)
        p["e"] = jax.random.uniform(ke, (e_dim, d), jnp.float32, -bound, bound)
    if const_edge:
        p["c"] = jnp.zeros((d,), jnp.float32)
    return p


def _heads(x: jax.Array, cfg: IPConfig) -> jax.Array:
    return x.reshape(*x.shape[:-1], cfg.heads, cfg.head_dim)


def project_kv(p: dict, x: jax.Array, cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """Keys and values [..., N, H, dh] of source nodes x [..., N, D] (cacheable)."""
    return _heads(layers.dense(p["k"], x, cfg.dtype), cfg), _heads(layers.dense(p["v"], x, cfg.dtype), cfg)


def attend(p: dict, xq: jax.Array, k: jax.Array, v: jax.Array, cfg: IPConfig, *,
           e: jax.Array | None = None, e_per_dst: bool = True, mask: jax.Array | None = None) -> jax.Array:
    """Messages [..., Nq, D] into destination nodes xq [..., Nq, D] from keys/values [..., Nk, H, dh].

    e: edge features [..., Nq, Nk, E] (e_per_dst) or [..., Nk, E] (the same for every dst node).
    mask: bool, broadcastable to [..., Nq, Nk]; a dst node with no valid source gets zeros.
    Logits and softmax in float32.
    """
    dt = cfg.dtype
    q = _heads(layers.dense(p["q"], xq, dt), cfg)  # [..., Nq, H, dh]
    logits = jnp.einsum("...qhd,...khd->...qkh", q, k, preferred_element_type=jnp.float32)
    if e is not None:
        w5 = p["e"].astype(dt).reshape(-1, cfg.heads, cfg.head_dim)  # [E, H, dh]
        u = jnp.einsum("...qhd,ehd->...qhe", q, w5, preferred_element_type=jnp.float32).astype(dt)
        e = e.astype(dt)
        spec = "...qhe,...qke->...qkh" if e_per_dst else "...qhe,...ke->...qkh"
        logits = logits + jnp.einsum(spec, u, e, preferred_element_type=jnp.float32)
    logits = logits * (1.0 / math.sqrt(cfg.head_dim))
    if mask is not None:
        m = mask[..., None]  # [..., Nq, Nk, 1]
        logits = jnp.where(m, logits, _NEG)
    a = jax.nn.softmax(logits, axis=-2)  # over sources
    if mask is not None:
        a = jnp.where(m, a, 0.0)
    a = a.astype(dt)
    out = jnp.einsum("...qkh,...khd->...qhd", a, v, preferred_element_type=jnp.float32)
    if e is not None:
        spec = "...qkh,...qke->...qhe" if e_per_dst else "...qkh,...ke->...qhe"
        ae = jnp.einsum(spec, a, e, preferred_element_type=jnp.float32).astype(dt)
        out = out + jnp.einsum("...qhe,ehd->...qhd", ae, w5, preferred_element_type=jnp.float32)
    out = out.reshape(*out.shape[:-2], cfg.hidden)
    if "c" in p:  # constant edge attribute: sum_j alpha_ij W5 c = W5 c wherever a source exists
        has = jnp.ones(out.shape[:-1], bool) if mask is None else jnp.any(mask, -1)
        has = jnp.broadcast_to(has, out.shape[:-1])
        out = out + jnp.where(has[..., None], p["c"], 0.0)
    return out.astype(dt)


def attention(p: dict, xq: jax.Array, xkv: jax.Array, cfg: IPConfig, **kw) -> jax.Array:
    """`attend` with keys/values projected from source nodes xkv [..., Nk, D]."""
    k, v = project_kv(p, xkv, cfg)
    return attend(p, xq, k, v, cfg, **kw)


# ----------------------------------------------------------------------------------------------
# Layers of the three sub-networks
# ----------------------------------------------------------------------------------------------

SPATIAL_TYPES = ("ss", "sg")  # scene -> scene, scene -> gripper (inside one block)


def _layer_init(key, cfg: IPConfig, types: dict) -> dict:
    """types: name -> (edge dim or None, const_edge)."""
    keys = jax.random.split(key, len(types) + 4)
    d = cfg.hidden
    p = {name: attn_init(k, cfg, e, const_edge=c) for k, (name, (e, c)) in zip(keys, types.items())}
    p["skip_s"] = layers.dense_init(keys[-4], d, d)
    p["skip_g"] = layers.dense_init(keys[-3], d, d)
    p["mlp_s"] = layers.mlp_init(keys[-2], (d, d, d), norm=True)
    p["mlp_g"] = layers.mlp_init(keys[-1], (d, d, d), norm=True)
    return p


def _edge_dims(cfg: IPConfig) -> tuple[int, int]:
    return cfg.pe_dim, 2 * cfg.pe_dim  # spatial, temporal


def sigma_init(key, cfg: IPConfig) -> dict:
    es, _ = _edge_dims(cfg)
    types = {"ss": (es, False), "sg": (es, False), "gg": (es, False)}
    return {f"layer{i}": _layer_init(k, cfg, types) for i, k in enumerate(jax.random.split(key, cfg.layers))}


def phi_init(key, cfg: IPConfig) -> dict:
    es, et = _edge_dims(cfg)
    types = {"ss": (es, False), "sg": (es, False), "demo": (et + es, False), "cond": (None, True)}
    return {f"layer{i}": _layer_init(k, cfg, types) for i, k in enumerate(jax.random.split(key, cfg.layers))}


def psi_init(key, cfg: IPConfig) -> dict:
    es, et = _edge_dims(cfg)
    types = {"ss": (es, False), "sg": (es, False), "ta": (et, False), "rc": (et + es, False)}
    return {f"layer{i}": _layer_init(k, cfg, types) for i, k in enumerate(jax.random.split(key, cfg.layers))}


def _mlp_res(p, x, cfg):
    return x + layers.mlp(p, x, act_last=True, dtype=cfg.dtype)


def _skip(p, x, cfg):
    return layers.dense(p, x, cfg.dtype)


def sigma(p: dict, S: jax.Array, G: jax.Array, e_ss: jax.Array, e_sg: jax.Array, e_gg: jax.Array,
          cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """Local graph transformer over blocks [...]: S [..., M, D], G [..., 6, D];
    e_ss [..., M, M, E], e_sg [..., 6, M, E], e_gg [6, 6, E] (constant)."""
    e_gg = jnp.broadcast_to(e_gg, G.shape[:-2] + e_gg.shape)
    for i in range(cfg.layers):
        pl = p[f"layer{i}"]
        S2 = _skip(pl["skip_s"], S, cfg) + attention(pl["ss"], S, S, cfg, e=e_ss)
        G2 = (_skip(pl["skip_g"], G, cfg) + attention(pl["sg"], G, S, cfg, e=e_sg)
              + attention(pl["gg"], G, G, cfg, e=e_gg))
        S, G = _mlp_res(pl["mlp_s"], S2, cfg), _mlp_res(pl["mlp_g"], G2, cfg)
    return S, G


def phi_context(p: dict, S: jax.Array, G: jax.Array, e_ss: jax.Array, e_sg: jax.Array,
                e_demo: jax.Array, cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """Per-episode context: the `cond` keys/values of every phi layer, [layers, N*L*6, H, dh] each.

    Demo blocks S [N, L, M, D], G [N, L, 6, D] (sigma outputs), spatial edges e_ss [N, L, M, M, E],
    e_sg [N, L, 6, M, E], temporal demo edges e_demo [N, L-1, 6 (dst), 6 (src), Et] (src t+1 -> dst t). The
    demo nodes' phi updates are computed only as far as a later layer's cond K/V needs them.
    """
    N, L = G.shape[:2]
    ks, vs = [], []
    for i in range(cfg.layers):
        pl = p[f"layer{i}"]
        k, v = project_kv(pl["cond"], G.reshape(N * L * G.shape[2], -1), cfg)
        ks.append(k)
        vs.append(v)
        if i == cfg.layers - 1:
            break
        demo = attention(pl["demo"], G[:, :-1], G[:, 1:], cfg, e=e_demo)  # dst t
        demo = jnp.concatenate([demo, jnp.zeros_like(demo[:, :1])], 1)  # t = L-1 has no incoming
        G2 = _skip(pl["skip_g"], G, cfg) + attention(pl["sg"], G, S, cfg, e=e_sg) + demo
        if i + 1 < cfg.layers - 1:  # scene states are needed only by a later gripper update
            S = _mlp_res(pl["mlp_s"], _skip(pl["skip_s"], S, cfg) + attention(pl["ss"], S, S, cfg, e=e_ss), cfg)
        G = _mlp_res(pl["mlp_g"], G2, cfg)
    return jnp.stack(ks), jnp.stack(vs)


def phi_current(p: dict, S: jax.Array, G: jax.Array, e_ss: jax.Array, e_sg: jax.Array,
                cond_k: jax.Array, cond_v: jax.Array, cond_mask: jax.Array, cfg: IPConfig) -> jax.Array:
    """Current-block phi: S [M, D], G [6, D] (sigma outputs), e_ss [M, M, E], e_sg [6, M, E],
    cached cond K/V [layers, N*L*6, H, dh], cond_mask [N*L*6] bool -> current gripper states [6, D]."""
    mask = jnp.broadcast_to(cond_mask[None, :], (G.shape[0], cond_mask.shape[0]))
    for i in range(cfg.layers):
        pl = p[f"layer{i}"]
        G2 = (_skip(pl["skip_g"], G, cfg) + attention(pl["sg"], G, S, cfg, e=e_sg)
              + attend(pl["cond"], G, cond_k[i], cond_v[i], cfg, mask=mask))
        if i < cfg.layers - 1:
            S = _mlp_res(pl["mlp_s"], _skip(pl["skip_s"], S, cfg) + attention(pl["ss"], S, S, cfg, e=e_ss), cfg)
        G = _mlp_res(pl["mlp_g"], G2, cfg)
    return G


def psi_current_kv(p: dict, G: jax.Array, cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """`rel_cond` keys/values [layers, 6, H, dh] from the current gripper states G [6, D] (phi
    outputs). In psi the current nodes receive no edges: they evolve by skip + MLP only."""
    ks, vs = [], []
    for i in range(cfg.layers):
        pl = p[f"layer{i}"]
        k, v = project_kv(pl["rc"], G, cfg)
        ks.append(k)
        vs.append(v)
        if i < cfg.layers - 1:
            G = _mlp_res(pl["mlp_g"], _skip(pl["skip_g"], G, cfg), cfg)
    return jnp.stack(ks), jnp.stack(vs)


def psi(p: dict, S: jax.Array, G: jax.Array, e_ss: jax.Array, e_sg: jax.Array, e_ta: jax.Array,
        ta_mask: jax.Array, e_rc: jax.Array, rc_k: jax.Array, rc_v: jax.Array, cfg: IPConfig) -> jax.Array:
    """Action graph transformer over the T action blocks -> action gripper states [T, 6, D].

    S [T, M, D], G [T, 6, D] (sigma outputs), spatial e_ss [T, M, M, E], e_sg [T, 6, M, E];
    time_action edges e_ta [T(dst), T*6(src), Et] with ta_mask [T, 1, T*6] (not the same step);
    rel_cond edges e_rc [T, 6 (dst), 6 (src), Et] from the current gripper, K/V rc_k, rc_v [layers, 6, H, dh].
    """
    T = G.shape[0]
    for i in range(cfg.layers):
        pl = p[f"layer{i}"]
        tk, tv = project_kv(pl["ta"], G.reshape(T * G.shape[1], -1), cfg)  # [T*6, H, dh], once
        tk, tv = (jnp.broadcast_to(x, (T,) + x.shape) for x in (tk, tv))
        rk = jnp.broadcast_to(rc_k[i], (T,) + rc_k.shape[1:])
        rv = jnp.broadcast_to(rc_v[i], (T,) + rc_v.shape[1:])
        G2 = (_skip(pl["skip_g"], G, cfg) + attention(pl["sg"], G, S, cfg, e=e_sg)
              + attend(pl["ta"], G, tk, tv, cfg, e=e_ta, e_per_dst=False, mask=ta_mask)
              + attend(pl["rc"], G, rk, rv, cfg, e=e_rc))
        if i < cfg.layers - 1:
            S = _mlp_res(pl["mlp_s"], _skip(pl["skip_s"], S, cfg) + attention(pl["ss"], S, S, cfg, e=e_ss), cfg)
        G = _mlp_res(pl["mlp_g"], G2, cfg)
    return G
