"""Diffusion over relative EE actions with decoupled keypoint-flow targets (Instant Policy section 3.3).

Actions are T_EA [T, 4, 4], the future EE poses in the current EE frame. What is noised is the
normalised 6-D vector x = (t / (1 cm (j+1)), log R / (3 deg (j+1))) per horizon step j (in
[-1, 1] for motions spaced <= 1 cm / 3 deg per step), plus the gripper in {-1, +1}; DDPM noise
with the squaredcos_cap_v2 schedule (100 steps), clamped to [-1, 1].

Network target (x0 "flow" in keypoint space, decoupled), with T_ng = T_noisy^-1 T_gt and the six
gripper keypoints p:
    translation label = t_ng / (2 cm (j+1))                  (the same for all 6 nodes)
    rotation label    = (R_ng p - p) / (2 chord_j),  chord_j = sqrt(2 * 0.06^2 (1 - cos 3deg (j+1)))
    gripper label     = g_gt
Decoding a prediction: x0 keypoints = p + rotation flow + mean_nodes(translation flow), in the
noisy action's frame; Kabsch (SVD) gives T_rel and x0 = T_noisy T_rel.

Sampling (`sample`): a real DDIM (eta = 0) with proper timestep indices, the update done in the
normalised 6-D space in which the noise was added (the paper does it on keypoints; the two agree
to first order). `mode="x0"` reproduces the official code's behaviour, which (quirk 4b) jumps to
the predicted x0 at every step. `spacing` is "leading" (75, 50, 25, 0 for K = 4, as diffusers
and the research note) or "trailing" (99, 74, 49, 24: the first step sees the true noise level).
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo
from radar_mjx.policy.config import IPConfig


def alphas_cumprod(n_steps: int = 100) -> np.ndarray:
    """squaredcos_cap_v2 cumulative alphas [n] float64 (diffusers' betas_for_alpha_bar, max beta 0.999)."""
    f = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    betas = np.array([min(1 - f((i + 1) / n_steps) / f(i / n_steps), 0.999) for i in range(n_steps)])
    return np.cumprod(1.0 - betas)


def step_bounds(cfg: IPConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-horizon-step bounds: translation [T] m and rotation [T] rad, (j + 1) times the step."""
    j = np.arange(1, cfg.horizon + 1, dtype=np.float64)
    return (cfg.trans_step_m * j).astype(np.float32), np.deg2rad(cfg.rot_step_deg * j).astype(np.float32)


def chords(cfg: IPConfig) -> np.ndarray:
    """chord_j [T] m = sqrt(2 * 0.06^2 * (1 - cos(rot_j))): keypoint travel of a rot_j rotation."""
    _, rot = step_bounds(cfg)
    return np.sqrt(2 * 0.06 ** 2 * (1 - np.cos(rot.astype(np.float64)))).astype(np.float32)


def normalise(T_EA: jax.Array, cfg: IPConfig) -> jax.Array:
    """Relative actions [..., T, 4, 4] -> normalised 6-D [..., T, 6] (not clamped)."""
    tb, rb = step_bounds(cfg)
    v = geo.pose_to_vec(T_EA)
    return jnp.concatenate([v[..., :3] / tb[:, None], v[..., 3:] / rb[:, None]], -1)


def denormalise(x: jax.Array, cfg: IPConfig) -> jax.Array:
    """Normalised 6-D [..., T, 6] -> relative actions [..., T, 4, 4]."""
    tb, rb = step_bounds(cfg)
    return geo.vec_to_pose(jnp.concatenate([x[..., :3] * tb[:, None], x[..., 3:] * rb[:, None]], -1))


def clip_actions(T_EA: jax.Array, cfg: IPConfig) -> jax.Array:
    """Relative actions [..., T, 4, 4] clipped into the normalisation box (each 6-D component of
    step j within 1 cm (j+1) / 3 deg (j+1)): what `add_noise` noises, hence what the labels must
    point at, so input and label agree for out-of-range targets."""
    return denormalise(jnp.clip(normalise(T_EA, cfg), -1.0, 1.0), cfg)


def add_noise(key: jax.Array, T_gt: jax.Array, g_gt: jax.Array, k: jax.Array, cfg: IPConfig
              ) -> tuple[jax.Array, jax.Array]:
    """Noisy actions at step k [] int: (T_noisy [T, 4, 4], g_noisy [T]), both clamped to the box."""
    ac = jnp.asarray(alphas_cumprod(cfg.diffusion_steps), jnp.float32)[k]
    kx, kg = jax.random.split(key)
    x0 = jnp.clip(normalise(T_gt, cfg), -1.0, 1.0)
    x = jnp.sqrt(ac) * x0 + jnp.sqrt(1 - ac) * jax.random.normal(kx, x0.shape)
    g = jnp.sqrt(ac) * g_gt + jnp.sqrt(1 - ac) * jax.random.normal(kg, g_gt.shape)
    return denormalise(jnp.clip(x, -1.0, 1.0), cfg), jnp.clip(g, -1.0, 1.0)


def flow_labels(T_noisy: jax.Array, T_gt: jax.Array, g_gt: jax.Array, cfg: IPConfig) -> jax.Array:
    """Normalised per-node targets [T, 6, 7] = [translation flow 3 | rotation flow 3 | grip 1]."""
    tb, _ = step_bounds(cfg)
    ch = chords(cfg)
    kp = jnp.asarray(geo.GRIPPER_KEYPOINTS)
    T_ng = geo.relative(T_noisy, T_gt)  # [T, 4, 4]
    lt = T_ng[:, :3, 3] / (2 * tb[:, None])  # [T, 3]
    lr = (jnp.einsum("tij,kj->tki", T_ng[:, :3, :3], kp) - kp) / (2 * ch[:, None, None])  # [T, 6, 3]
    lt = jnp.broadcast_to(lt[:, None, :], lr.shape)
    lg = jnp.broadcast_to(g_gt[:, None, None], lr.shape[:2] + (1,))
    return jnp.concatenate([lt, lr, lg], -1)


def pred_to_pose(T_noisy: jax.Array, pred: jax.Array, cfg: IPConfig) -> tuple[jax.Array, jax.Array]:
    """Decode predictions [T, 6, 7] for noisy actions [T, 4, 4] into x0 poses [T, 4, 4] and grips [T]."""
    tb, _ = step_bounds(cfg)
    ch = chords(cfg)
    kp = jnp.asarray(geo.GRIPPER_KEYPOINTS)
    pred = pred.astype(jnp.float32)
    dt = pred[..., :3] * (2 * tb[:, None, None])
    dr = pred[..., 3:6] * (2 * ch[:, None, None])
    target = kp + dr + jnp.mean(dt, -2, keepdims=True)  # x0 keypoints in the noisy frame
    T_rel = geo.kabsch(jnp.broadcast_to(kp, target.shape), target)
    return T_noisy @ T_rel, jnp.mean(pred[..., 6], -1)


def ddim_timesteps(num_steps: int, n_train: int = 100, spacing: str = "leading") -> np.ndarray:
    """Inference timesteps, decreasing: leading (75, 50, 25, 0) or trailing (99, 74, 49, 24) for K=4."""
    if spacing == "leading":
        return (np.arange(num_steps) * (n_train // num_steps))[::-1].astype(np.int32)
    if spacing == "trailing":
        return (np.round(np.arange(n_train, 0, -n_train / num_steps)) - 1).astype(np.int32)
    raise ValueError(f"spacing must be 'leading' or 'trailing', got {spacing!r}")


SAMPLERS = {"ddim_leading": ("ddim", "leading"), "ddim_trailing": ("ddim", "trailing"), "x0": ("x0", "leading"),
            "x0_trailing": ("x0", "trailing")}
"""Sampler name -> (`sample` mode, spacing). "x0" is the official code's jump to the prediction,
at the leading timesteps (75, 50, 25, 0 for K = 4); "x0_trailing" jumps at 99, 74, 49, 24."""
DEFAULT_SAMPLER = "x0_trailing"
"""The executor's and evaluation's sampler: on the held-out probe of the 2026-12-22 weights
(benchmarks/RESULTS.md) it ties x0 on translation and is the best on rotation, and its first step
sees the noise level of its pure-noise input (DDIM leading starts at k = 75 and is the worst)."""

DenoiseFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
"""(T_noisy [T, 4, 4], g_noisy [T], k [] int32) -> predictions [T, 6, 7]."""


def sample(denoise_fn: DenoiseFn, key: jax.Array, cfg: IPConfig, *, num_steps: int = 4,
           mode: str = "ddim", spacing: str = "leading") -> tuple[jax.Array, jax.Array]:
    """Denoise from a clamped Gaussian: relative actions T_EA [T, 4, 4] and grip [T] in [-1, +1].

    One `lax.scan` over the K timesteps, so `denoise_fn` is traced once. mode: "ddim" (eta = 0)
    or "x0" (jump to the prediction every step, the official behaviour).
    """
    if mode not in ("ddim", "x0"):
        raise ValueError(f"mode must be 'ddim' or 'x0', got {mode!r}")
    ts = ddim_timesteps(num_steps, cfg.diffusion_steps, spacing)
    ac = alphas_cumprod(cfg.diffusion_steps)
    prev = np.concatenate([ts[1:], [-1]])
    ab_t = jnp.asarray(ac[ts], jnp.float32)
    ab_p = jnp.asarray(np.where(prev >= 0, ac[np.maximum(prev, 0)], 1.0), jnp.float32)
    kx, kg = jax.random.split(key)
    x = jnp.clip(jax.random.normal(kx, (cfg.horizon, 6)), -1.0, 1.0)
    g = jnp.clip(jax.random.normal(kg, (cfg.horizon,)), -1.0, 1.0)

    def step(carry, inp):
        x, g = carry
        t, a_t, a_p = inp
        T_noisy = denormalise(x, cfg)
        pred = denoise_fn(T_noisy, g, t)
        T0, g0 = pred_to_pose(T_noisy, pred, cfg)
        x0 = jnp.clip(normalise(T0, cfg), -1.0, 1.0)
        g0 = jnp.clip(g0, -1.0, 1.0)
        if mode == "x0":
            return (x0, g0), None
        eps_x = (x - jnp.sqrt(a_t) * x0) / jnp.sqrt(1 - a_t)
        eps_g = (g - jnp.sqrt(a_t) * g0) / jnp.sqrt(1 - a_t)
        x = jnp.clip(jnp.sqrt(a_p) * x0 + jnp.sqrt(1 - a_p) * eps_x, -1.0, 1.0)
        g = jnp.clip(jnp.sqrt(a_p) * g0 + jnp.sqrt(1 - a_p) * eps_g, -1.0, 1.0)
        return (x, g), None

    (x, g), _ = jax.lax.scan(step, (x, g), (jnp.asarray(ts), ab_t, ab_p))
    # The grip stays continuous in [-1, 1] (a hook grip is -0.6); `context.grip_cmd` maps it to
    # the command and snaps near-full values to 0 / 1.
    return denormalise(x, cfg), g
