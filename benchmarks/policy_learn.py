"""Learnability benchmark (issue 22): does the policy's recipe learn to act FROM ITS CONTEXT?

    python benchmarks/policy_learn.py                      # ~15 min of training on the CPU
    python benchmarks/policy_learn.py --quick              # ~2-4 min smoke run (tests)
    python benchmarks/policy_learn.py --steps 1200         # a fixed step count: reproducible

A small config trains from scratch on one narrow family (`policy/families.py` "place": carry a
held part to a pose given in the goal object's frame, with a yaw drawn per instance), with the
project's own training pieces: `train_steps.policy_loss` (keypoint-flow labels, L1) and
`optim.adamw` with warm-up + cosine, after a short occupancy pretraining of the encoder
(`train_steps.make_pretrain_chunk`; then frozen). The held-out evaluation uses *pairs* of fresh
instances that share the part, the goal and the live layout but not the placement, and scores
translation (cm) and rotation (deg) error at horizon steps 1 and 8 and grip accuracy:
  k99       the denoiser's one-step x0 prediction from pure noise at k = 99 (the context decides)
  default   the full sampler with the executor's default settings (`executor.GNNPolicy`)
  x0        the full sampler, x0 mode (the official behaviour), leading spacing as the trainer's eval
  ddim_leading  the full sampler as the executor's default was before issue 22 (DDIM, leading)
each with the task's own context ("own") and with its pair's context ("shuffled", another
instance), against staying still. A policy that reads its context beats both clearly; a
context-blind or memorising one beats only stay-still (its "own" and "shuffled" agree).

Time: --budget-s is the policy-training wall time after compilation; compiling (generator, step,
evaluation) and pretraining come on top (~4-5 min on the 2-core VM). Without --steps the cosine
length is fixed after the first timed chunk from the measured rate, so the step count depends on
the machine (it is recorded; rerun with --steps N to reproduce a run: the same seed and N give
the same numbers). Writes JSON (default benchmarks/results/policy_learn.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import environment, write_json  # noqa: E402

MODELS = ("tiny", "small")


def model_config(name: str):
    """tiny: config.tiny(); small: between tiny and IP-S (2x the width, two layers)."""
    from radar_mjx.policy import config

    if name == "tiny":
        return config.tiny()
    return config.tiny(hidden=64, heads=4, layers=2, emb_dim=16, grip_dim=8, k_dim=16,
                       sa1_msg=(32, 32), sa1_out=(32, 32), sa2_msg=(32, 32), sa2_out=(32, 32))


# ----------------------------------------------------------------------------------------------
# Training (jitted chunks)
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def train_chunk(cfg, fc, n_tasks: int, steps: int):
    """Jitted (pp, opt, key, enc, bank, pool, hp) -> (pp, opt, key, metrics [steps]): `steps`
    AdamW steps of `train_steps.policy_loss` on fresh family batches."""
    import jax

    from radar_mjx.policy import families, optim, train_steps

    def step(carry, _, enc, bank, pool, hp):
        pp, opt, key = carry
        sched = optim.warmup_cosine(hp["lr"], hp["warmup"], hp["total"], hp["lr_final"])
        _, update = optim.adamw(sched, weight_decay=hp["wd"], clip_norm=hp["clip"])
        key, k_data, k_loss = jax.random.split(key, 3)
        batch = families.strip(families.sample_batch(k_data, bank, pool, n_tasks, cfg, fc))
        (loss, aux), grads = jax.value_and_grad(train_steps.policy_loss, has_aux=True)(pp, enc, batch, k_loss, cfg)
        pp, opt, stats = update(grads, opt, pp)
        return (pp, opt, key), {"loss": loss, **aux, **stats}

    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def chunk(pp, opt, key, enc, bank, pool, hp):
        body = functools.partial(step, enc=enc, bank=bank, pool=pool, hp=hp)
        (pp, opt, key), m = jax.lax.scan(body, (pp, opt, key), None, length=steps)
        return pp, opt, key, m

    return chunk


def pretrain_encoder(params, cfg, bank_np, steps: int, seed: int, log) -> tuple[dict, dict]:
    """Occupancy pretraining of the encoder with the trainer's chunk (16 scenes x 256 queries a step)."""
    import jax
    import jax.numpy as jnp

    from radar_mjx.policy import encoder, optim, pseudo, train, train_steps

    if steps <= 0:
        return params, {"steps": 0}
    spc = 25
    tc = train.TrainConfig(pretrain_steps=steps, pretrain_batch=16, pretrain_queries=256, steps_per_call=spc)
    chunk = train_steps.make_pretrain_chunk(cfg, pseudo.PseudoConfig(), tc)
    hp = train_steps.pretrain_hparams(tc)
    bank = pseudo.bank_to_device(bank_np)
    bank_q = {"queries": jnp.asarray(bank_np["queries"], jnp.float32), "occ": jnp.asarray(bank_np["occ"])}
    ed = {"encoder": params["encoder"], "decoder": encoder.decoder_init(jax.random.PRNGKey(seed + 7), cfg)}
    opt = optim.adamw(1.0)[0](ed)
    key = jax.random.PRNGKey(seed + 11)
    t0, losses = time.time(), []
    for i in range(0, steps, spc):
        ed, opt, key, m = chunk(ed, opt, key, bank, bank_q, hp)
        losses.append(float(jnp.mean(m["loss"])))
        if i == 0:
            log(f"pretrain: first chunk (compile) {time.time() - t0:.1f} s, occupancy BCE {losses[0]:.3f}")
    out = {"steps": len(losses) * spc, "wall_s": round(time.time() - t0, 1), "bce_first": round(losses[0], 4),
           "bce_last": round(losses[-1], 4)}
    log(f"pretrain: {out}")
    return {**params, "encoder": ed["encoder"]}, out


def train_policy(params, cfg, fc, bank, pool, args, log, deadline: float) -> tuple[dict, dict]:
    """Policy training: exactly --steps steps when given (reproducible; no time limit), else for
    --budget-s of wall time after the first (compiling) chunk and never past `deadline`
    (time.time()). The cosine ends at the planned step count. Returns (params, record)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from radar_mjx.policy import optim

    spc = args.steps_per_call
    chunk = train_chunk(cfg, fc, args.tasks_per_step, spc)
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    total = args.steps or None
    hp = {"lr": f(args.lr), "warmup": f(args.warmup), "total": f(total or 10 ** 6), "lr_final": f(args.lr / 10),
          "wd": f(1e-2), "clip": f(1.0)}
    pp, opt = params["policy"], optim.adamw(1.0)[0](params["policy"])
    key = jax.random.PRNGKey(args.seed + 1)
    step, t_train, cpu_train, curve, compile_s, chunk_s, stopped = 0, 0.0, 0.0, [], None, None, "steps"
    while total is None or step < total:
        t, c = time.time(), time.process_time()
        pp, opt, key, m = chunk(pp, opt, key, params["encoder"], bank, pool, hp)
        m = jax.device_get(m)
        dt = time.time() - t
        step += spc
        if compile_s is None:
            compile_s = dt
            log(f"train: first chunk (compile + {spc} steps) {dt:.1f} s")
        else:
            t_train, cpu_train = t_train + dt, cpu_train + time.process_time() - c
            chunk_s = dt if chunk_s is None else 0.8 * chunk_s + 0.2 * dt
        if total is None and chunk_s is not None:   # fix the cosine from the measured rate (in warm-up)
            total = step + int(max(min(args.budget_s - t_train, deadline - time.time()), 0) / chunk_s) * spc
            hp["total"] = f(total)
            log(f"train: {dt / spc:.3f} s/step -> {total} steps planned")
        row = {"step": step, **{k: float(np.mean(m[k])) for k in ("loss", "l1_t", "l1_r", "l1_g")},
               "lr": float(m["lr"][-1])}
        curve.append({k: round(v, 5) for k, v in row.items()})
        if len(curve) % 10 == 1:
            log("train: " + " ".join(f"{k} {v:.4g}" for k, v in row.items()))
        if not np.isfinite(row["loss"]):
            raise FloatingPointError(f"policy loss is {row['loss']} at step {step}")
        if not args.steps and chunk_s is not None:
            if t_train + chunk_s > args.budget_s:
                stopped = "budget_s"
                break
            if time.time() + chunk_s > deadline:
                stopped = "total_s"
                break
    n = args.tasks_per_step * fc.samples_per_task
    timed = step - spc
    rec = {"steps": step, "planned_steps": total, "stopped": stopped, "compile_s": round(compile_s, 1),
           "train_s": round(t_train, 1), "train_cpu_s": round(cpu_train, 1),
           "steps_per_s": round(timed / t_train, 3) if t_train else None,
           "cpu_s_per_step": round(cpu_train / timed, 4) if timed else None, "samples_per_step": n,
           "samples_seen": step * n, "curve": curve}
    return {**params, "policy": pp}, rec


# ----------------------------------------------------------------------------------------------
# Evaluation
# ----------------------------------------------------------------------------------------------


def samplers() -> dict:
    """name -> (num_steps, mode, spacing): the executor's default, the x0 sampler, and DDIM leading
    (the executor's default before issue 22, so one run scores the sampler before and after)."""
    from radar_mjx.policy import executor

    d = {f.name: f.default for f in dataclasses.fields(executor.GNNPolicy)}
    return {"default": (d["num_steps"], d["mode"], d["spacing"]), "x0": (d["num_steps"], "x0", "leading"),
            "ddim_leading": (d["num_steps"], "ddim", "leading")}


@functools.lru_cache(maxsize=4)
def make_eval(cfg, sampler_items: tuple):
    """Jitted (params, batch, perm, key) -> {context: {predictor: (T [B, S, H, 4, 4], g [B, S, H])}}."""
    import jax
    import jax.numpy as jnp

    from radar_mjx.policy import diffusion, model

    def predict(params, ctx, cur, key):
        st = model.encode_current(params, ctx, cur, cfg)
        kx, kg, ks = jax.random.split(key, 3)
        x = jnp.clip(jax.random.normal(kx, (cfg.horizon, 6)), -1.0, 1.0)
        g = jnp.clip(jax.random.normal(kg, (cfg.horizon,)), -1.0, 1.0)
        Tn = diffusion.denormalise(x, cfg)
        k = jnp.int32(cfg.diffusion_steps - 1)
        out = {"k99": diffusion.pred_to_pose(Tn, model.denoise(params, st, Tn, g, k, cfg), cfg)}
        for name, (n, mode, spacing) in sampler_items:
            out[name] = model.sample_actions(params, st, ks, cfg, num_steps=n, mode=mode, spacing=spacing)
        return out

    @jax.jit
    def run(params, batch, perm, key):
        B, S = batch["T_gt"].shape[:2]
        ctx = jax.vmap(lambda d: model.encode_context(params, d, cfg))(batch["demo"])
        both = jax.tree.map(lambda x: jnp.stack([x, x[perm]]), ctx)   # [2 (own, shuffled), B, ...]
        keys = jax.random.split(key, B * S).reshape(B, S, -1)   # the same noise for both contexts
        task = lambda cb, cur, kb: jax.vmap(lambda cu, k: predict(params, cb, cu, k))(cur, kb)  # noqa: E731
        out = jax.vmap(lambda c: jax.vmap(task)(c, batch["cur"], keys))(both)   # one trace for both
        return {name: jax.tree.map(lambda x: x[i], out) for i, name in enumerate(("own", "shuffled"))}

    return run


def errors(T_p, g_p, T_gt, g_gt) -> dict:
    """Per-task errors (host numpy): trans_cm, rot_deg [B, H] (mean over samples), grip_acc [B]."""
    import numpy as np

    from radar_mjx.policy import geometry as geo

    d = np.asarray(geo.relative(T_gt, T_p))
    tr = 100 * np.linalg.norm(d[..., :3, 3], axis=-1).mean(1)
    rot = np.rad2deg(np.asarray(geo.rot_angle(d[..., :3, :3]))).mean(1)
    grip = (np.abs(np.asarray(g_p) - np.asarray(g_gt)) < 0.25).mean((1, 2))
    return {"trans_cm": tr, "rot_deg": rot, "grip_acc": grip}


def summarise(e: dict) -> dict:
    """Means (and standard errors over tasks) at horizon steps 1 and H, grip accuracy."""
    import numpy as np

    B = e["trans_cm"].shape[0]
    out = {}
    for q, unit in (("trans_cm", "t"), ("rot_deg", "r")):
        for j, h in ((0, 1), (-1, e[q].shape[1])):
            v = e[q][:, j]
            out[f"{unit}{h}"] = round(float(v.mean()), 4)
            out[f"{unit}{h}_sem"] = round(float(v.std(ddof=1) / np.sqrt(B)), 4)
    out["grip"] = round(float(e["grip_acc"].mean()), 4)
    return out


EVAL_CHUNK = 2
"""Pairs per evaluation call (the held-out set is evaluated in chunks of this many pairs): on
jax 0.10.2's CPU backend the evaluation program at 8 or more pairs per call segfaulted in an
XLA worker thread while 2 ran clean (benchmarks/RESULTS.md, 2026-12-22)."""


def prepare_eval(params, cfg, fc, bank, pool, pairs: int, seed: int) -> dict:
    """The held-out pairs (ceil(pairs / EVAL_CHUNK) chunks of EVAL_CHUNK) and the evaluation
    compiled ahead of training (its cost is then known)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from radar_mjx.policy import families

    t = time.time()
    n = -(-pairs // EVAL_CHUNK)
    gen = jax.jit(lambda k: families.sample_pairs(k, bank, pool, EVAL_CHUNK, cfg, fc))
    batches = [gen(jax.random.fold_in(jax.random.PRNGKey(10 ** 6 + seed), i)) for i in range(n)]
    yaw = np.concatenate([np.asarray(b["rel_yaw"]) for b in batches])
    batches = [families.strip(b) for b in batches]
    perm = jnp.asarray(families.partner(2 * EVAL_CHUNK))
    keys = [jax.random.fold_in(jax.random.PRNGKey(2 * 10 ** 6 + seed), i) for i in range(n)]
    run = make_eval(cfg, tuple(samplers().items())).lower(params, batches[0], perm, keys[0]).compile()
    return {"batches": batches, "perm": perm, "keys": keys, "run": run, "pairs": n * EVAL_CHUNK,
            "compile_s": round(time.time() - t, 1),
            "pair_rel_yaw_gap_deg": round(float(np.rad2deg(np.abs(yaw[0::2] - yaw[1::2])).mean()), 2)}


def evaluate(params, prep: dict) -> dict:
    """Rows of summarised errors: stay_still and <predictor>/<own|shuffled>."""
    import jax
    import numpy as np

    t = time.time()
    res = [jax.device_get(prep["run"](params, b, prep["perm"], k)) for b, k in zip(prep["batches"], prep["keys"])]
    res = jax.tree.map(lambda *x: np.concatenate(x), *res)
    cat = lambda f: np.concatenate([np.asarray(f(b)) for b in prep["batches"]])  # noqa: E731
    T_gt, g_gt, g_cur = cat(lambda b: b["T_gt"]), cat(lambda b: b["g_gt"]), cat(lambda b: b["cur"]["g"])
    stay = (np.broadcast_to(np.eye(4, dtype=np.float32), T_gt.shape), np.broadcast_to(g_cur[..., None], g_gt.shape))
    rows = {"stay_still": summarise(errors(*stay, T_gt, g_gt))}
    for ctx in ("own", "shuffled"):
        for pred, (T_p, g_p) in res[ctx].items():
            rows[f"{pred}/{ctx}"] = summarise(errors(T_p, g_p, T_gt, g_gt))
    return {"pairs": prep["pairs"], "tasks": int(T_gt.shape[0]), "samples": int(np.prod(T_gt.shape[:2])),
            "compile_s": prep["compile_s"], "run_s": round(time.time() - t, 1),
            "pair_rel_yaw_gap_deg": prep["pair_rel_yaw_gap_deg"], "rows": rows}


def verdict(rows: dict, ratio: float = 0.7) -> dict:
    """Per predictor: own / stay-still and own / shuffled at horizon step 8, and whether both are
    below `ratio` for translation and rotation (the context is used)."""
    out = {}
    for name in sorted({k.split("/")[0] for k in rows if "/" in k}):
        own, shuf, stay = rows[f"{name}/own"], rows[f"{name}/shuffled"], rows["stay_still"]
        r = {}
        for q in ("t8", "r8"):
            r[f"{q}_vs_stay"] = round(own[q] / max(stay[q], 1e-9), 3)
            r[f"{q}_vs_shuffled"] = round(own[q] / max(shuf[q], 1e-9), 3)
        r["uses_context"] = all(v < ratio for v in r.values())
        out[name] = r
    return {"threshold": ratio, **out}


def print_table(rows: dict) -> None:
    cols = ("t1", "t8", "r1", "r8", "grip")
    print(f"{'predictor/context':<20}" + "".join(f"{c:>14}" for c in ("trans@1 cm", "trans@8 cm", "rot@1 deg",
                                                                        "rot@8 deg", "grip acc")))
    for name, r in rows.items():
        cells = [f"{r[c]:.3f}" if c == "grip" else f"{r[c]:.2f}+-{r[c + '_sem']:.2f}" for c in cols]
        print(f"{name:<20}" + "".join(f"{c:>14}" for c in cells))


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget-s", type=float, default=900.0, help="policy-training wall time (s) after compiling")
    ap.add_argument("--total-s", type=float, default=1140.0,
                    help="cap on the whole script's wall time (s): training stops early to meet it")
    ap.add_argument("--steps", type=int, default=0, help="fixed policy steps (overrides --budget-s; reproducible)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 60 s budget, 50 pretrain steps, 8 eval pairs")
    ap.add_argument("--model", choices=MODELS, default="tiny")
    ap.add_argument("--tasks-per-step", type=int, default=16)
    ap.add_argument("--samples-per-task", type=int, default=4)
    ap.add_argument("--steps-per-call", type=int, default=25)
    ap.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (cosine to lr / 10)")
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--pretrain-steps", type=int, default=500, help="encoder occupancy pretraining steps (0: random)")
    ap.add_argument("--eval-pairs", type=int, default=64, help="held-out instance pairs (2x tasks)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compile-cache-dir", default="", help="persistent JAX compilation cache (empty: off)")
    ap.add_argument("--save-weights", default="", help="also write the trained weights here (npz)")
    ap.add_argument("--weights", default="", help="evaluate these --save-weights weights; no training")
    ap.add_argument("--out", default="benchmarks/results/policy_learn.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.budget_s, args.pretrain_steps, args.eval_pairs = 60.0, min(args.pretrain_steps, 50), 8
        args.total_s = min(args.total_s, 900.0)
        args.tasks_per_step = min(args.tasks_per_step, 8)
    for name in ("tasks_per_step", "samples_per_task", "steps_per_call", "eval_pairs"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1")
    if args.budget_s <= 0 or args.total_s <= 60 or args.steps < 0 or args.pretrain_steps < 0 or args.lr <= 0:
        ap.error("--budget-s and --lr must be > 0, --total-s > 60, --steps and --pretrain-steps >= 0")
    if args.weights and not Path(args.weights).is_file():
        ap.error(f"--weights {args.weights}: no such file")
    if args.steps and args.steps % args.steps_per_call:
        ap.error(f"--steps must be a multiple of --steps-per-call ({args.steps_per_call})")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    import jax

    if args.compile_cache_dir:
        jax.config.update("jax_compilation_cache_dir", args.compile_cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from radar_mjx.policy import checkpoint, families, meshes, model, pseudo

    t0 = time.time()
    log = lambda s: print(f"[{time.time() - t0:7.1f} s] {s}", flush=True)  # noqa: E731
    cfg = model_config(args.model)
    fc = families.PlaceConfig(samples_per_task=args.samples_per_task)
    bank_np = meshes.get(None)
    pool = families.pools(bank_np, fc)
    bank = families.family_bank(pseudo.bank_to_device(bank_np), fc)
    params = model.init(jax.random.PRNGKey(args.seed), cfg)
    result = {"benchmark": "policy_learn", **environment(), "load_avg_start": [round(x, 2) for x in os.getloadavg()], "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "args": vars(args), "model_config": dataclasses.asdict(cfg), "family": dataclasses.asdict(fc),
              "policy_params": model.count_params(params["policy"]), "samplers": samplers(),
              "pools": {k: int(v.shape[0]) for k, v in pool.items()}}
    log(f"model {args.model}: {result['policy_params']} policy params; family pools {result['pools']}")
    if args.weights:   # evaluate saved weights (of --save-weights) instead of training
        loaded, cfg_d, meta = checkpoint.load_weights(args.weights)
        if checkpoint.config_from_dict(type(cfg), cfg_d) != cfg:
            raise SystemExit(f"policy_learn: {args.weights} holds another model config than --model {args.model}")
        params = jax.tree.map(jax.numpy.asarray, loaded)
        result.update(pretrain=meta.get("pretrain"), train=meta.get("train"), weights=args.weights)
        prep = prepare_eval(params, cfg, fc, bank, pool, args.eval_pairs, args.seed)
    else:
        params, result["pretrain"] = pretrain_encoder(params, cfg, bank_np, args.pretrain_steps, args.seed, log)
        prep = prepare_eval(params, cfg, fc, bank, pool, args.eval_pairs, args.seed)
        log(f"evaluation compiled in {prep['compile_s']} s")
        # Without --steps, training stops in time for the evaluation run (a few s) within --total-s.
        deadline = t0 + args.total_s - 30.0
        params, result["train"] = train_policy(params, cfg, fc, bank, pool, args, log, deadline)
        tr = result["train"]
        log(f"trained {tr['steps']} steps ({tr['samples_seen']} samples) in {tr['train_s']} s: "
            f"{tr['steps_per_s']} steps/s, {tr['cpu_s_per_step']} CPU s/step")
        if args.save_weights:
            checkpoint.save_weights(args.save_weights, params, cfg, {"pretrain": result["pretrain"], "train": tr})
    result["eval"] = evaluate(params, prep)
    result["verdict"] = verdict(result["eval"]["rows"])
    result["wall_s"] = round(time.time() - t0, 1)
    result["cpu_s"] = round(time.process_time(), 1)
    result["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    write_json(args.out, result)
    print_table(result["eval"]["rows"])
    print("verdict (own / baseline at step 8; < %.1f for both = uses its context): %s"
          % (result["verdict"]["threshold"], {k: v for k, v in result["verdict"].items() if k != "threshold"}))
    log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
