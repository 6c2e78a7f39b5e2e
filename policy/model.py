"""IP-S: the graph-diffusion in-context policy (research note section 9), for one world / sample.

The graph has NB = N L + 1 + T blocks (demo waypoints | current | T noisy actions), each a local
graph of M scene nodes (encoder centroids, in that block's EE frame) and 6 gripper keypoint nodes
(constant positions). The computation is split where the caching boundaries are:

    ctx   = encode_context(params, demo)        # per episode: sigma on the demo blocks, phi's cond K/V
    state = encode_current(params, ctx, cur)    # per call: encoder, sigma + phi on the current block,
                                                #           psi's rel_cond K/V
    pred  = denoise(params, state, T_noisy, g_noisy, k)   # per diffusion step: sigma on the T action
                                                #           blocks + psi -> [T, 6, 7]

Frames: demo clouds in their own waypoint's EE frame with world EE poses `demo.T` (only relative
poses between waypoints of one demo enter the graph); the current cloud in the current EE frame;
the action blocks reuse the current cloud's node features at positions R^T (p - t) for each noisy
action T_EA = (R, t) (no re-encoding; exact inverse, pitfall 1).

Node inputs (191-d at the default sizes): scene [geo 128 | PE(pos) 63]; gripper [embedding 112 |
Linear(1->16)(grip) | PE(keypoint) 63], embedding row = keypoint + 6 * (0 for demo/current,
j + 1 for action j); the sinusoidal embedding of the diffusion step k goes through a Linear and
is added to the action gripper inputs (fixing the official quirk 4a).
Edge features: spatial PE(p_dst - p_src) (63); temporal, for T_ij = T_src^-1 T_dst,
[PE(t_ij), PE(R_ij p_src - p_src)] (126) on time_action edges, plus PE(R_ij p_dst - p_dst) (189)
on the demo and rel_cond edges (see `temporal_edges`); `cond` edges carry one learned constant.

Every function works on one world and is vmapped outside. Parameters: {"encoder": ...,
"policy": ...}; the encoder is frozen (its outputs are wrapped in stop_gradient).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from radar_mjx.policy import diffusion, encoder, geometry as geo, graph, layers
from radar_mjx.policy.config import IPConfig, tiny  # noqa: F401  (re-exported)


def init(key: jax.Array, cfg: IPConfig) -> dict:
    """All parameters: {"encoder": encoder.init, "policy": {...}} in float32."""
    ks = jax.random.split(key, 12)
    d, pe = cfg.hidden, cfg.pe_dim
    policy = {
        "in_s": layers.dense_init(ks[0], cfg.geo_dim + pe, d),
        "in_g": layers.dense_init(ks[1], cfg.emb_dim + cfg.grip_dim + pe, d),
        "emb": layers.embedding_init(ks[2], cfg.n_kp * (cfg.horizon + 1), cfg.emb_dim),
        "grip": layers.dense_init(ks[3], 1, cfg.grip_dim),
        "kemb": layers.dense_init(ks[4], cfg.k_dim, d),
        "sigma": graph.sigma_init(ks[5], cfg),
        "phi": graph.phi_init(ks[6], cfg),
        "psi": graph.psi_init(ks[7], cfg),
        "head_t": layers.mlp_init(ks[8], (d, d // 2, 3), norm=True),
        "head_r": layers.mlp_init(ks[9], (d, d // 2, 3), norm=True),
        "head_g": layers.mlp_init(ks[10], (d, d // 2, 1), norm=True),
    }
    return {"encoder": encoder.init(ks[11], cfg), "policy": policy}


def count_params(tree) -> int:
    """Number of scalars in a parameter tree."""
    return int(sum(x.size for x in jax.tree.leaves(tree)))


# ----------------------------------------------------------------------------------------------
# Inputs and edge features
# ----------------------------------------------------------------------------------------------


def encode_clouds(enc_params: dict, points: jax.Array, valid: jax.Array, cfg: IPConfig):
    """Frozen encoder over any leading dims: points [..., P, 3], valid [..., P] ->
    (pos [..., M, 3] f32, feat [..., M, GEO]), both stop_gradient."""
    lead = points.shape[:-2]
    pts = points.reshape((-1,) + points.shape[-2:])
    val = valid.reshape((-1,) + valid.shape[-1:])
    pos, feat = jax.vmap(lambda p, v: encoder.apply(enc_params, p, v, cfg))(pts, val)
    pos = jax.lax.stop_gradient(pos).reshape(lead + pos.shape[1:])
    feat = jax.lax.stop_gradient(feat).reshape(lead + feat.shape[1:])
    return pos, feat


def _pe(x, cfg):
    return layers.nerf_pe(x, cfg.pe_freqs).astype(cfg.dtype)


def _kp() -> jax.Array:
    return jnp.asarray(geo.GRIPPER_KEYPOINTS)


def scene_inputs(pp: dict, pos: jax.Array, feat: jax.Array, cfg: IPConfig) -> jax.Array:
    """Scene node states [..., M, D] from positions [..., M, 3] and features [..., M, GEO]."""
    x = jnp.concatenate([feat.astype(cfg.dtype), _pe(pos, cfg)], -1)
    return layers.dense(pp["in_s"], x, cfg.dtype)


def gripper_inputs(pp: dict, grip: jax.Array, step: int | jax.Array, cfg: IPConfig) -> jax.Array:
    """Gripper node states [..., 6, D] for grip states [...] (+1 open, -1 closed). step: 0 for
    demo/current blocks, j + 1 for action j (broadcastable to grip's shape)."""
    rows = jnp.asarray(step)[..., None] * cfg.n_kp + jnp.arange(cfg.n_kp)  # [..., 6]
    rows = jnp.broadcast_to(rows, grip.shape + (cfg.n_kp,))
    emb = pp["emb"]["table"][rows].astype(cfg.dtype)
    g = layers.dense(pp["grip"], grip[..., None].astype(cfg.dtype), cfg.dtype)  # [..., grip_dim]
    g = jnp.broadcast_to(g[..., None, :], grip.shape + (cfg.n_kp, cfg.grip_dim))
    pe = jnp.broadcast_to(_pe(_kp(), cfg), grip.shape + (cfg.n_kp, cfg.pe_dim))
    return layers.dense(pp["in_g"], jnp.concatenate([emb, g, pe], -1), cfg.dtype)


def spatial_edges(pos: jax.Array, cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """e_ss [..., M, M, E] = PE(p_i - p_j) (dst i, src j) and e_sg [..., 6, M, E] = PE(kp_i - p_j)."""
    e_ss = _pe(pos[..., :, None, :] - pos[..., None, :, :], cfg)
    e_sg = _pe(_kp()[:, None, :] - pos[..., None, :, :], cfg)
    return e_ss, e_sg


def gg_edges(cfg: IPConfig) -> jax.Array:
    """Constant gripper-gripper edges [6, 6, E] = PE(kp_i - kp_j)."""
    kp = _kp()
    return _pe(kp[:, None, :] - kp[None, :, :], cfg)


def temporal_edges(T_src: jax.Array, T_dst: jax.Array, cfg: IPConfig, *, own_dst: bool = False) -> jax.Array:
    """Temporal edge features for T_ij = T_src^-1 T_dst (the dst EE pose in the src EE frame).

    own_dst=False: [..., 6 (src kp), 2E] = [PE(t_ij), PE(R_ij p_src - p_src)] (the official attribute,
    independent of the dst keypoint). own_dst=True: [..., 6 (dst kp), 6 (src kp), 3E], the same plus
    PE(R_ij p_dst - p_dst), the dst keypoint's own displacement, so that each keypoint node reads
    its rotation flow without having to single out its partner by attention (a departure from
    the official graph: on a pure-denoising probe it cut the rotation-label L1 from 0.15 to 0.04).
    """
    T_ij = geo.relative(T_src, T_dst)
    kp = _kp()
    rot = jnp.einsum("...ij,kj->...ki", T_ij[..., :3, :3], kp) - kp  # [..., 6, 3]
    tr = jnp.broadcast_to(T_ij[..., None, :3, 3], rot.shape)
    e = jnp.concatenate([_pe(tr, cfg), _pe(rot, cfg)], -1)  # [..., 6, 2E]
    if not own_dst:
        return e
    n = cfg.n_kp
    lead = e.shape[:-2]
    pe_rot = _pe(rot, cfg)
    return jnp.concatenate([jnp.broadcast_to(e[..., None, :, :], lead + (n, n, e.shape[-1])),
                            jnp.broadcast_to(pe_rot[..., :, None, :], lead + (n, n, pe_rot.shape[-1]))], -1)


# ----------------------------------------------------------------------------------------------
# The three stages
# ----------------------------------------------------------------------------------------------


def encode_context(params: dict, demo: dict, cfg: IPConfig) -> dict:
    """Per-episode context of one world.

    demo: points [N, L, P, 3] (each cloud in its waypoint's EE frame, m), valid [N, L, P] bool,
    T [N, L, 4, 4] world EE poses, g [N, L] grip (+1 open), mask [N] bool (demo present).
    Returns {"cond_k", "cond_v": [layers, N*L*6, H, dh], "cond_mask": [N*L*6] bool}.
    """
    pp = params["policy"]
    pos, feat = encode_clouds(params["encoder"], demo["points"], demo["valid"], cfg)  # [N, L, M, .]
    S = scene_inputs(pp, pos, feat, cfg)
    G = gripper_inputs(pp, demo["g"], 0, cfg)
    e_ss, e_sg = spatial_edges(pos, cfg)
    S, G = graph.sigma(pp["sigma"], S, G, e_ss, e_sg, gg_edges(cfg), cfg)
    T = demo["T"].astype(jnp.float32)
    e_demo = temporal_edges(T[:, 1:], T[:, :-1], cfg, own_dst=True)  # src t+1 -> dst t (official direction)
    k, v = graph.phi_context(pp["phi"], S, G, e_ss, e_sg, e_demo, cfg)
    N, L = demo["g"].shape
    mask = jnp.repeat(demo["mask"].astype(bool), L * cfg.n_kp)
    return {"cond_k": k, "cond_v": v, "cond_mask": mask}


def encode_current(params: dict, ctx: dict, cur: dict, cfg: IPConfig) -> dict:
    """Per-call state of one world: cur = points [P, 3] (current EE frame, m), valid [P], g [].

    Returns {"pos" [M, 3], "feat" [M, GEO], "rc_k", "rc_v" [layers, 6, H, dh]}.
    """
    pp = params["policy"]
    pos, feat = encode_clouds(params["encoder"], cur["points"], cur["valid"], cfg)
    S = scene_inputs(pp, pos, feat, cfg)
    G = gripper_inputs(pp, jnp.asarray(cur["g"], jnp.float32), 0, cfg)
    e_ss, e_sg = spatial_edges(pos, cfg)
    S, G = graph.sigma(pp["sigma"], S, G, e_ss, e_sg, gg_edges(cfg), cfg)
    G = graph.phi_current(pp["phi"], S, G, e_ss, e_sg, ctx["cond_k"], ctx["cond_v"], ctx["cond_mask"], cfg)
    rc_k, rc_v = graph.psi_current_kv(pp["psi"], G, cfg)
    return {"pos": pos, "feat": feat, "rc_k": rc_k, "rc_v": rc_v}


def denoise(params: dict, state: dict, T_noisy: jax.Array, g_noisy: jax.Array, k: jax.Array,
            cfg: IPConfig) -> jax.Array:
    """Predictions [T, 6, 7] f32 (normalised flow t | flow r | grip) for noisy actions
    T_noisy [T, 4, 4] (current EE frame), g_noisy [T], diffusion step k [] int."""
    pp = params["policy"]
    Tn = T_noisy.astype(jnp.float32)
    pos = geo.to_frame(state["pos"][None], Tn)  # [T, M, 3]: R^T (p - t)
    feat = jnp.broadcast_to(state["feat"][None], (cfg.horizon,) + state["feat"].shape)
    S = scene_inputs(pp, pos, feat, cfg)
    G = gripper_inputs(pp, g_noisy.astype(jnp.float32), jnp.arange(1, cfg.horizon + 1), cfg)
    kemb = layers.dense(pp["kemb"], layers.sinusoidal_embedding(k, cfg.k_dim).astype(cfg.dtype), cfg.dtype)
    G = G + kemb
    e_ss, e_sg = spatial_edges(pos, cfg)
    S, G = graph.sigma(pp["sigma"], S, G, e_ss, e_sg, gg_edges(cfg), cfg)
    H = cfg.horizon
    e_ta = temporal_edges(Tn[None, :], Tn[:, None], cfg)  # [dst b, src a, 6, 2E]: T_a^-1 T_b
    e_ta = e_ta.reshape(H, H * cfg.n_kp, -1)
    ta_mask = jnp.repeat(~jnp.eye(H, dtype=bool), cfg.n_kp, axis=1)[:, None, :]  # [T, 1, T*6]
    eye = jnp.broadcast_to(jnp.eye(4, dtype=jnp.float32), Tn.shape)
    e_rc = temporal_edges(eye, Tn, cfg, own_dst=True)  # [T, 6, 6, 3E]: T_ij = T_EA[j]
    G = graph.psi(pp["psi"], S, G, e_ss, e_sg, e_ta, ta_mask, e_rc, state["rc_k"], state["rc_v"], cfg)
    out = [layers.mlp(pp[h], G, dtype=cfg.dtype) for h in ("head_t", "head_r", "head_g")]
    return jnp.concatenate(out, -1).astype(jnp.float32)


def apply(params: dict, batch: dict, key: jax.Array | None = None, *, cfg: IPConfig) -> jax.Array:
    """Full forward for one sample -> [T, 6, 7]. batch: {"demo": (see encode_context), "cur":
    (see encode_current), "T_noisy" [T, 4, 4], "g_noisy" [T], "k" []}. key is unused (no dropout)."""
    del key
    ctx = encode_context(params, batch["demo"], cfg)
    state = encode_current(params, ctx, batch["cur"], cfg)
    return denoise(params, state, batch["T_noisy"], batch["g_noisy"], batch["k"], cfg)


def sample_actions(params: dict, state: dict, key: jax.Array, cfg: IPConfig, *, num_steps: int = 4,
                   mode: str = "ddim", spacing: str = "leading") -> tuple[jax.Array, jax.Array]:
    """K-step denoising from a per-call state: relative actions T_EA [T, 4, 4], grip [T] (+-1)."""
    fn = lambda Tn, gn, k: denoise(params, state, Tn, gn, k, cfg)  # noqa: E731
    return diffusion.sample(fn, key, cfg, num_steps=num_steps, mode=mode, spacing=spacing)
