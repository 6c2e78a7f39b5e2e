"""IP-S training steps, pure and jitted: the policy loss (decoupled keypoint-flow labels, L1), one
chunk of `steps_per_call` AdamW steps over generated pseudo-tasks (and real demos), the encoder's
occupancy pretraining chunk and the held-out evaluation. `train.py` runs them in its resumable,
time-boxed loop."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from radar_mjx.policy import config as ipconfig, demos, diffusion, encoder, geometry as geo, model, optim, pseudo

if TYPE_CHECKING:
    from radar_mjx.policy.train import TrainConfig


# ----------------------------------------------------------------------------------------------
# Losses and steps (pure; jitted below)
# ----------------------------------------------------------------------------------------------


def policy_loss(pp: dict, enc: dict, batch: dict, key: jax.Array, cfg: ipconfig.IPConfig):
    """Mean L1 between predictions and flow labels over a batch of tasks x samples.

    Per sample: k ~ U{0..K-1}, noisy actions (clamped), one forward, labels (diffusion.py).
    Returns (loss, {"l1_t", "l1_r", "l1_g"}).
    """
    params = {"encoder": enc, "policy": pp}
    B, S = batch["T_gt"].shape[:2]

    def task(tb, key):
        ctx = model.encode_context(params, tb["demo"], cfg)

        def one(cur, T_gt, g_gt, key):
            k1, k2 = jax.random.split(key)
            kd = jax.random.randint(k1, (), 0, cfg.diffusion_steps)
            Tn, gn = diffusion.add_noise(k2, T_gt, g_gt, kd, cfg)
            st = model.encode_current(params, ctx, cur, cfg)
            pred = model.denoise(params, st, Tn, gn, kd, cfg)
            # Labels point at the clipped target, the one add_noise noised (steps beyond 1 cm / 3 deg).
            lab = diffusion.flow_labels(Tn, diffusion.clip_actions(T_gt, cfg), g_gt, cfg)
            return jnp.mean(jnp.abs(pred - lab), axis=(0, 1))  # [7]

        return jax.vmap(one)(tb["cur"], tb["T_gt"], tb["g_gt"], jax.random.split(key, S))

    errs = jax.vmap(task)(batch, jax.random.split(key, B))  # [B, S, 7]
    # Tasks whose plan does not fit the buffer (pseudo.py marks them) carry no weight.
    w = batch["ok"].astype(jnp.float32) if "ok" in batch else jnp.ones((B,), jnp.float32)
    comp = jnp.sum(errs * w[:, None, None], axis=(0, 1)) / jnp.maximum(jnp.sum(w) * S, 1.0)
    return jnp.mean(comp), {"l1_t": jnp.mean(comp[:3]), "l1_r": jnp.mean(comp[3:6]), "l1_g": comp[6]}


RECORD_KEYS = ("demo", "cur", "T_gt", "g_gt", "ok")


def strip_batch(batch: dict) -> dict:
    """The training record (RECORD_KEYS) without the generator's diagnostics (kind, need, t, hold)."""
    return {k: v for k, v in batch.items() if k in RECORD_KEYS}


def batch_stats(batch: dict) -> dict:
    """What a batch showed the policy: valid points per live cloud (mean / min / max) and per demo
    waypoint cloud (mean / min), the fraction of tasks that fit the buffer, grip values below -0.9
    (closed), in (-0.9, 0) (partial) of the targets."""
    cur = jnp.sum(batch["cur"]["valid"], -1).astype(jnp.float32)
    dem = jnp.sum(batch["demo"]["valid"], -1).astype(jnp.float32)
    g = batch["g_gt"]
    return {"cur_pts_mean": jnp.mean(cur), "cur_pts_min": jnp.min(cur), "cur_pts_max": jnp.max(cur),
            "demo_pts_mean": jnp.mean(dem), "demo_pts_min": jnp.min(dem),
            "ok_frac": jnp.mean(batch["ok"].astype(jnp.float32)) if "ok" in batch else jnp.float32(1),
            "grip_partial_frac": jnp.mean(((g > -0.9) & (g < 0)).astype(jnp.float32))}


def policy_hparams(tc: TrainConfig) -> dict:
    """Schedule and optimizer settings as traced scalars (changing them does not recompile)."""
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    warmup = tc.init_warmup_steps if tc.init_weights else tc.warmup_steps
    return {"lr": f(tc.lr), "warmup": f(warmup), "total": f(tc.steps), "lr_final": f(tc.lr_final),
            "wd": f(tc.weight_decay), "clip": f(tc.clip_norm), "fixed": jnp.asarray(tc.overfit_one_batch)}


OVERFIT_KEY = 0
"""PRNG seed of the one batch --overfit-one-batch trains and evaluates on (`training_batch`)."""


def training_batch(k_data: jax.Array, k_real: jax.Array, bank: dict, real: dict, cfg: ipconfig.IPConfig,
                   pcfg: pseudo.PseudoConfig, n_pseudo: int, n_real: int) -> dict:
    """One step's training record: n_pseudo generated tasks (key k_data) and n_real tasks of the
    real demos (key k_real), concatenated along the task axis."""
    batch = strip_batch(pseudo.sample_batch(k_data, bank, n_pseudo, cfg, pcfg))
    if n_real:
        rb = demos.sample_batch(k_real, real, n_real, cfg, samples_per_task=pcfg.samples_per_task,
                                p_flip=pcfg.p_flip, p_recover=pcfg.p_recover)
        batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, rb)
    return batch


def overfit_batch(bank: dict, real: dict, cfg: ipconfig.IPConfig, pcfg: pseudo.PseudoConfig, n_pseudo: int,
                  n_real: int) -> dict:
    """The fixed batch of --overfit-one-batch (its training data and its evaluation set)."""
    k = jax.random.PRNGKey(OVERFIT_KEY)
    return jax.jit(lambda b, r: training_batch(k, k, b, r, cfg, pcfg, n_pseudo, n_real))(bank, real)


def make_policy_chunk(cfg: ipconfig.IPConfig, pcfg: pseudo.PseudoConfig, tc: TrainConfig, n_real: int):
    """Jitted chunk: (pp, opt, key, enc, bank, real, hparams) -> (pp, opt, key, metrics [n, ...]).
    Depends only on shapes (cached), so repeated `train` calls in one process compile once."""
    return _policy_chunk(cfg, pcfg, tc.tasks_per_step, tc.steps_per_call, n_real)


@functools.lru_cache(maxsize=8)
def _policy_chunk(cfg, pcfg, tasks_per_step, steps_per_call, n_real):
    n_pseudo = tasks_per_step - n_real

    def step(carry, _, enc, bank, real, hp):
        pp, opt, key = carry
        sched = optim.warmup_cosine(hp["lr"], hp["warmup"], hp["total"], hp["lr_final"])
        _, update = optim.adamw(sched, weight_decay=hp["wd"], clip_norm=hp["clip"])
        key, k_data, k_real, k_loss = jax.random.split(key, 4)
        # overfit_one_batch (a debugging mode): the same data every step, fresh k and noise (k_loss),
        # as a model that can fit data must denoise it from any noise.
        fixed = jax.random.PRNGKey(OVERFIT_KEY)
        k_data, k_real = (jnp.where(hp["fixed"], fixed, k) for k in (k_data, k_real))
        batch = training_batch(k_data, k_real, bank, real, cfg, pcfg, n_pseudo, n_real)
        (loss, aux), grads = jax.value_and_grad(policy_loss, has_aux=True)(pp, enc, batch, k_loss, cfg)
        pp, opt, stats = update(grads, opt, pp)
        return (pp, opt, key), {"loss": loss, **aux, **stats, **batch_stats(batch)}

    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def chunk(pp, opt, key, enc, bank, real, hp):
        body = functools.partial(step, enc=enc, bank=bank, real=real, hp=hp)
        (pp, opt, key), m = jax.lax.scan(body, (pp, opt, key), None, length=steps_per_call)
        return pp, opt, key, m

    return chunk


def pretrain_hparams(tc: TrainConfig) -> dict:
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return {"lr": f(tc.pretrain_lr), "warmup": f(min(100, tc.pretrain_steps // 10)),
            "total": f(max(tc.pretrain_steps, 1)), "lr_final": f(tc.pretrain_lr_final)}


def make_pretrain_chunk(cfg: ipconfig.IPConfig, pcfg: pseudo.PseudoConfig, tc: TrainConfig):
    """Jitted chunk of occupancy pretraining on {"encoder", "decoder"} (cached like the policy chunk)."""
    return _pretrain_chunk(cfg, pcfg, tc.pretrain_batch, tc.pretrain_queries, tc.steps_per_call)


@functools.lru_cache(maxsize=8)
def _pretrain_chunk(cfg, pcfg, batch_size, n_queries, steps_per_call):
    def loss_fn(ed, batch):
        return encoder.occupancy_loss(ed["encoder"], ed["decoder"], batch, cfg)

    def step(carry, _, bank, bank_q, hp):
        ed, opt, key = carry
        sched = optim.warmup_cosine(hp["lr"], hp["warmup"], hp["total"], hp["lr_final"])
        _, update = optim.adamw(sched, weight_decay=1e-4, clip_norm=1.0)
        key, k = jax.random.split(key)
        batch = pseudo.sample_occupancy(k, bank, bank_q, batch_size, n_queries, cfg, pcfg)
        loss, grads = jax.value_and_grad(loss_fn)(ed, batch)
        ed, opt, stats = update(grads, opt, ed)
        return (ed, opt, key), {"loss": loss, **stats}

    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def chunk(ed, opt, key, bank, bank_q, hp):
        body = functools.partial(step, bank=bank, bank_q=bank_q, hp=hp)
        (ed, opt, key), m = jax.lax.scan(body, (ed, opt, key), None, length=steps_per_call)
        return ed, opt, key, m

    return chunk


EVAL_SAMPLERS = (diffusion.DEFAULT_SAMPLER, "x0", "ddim_trailing", "ddim_leading")


@functools.lru_cache(maxsize=4)
def make_eval(cfg: ipconfig.IPConfig, num_steps: int, samplers: tuple[str, ...] = EVAL_SAMPLERS):
    """Jitted held-out evaluation: params, batch, key -> per-sampler errors per horizon step
    (samplers: names of diffusion.SAMPLERS, plus the "baseline_stay" reference)."""
    unknown = [n for n in samplers if n not in diffusion.SAMPLERS]
    if unknown:
        raise ValueError(f"make_eval: unknown samplers {unknown}; known: {list(diffusion.SAMPLERS)}")
    samplers = {n: diffusion.SAMPLERS[n] for n in samplers}

    @jax.jit
    def run(params, batch, key):
        B, S = batch["T_gt"].shape[:2]

        def task(tb, key):
            ctx = model.encode_context(params, tb["demo"], cfg)

            def one(cur, key):
                st = model.encode_current(params, ctx, cur, cfg)
                return {n: model.sample_actions(params, st, key, cfg, num_steps=num_steps, mode=m, spacing=s)
                        for n, (m, s) in samplers.items()}

            return jax.vmap(one)(tb["cur"], jax.random.split(key, S))

        preds = jax.vmap(task)(batch, jax.random.split(key, B))
        # Reference: staying still with the current grip (what an uninformed policy scores).
        stay = jnp.broadcast_to(jnp.eye(4), batch["T_gt"].shape)
        preds["baseline_stay"] = (stay, jnp.broadcast_to(batch["cur"]["g"][..., None], batch["g_gt"].shape))
        out = {}
        for name, (T_p, g_p) in preds.items():
            d = geo.relative(batch["T_gt"], T_p)  # [B, S, T, 4, 4]
            out[name] = {
                "trans_cm": 100 * jnp.mean(jnp.linalg.norm(d[..., :3, 3], axis=-1), axis=(0, 1)),
                "rot_deg": jnp.rad2deg(jnp.mean(geo.rot_angle(d[..., :3, :3]), axis=(0, 1))),
                # continuous grips: right within 0.25 (closed -1, hook -0.6, open +1 stay apart)
                "grip_acc": jnp.mean((jnp.abs(g_p - batch["g_gt"]) < 0.25).astype(jnp.float32), axis=(0, 1)),
            }
        return out

    return run
