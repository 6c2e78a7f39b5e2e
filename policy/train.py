"""Train IP-S: occupancy pretraining of the encoder (then frozen), then the policy on pseudo-demos.

    python -m radar_mjx.policy.train --ckpt-dir runs/policy --time-budget-s 540 --steps 12000

Resumable and time-boxed, for device calls of at most 10 minutes: every call continues from the
newest checkpoint in `--ckpt-dir` (phase, step, optimizer state and PRNG key included), stops
cleanly before `--time-budget-s` (compile time counts) after writing a checkpoint and the
shipped-weight file, and prints one JSON summary line last. Run the same command again until the
summary says `"done": true`. Phases: 0 = encoder pretraining (`--pretrain-steps`), 1 = policy
(`--steps`), 2 = done.

Everything runs on the device inside jitted `lax.scan` chunks of `--steps-per-call` steps: the
pseudo-demo generator (`pseudo.py`), the frozen encoder, the graph forward/backward in bfloat16
with float32 master weights, and the hand-written AdamW (`optim.py`). `log.jsonl` in the
checkpoint folder gets one line per chunk (loss, lr, grad norm, samples/s) and per evaluation
(held-out pseudo-tasks, K-step denoising with four samplers: translation error in cm and
rotation error in degrees per horizon step, grip accuracy; `baseline_stay` is the same for
"do not move, keep the grip", the score of an uninformed policy).

Files: <ckpt-dir>/ckpt_<phase*10^7+step>/ (sharded npz, every file <= 16 MiB measured on disk;
params float32, AdamW moments bfloat16: ~59 MB for IP-S), <ckpt-dir>/log.jsonl, and the shipped
weights (encoder + policy, bfloat16 by default: IP-S is one ~15 MB file; a larger set is split
into <stem>.partN.npz files, each < 16 MiB) at <weights-dir>/ip_s.npz, or --weights-out, or
<ckpt-dir>_weights.npz beside the folder.

A GPU window resumes from committed weights instead of a checkpoint:

    python -m radar_mjx.policy.train --ckpt-dir runs/w2 --weights-dir $OUT/weights \
        --init-weights policy/assets/ip_s.npz --time-budget-s 540 --steps 6000

(--init-weights: policy phase from those weights, no pretraining, fresh AdamW with
--init-warmup-steps of warm-up.) Every chunk's log line also says what the batch showed the
policy: valid points per live / demo cloud (cur_pts_mean/min/max, demo_pts_mean/min), the
fraction of tasks that fit the buffer (ok_frac) and of partial (hook) grip targets.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import checkpoint, config as ipconfig, demo_sources, demos, encoder
from radar_mjx.policy import meshes, model, optim, pseudo
from radar_mjx.policy.train_steps import (make_eval, make_policy_chunk, make_pretrain_chunk, overfit_batch,
                                          policy_hparams, pretrain_hparams, strip_batch)


@dataclasses.dataclass
class TrainConfig:
    ckpt_dir: str = "runs/policy"
    """Checkpoint folder; an existing checkpoint there is resumed."""
    time_budget_s: float = 540.0
    """Wall-clock budget of this call (s), compile included; stops with a checkpoint before it."""
    model: Literal["ip_s", "tiny"] = "ip_s"
    """Model size preset: ip_s (research note 9.1, 7.4M params) or tiny (CPU tests)."""
    compute_dtype: Literal["bfloat16", "float32"] = "bfloat16"
    """Matmul dtype (master weights, LayerNorm, softmax and geometry stay float32)."""
    seed: int = 0
    """Seed of parameter init and of the data stream."""
    # --- data ---
    mesh_bank: str = ""
    """Mesh-bank npz (default: policy/assets/mesh_bank.npz, built and saved if missing)."""
    bank_meshes: int = 512
    """Meshes in a newly built bank."""
    tasks_per_step: int = 64
    """Pseudo-tasks per step; the batch is tasks_per_step * samples_per_task samples."""
    samples_per_task: int = 4
    """Live samples per task (the context is encoded once for them)."""
    t_max: int = 256
    """Pseudo-demo trajectory buffer (steps)."""
    grip_hold_steps: int = 1
    """Steps a pseudo-demo grip toggle holds still (1: the executor settles the fingers at run
    time, pseudo.PseudoConfig.grip_hold_steps)."""
    valid_points_lo: int = 48
    """Fewest valid points per training cloud (a random budget per cloud, see pseudo.py)."""
    valid_points_hi: int = 320
    """Most valid points per training cloud."""
    real_demos: str = ""
    """Optional real demos mixed into every batch: a demo-set npz (policy/demos.py), an
    affordance-library folder, or a run folder of factory episodes (one demo per subtask); several
    comma-separated (task ids kept apart: build one npz with benchmarks/policy_taskdata.py
    --from-runs to share them)."""
    real_frac: float = 0.0
    """Fraction of each batch's tasks drawn from --real-demos."""
    heldout_demos: str = ""
    """Optional held-out real demos (same kinds of source as --real-demos, e.g. factory episodes of
    other seeds): every evaluation also scores --eval-tasks of them (`eval_real` in the log), the
    context drawn from other held-out demos of the same skill and object kinds."""
    # --- encoder pretraining ---
    pretrain_steps: int = 4000
    """Occupancy pretraining steps (0 skips pretraining: the encoder stays random and frozen)."""
    pretrain_batch: int = 64
    """Scenes per pretraining step."""
    pretrain_queries: int = 1024
    """Occupancy queries per scene."""
    pretrain_lr: float = 1e-3
    """Pretraining peak learning rate (cosine to pretrain_lr_final)."""
    pretrain_lr_final: float = 1e-4
    # --- policy ---
    steps: int = 12000
    """Policy steps in total (the cosine schedule ends here)."""
    lr: float = 1e-4
    """Peak learning rate after warm-up."""
    lr_final: float = 1e-5
    """Learning rate at the end of the cosine."""
    warmup_steps: int = 500
    weight_decay: float = 1e-2
    clip_norm: float = 1.0
    steps_per_call: int = 25
    """Steps per jitted chunk (one host round trip, one time check)."""
    # --- bookkeeping ---
    ckpt_every_s: float = 240.0
    """Also checkpoint at least this often (s)."""
    eval_every: int = 4000
    """Held-out evaluation every this many policy steps, and at the end of every call that trained
    (done or stopped by the budget), so the shipped weights' meta holds their own evaluation."""
    eval_tasks: int = 32
    """Held-out pseudo-tasks per evaluation (times samples_per_task samples); 0 turns evaluation off."""
    denoise_steps: int = 4
    """K for evaluation."""
    moments_dtype: Literal["bfloat16", "float32"] = "bfloat16"
    """Storage dtype of the AdamW moments in checkpoints (bfloat16: a 7.4M-param checkpoint is ~59 MB)."""
    keep_checkpoints: int = 1
    """Checkpoints kept in --ckpt-dir (writes are atomic, so one is safe)."""
    weights_out: str = ""
    """Shipped-weight file written at every stop (default: <ckpt-dir>_weights.npz, beside the folder)."""
    weights_dir: str = ""
    """Folder for the shipped weights (<weights-dir>/ip_s.npz [+ .partN.npz]); overrides --weights-out."""
    weights_dtype: Literal["bfloat16", "float32"] = "bfloat16"
    """Dtype of the shipped weights (bfloat16: IP-S is one ~15 MB file, under the 16 MiB return limit)."""
    init_weights: str = ""
    """Start the policy phase from these shipped weights (encoder + policy) with a fresh AdamW and
    --init-warmup-steps of warm-up, instead of from scratch (no encoder pretraining). Ignored when
    --ckpt-dir already holds a checkpoint: that one resumes."""
    init_warmup_steps: int = 100
    """Warm-up steps of the fresh AdamW after --init-weights."""
    compile_cache_dir: str = ""
    """Persistent JAX compilation cache folder (empty: off)."""
    compile_reserve_s: float = 180.0
    """A phase (or the evaluation) is not started with less time left than this: its first chunk
    compiles (~1.5-3 min on an H100 without a cache hit)."""
    overfit_one_batch: bool = False
    """Debugging: train on one fixed batch of data (fresh diffusion steps k and noise every step)
    and evaluate on that same batch (train_steps.overfit_batch), not on the held-out tasks."""

    def validate(self) -> None:
        if self.time_budget_s <= 0:
            raise ValueError(f"--time-budget-s must be > 0, got {self.time_budget_s}")
        if not 0.0 <= self.real_frac <= 1.0:
            raise ValueError(f"--real-frac must be in [0, 1], got {self.real_frac}")
        if self.real_frac > 0 and not self.real_demos:
            raise ValueError("--real-frac > 0 needs --real-demos PATH")
        if self.init_weights and not Path(self.init_weights).is_file():
            raise ValueError(f"--init-weights {self.init_weights}: no such file")
        if self.tasks_per_step < 1 or self.samples_per_task < 1 or self.steps_per_call < 1:
            raise ValueError("--tasks-per-step, --samples-per-task and --steps-per-call must be >= 1")

    def model_config(self) -> ipconfig.IPConfig:
        base = ipconfig.tiny() if self.model == "tiny" else ipconfig.IPConfig()
        return dataclasses.replace(base, compute_dtype=self.compute_dtype)

    def pseudo_config(self) -> pseudo.PseudoConfig:
        return pseudo.PseudoConfig(samples_per_task=self.samples_per_task, t_max=self.t_max,
                                   grip_hold_steps=self.grip_hold_steps, valid_points_lo=self.valid_points_lo,
                                   valid_points_hi=self.valid_points_hi)


# ----------------------------------------------------------------------------------------------
# The resumable loop (host)
# ----------------------------------------------------------------------------------------------


def _init_state(tc: TrainConfig, cfg: ipconfig.IPConfig) -> dict:
    k_model, k_dec, k_run = jax.random.split(jax.random.PRNGKey(tc.seed), 3)
    params = model.init(k_model, cfg)
    dec = encoder.decoder_init(k_dec, cfg)
    p_init, _ = optim.adamw(1.0)
    if tc.init_weights:   # committed weights: policy phase, fresh AdamW (short warm-up via hparams)
        loaded, cfg_d, _ = checkpoint.load_weights(tc.init_weights)
        mine = checkpoint.config_to_dict(cfg)
        diff = sorted(k for k in mine if k != "compute_dtype" and k in cfg_d
                      and (list(cfg_d[k]) if isinstance(cfg_d[k], (list, tuple)) else cfg_d[k])
                      != (list(mine[k]) if isinstance(mine[k], (list, tuple)) else mine[k]))
        if diff:
            raise ValueError(f"--init-weights {tc.init_weights} has another model config (differs in {diff})")
        want = jax.tree.structure(params)
        if jax.tree.structure(loaded) != want:
            raise ValueError(f"--init-weights {tc.init_weights}: parameter tree differs from the model's")
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), loaded)
        return {"phase": 1, "step": 0, "key": k_run, "params": params, "opt": p_init(params["policy"])}
    phase = 0 if tc.pretrain_steps > 0 else 1
    ed = {"encoder": params["encoder"], "decoder": dec}
    opt = p_init(ed) if phase == 0 else p_init(params["policy"])
    return {"phase": phase, "step": 0, "key": k_run, "params": {**params, "decoder": dec}, "opt": opt}


def _to_device(tree):
    return jax.tree.map(jnp.asarray, tree)


def _save(tc: TrainConfig, state: dict, cfg, extra: dict) -> Path:
    meta = {"phase": int(state["phase"]), "model_config": checkpoint.config_to_dict(cfg),
            "train_config": dataclasses.asdict(tc), **extra}
    gstep = int(state["phase"]) * 10 ** 7 + int(state["step"])  # folder order: phase, then step
    cast = {"opt/mu": tc.moments_dtype, "opt/nu": tc.moments_dtype}
    tree = {"step": np.int64(state["step"]), "phase": np.int64(state["phase"]), "key": state["key"],
            "params": state["params"], "opt": state["opt"]}
    return checkpoint.save(tc.ckpt_dir, tree, step=gstep, meta=meta, cast=cast, keep=tc.keep_checkpoints)


def _load(path: Path) -> dict:
    tree, _, _ = checkpoint.load(path)
    opt = tree["opt"]
    opt = {"count": jnp.asarray(opt["count"]), "mu": jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), opt["mu"]),
           "nu": jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), opt["nu"])}
    return {"phase": int(tree["phase"]), "step": int(tree["step"]), "key": jnp.asarray(tree["key"]),
            "params": _to_device(tree["params"]), "opt": opt}


def _weights_path(tc: TrainConfig) -> Path:
    if tc.weights_dir:
        return Path(tc.weights_dir) / "ip_s.npz"
    if tc.weights_out:
        return Path(tc.weights_out)
    d = Path(tc.ckpt_dir)
    return d.parent / f"{d.name}_weights.npz"


def train(tc: TrainConfig) -> dict:
    """Run (or resume) training within tc.time_budget_s; returns a JSON-able summary dict."""
    t0 = time.time()
    deadline = t0 + tc.time_budget_s
    tc.validate()
    if tc.compile_cache_dir:
        jax.config.update("jax_compilation_cache_dir", tc.compile_cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    cfg = tc.model_config()
    pcfg = tc.pseudo_config()
    ckdir = Path(tc.ckpt_dir)
    ckdir.mkdir(parents=True, exist_ok=True)
    logf = open(ckdir / "log.jsonl", "a")

    def log(rec):
        rec = {"t": round(time.time() - t0, 2), **rec}
        logf.write(json.dumps(rec) + "\n")
        logf.flush()
        print(json.dumps(rec), file=sys.stderr, flush=True)

    bank_np = meshes.get(tc.mesh_bank or None, n_meshes=tc.bank_meshes)
    bank = pseudo.bank_to_device(bank_np)
    bank_q = {"queries": jnp.asarray(bank_np["queries"], jnp.float32), "occ": jnp.asarray(bank_np["occ"])}
    n_real = int(round(tc.real_frac * tc.tasks_per_step)) if tc.real_demos else 0
    real = demos.to_device(demo_sources.load_sources(tc.real_demos, cfg, t_max=tc.t_max)) if n_real else {}
    heldout = demos.to_device(demo_sources.load_sources(tc.heldout_demos, cfg, t_max=tc.t_max)) if tc.heldout_demos else {}

    last = checkpoint.latest(ckdir)
    saved_eval: dict = {}
    if last:
        with open(last / "manifest.json") as f:
            saved_meta = json.load(f)["meta"]
        saved = saved_meta.get("model_config", {})
        saved_eval = {k: saved_meta[k] for k in ("eval", "eval_step") if k in saved_meta}
        mine = checkpoint.config_to_dict(cfg)
        diff = sorted(k for k in mine if k != "compute_dtype" and k in saved
                      and (list(saved[k]) if isinstance(saved[k], (list, tuple)) else saved[k])
                      != (list(mine[k]) if isinstance(mine[k], (list, tuple)) else mine[k]))
        if diff:
            raise ValueError(f"--ckpt-dir {ckdir} holds a run with another model config (differs in {diff}); "
                             "use the same --model or a new --ckpt-dir")
    state = _load(last) if last else _init_state(tc, cfg)
    step0 = (int(state["phase"]), int(state["step"]))
    if state["phase"] == 2 and state["step"] < tc.steps:  # a finished run asked for more steps
        state["phase"] = 1
    log({"event": "start", "resumed_from": str(last) if last else None, "phase": state["phase"],
         "step": state["step"], "device": str(jax.devices()[0]), "n_real_tasks": n_real})
    last_ckpt_t = time.time()
    ckpt_cost = 10.0
    stop_reason = "budget"
    steps_per_s = None
    metrics: dict = {}
    eval_out: dict = {}
    eval_step = None
    samples_per_step = tc.tasks_per_step * tc.samples_per_task

    def time_left():
        return deadline - time.time()

    def checkpoint_now(extra=None):
        nonlocal last_ckpt_t, ckpt_cost
        t = time.time()
        path = _save(tc, state, cfg, extra or {})
        ckpt_cost = max(ckpt_cost, time.time() - t)
        last_ckpt_t = time.time()
        log({"event": "checkpoint", "path": str(path), "phase": state["phase"], "step": state["step"],
             "save_s": round(time.time() - t, 2)})
        return path

    # ---- phase 0: occupancy pretraining -----------------------------------------------------
    if state["phase"] == 0 and time_left() < tc.compile_reserve_s:
        stop_reason = "budget"
    elif state["phase"] == 0:
        chunk = make_pretrain_chunk(cfg, pcfg, tc)
        hp = pretrain_hparams(tc)
        chunk_s = None
        while state["step"] < tc.pretrain_steps:
            if chunk_s is not None and time_left() < chunk_s * 1.5 + ckpt_cost + 5:
                break
            t = time.time()
            ed = {"encoder": state["params"]["encoder"], "decoder": state["params"]["decoder"]}
            ed, state["opt"], state["key"], m = chunk(ed, state["opt"], state["key"], bank, bank_q, hp)
            m = jax.device_get(m)
            state["params"].update(ed)
            state["step"] += tc.steps_per_call
            chunk_s = time.time() - t
            metrics = {"loss": float(np.mean(m["loss"])), "lr": float(m["lr"][-1]),
                       "grad_norm": float(np.mean(m["grad_norm"]))}
            log({"event": "pretrain", "step": state["step"], **metrics, "chunk_s": round(chunk_s, 3)})
            if time.time() - last_ckpt_t > tc.ckpt_every_s:
                checkpoint_now()
        if state["step"] >= tc.pretrain_steps:
            p_init, _ = optim.adamw(1.0)
            state.update(phase=1, step=0, opt=p_init(state["params"]["policy"]))
            state["params"] = {k: v for k, v in state["params"].items() if k != "decoder"}  # not needed now
            log({"event": "pretrain_done", "occ_loss": metrics.get("loss")})
        checkpoint_now()

    # ---- phase 1: policy --------------------------------------------------------------------
    if state["phase"] == 1 and time_left() > tc.compile_reserve_s:
        chunk = make_policy_chunk(cfg, pcfg, tc, n_real)
        hp = policy_hparams(tc)
        evaluate = make_eval(cfg, tc.denoise_steps)
        eval_on = "overfit_batch" if tc.overfit_one_batch else "heldout"
        if tc.eval_tasks > 0 and tc.overfit_one_batch:   # the data it trains on: can the model fit it?
            eval_batch = overfit_batch(bank, real, cfg, pcfg, tc.tasks_per_step - n_real, n_real)
        elif tc.eval_tasks > 0:
            eval_batch = strip_batch(pseudo.sample_batch(jax.random.PRNGKey(10 ** 6 + tc.seed), bank, tc.eval_tasks,
                                                    cfg, pcfg))
        if tc.eval_tasks > 0 and heldout:
            real_batch = strip_batch(demos.sample_batch(jax.random.PRNGKey(3 * 10 ** 6 + tc.seed), heldout,
                                                        tc.eval_tasks, cfg, samples_per_task=tc.samples_per_task))
        eval_key = jax.random.PRNGKey(2 * 10 ** 6 + tc.seed)
        eval_s = tc.compile_reserve_s / 2 if tc.eval_tasks > 0 else 0.0  # until measured (incl. compile)

        def run_eval():
            nonlocal eval_out, eval_s, last_eval, eval_step
            last_eval = state["step"]
            if tc.eval_tasks <= 0:
                return
            t = time.time()
            params = {"encoder": state["params"]["encoder"], "policy": state["params"]["policy"]}
            out = jax.device_get(evaluate(params, eval_batch, eval_key))
            eval_out = {n: {k: [round(float(x), 4) for x in v] for k, v in d.items()} for n, d in out.items()}
            if heldout:
                out = jax.device_get(evaluate(params, real_batch, eval_key))
                eval_out["real_heldout"] = {n: {k: [round(float(x), 4) for x in v] for k, v in d.items()}
                                            for n, d in out.items()}
            eval_s = time.time() - t
            eval_step = state["step"]
            log({"event": "eval", "step": state["step"], "on": eval_on, "eval_s": round(eval_s, 2), **eval_out})

        chunk_s = None
        last_eval = state["step"]
        t_train = 0.0
        steps_run = 0
        while state["step"] < tc.steps:
            if chunk_s is not None and time_left() < chunk_s * 1.5 + ckpt_cost + eval_s + 10:
                break
            t = time.time()
            enc = state["params"]["encoder"]
            pp, state["opt"], state["key"], m = chunk(state["params"]["policy"], state["opt"], state["key"],
                                                       enc, bank, real, hp)
            m = jax.device_get(m)
            state["params"]["policy"] = pp
            state["step"] += tc.steps_per_call
            dt = time.time() - t
            if chunk_s is not None:  # the first chunk includes the compile
                t_train += dt
                steps_run += tc.steps_per_call
            chunk_s = dt
            red = lambda k: np.min if k.endswith("_min") else (np.max if k.endswith("_max") else np.mean)  # noqa: E731
            metrics = {k: float(red(k)(v)) for k, v in m.items()}
            metrics.update(lr=float(m["lr"][-1]), loss_first=float(m["loss"][0]), loss_last=float(m["loss"][-1]))
            sps = samples_per_step * steps_run / t_train if t_train > 0 else None
            steps_per_s = round(steps_run / t_train, 3) if t_train > 0 else None
            log({"event": "train", "step": state["step"], **{k: float(f"{v:.5g}") for k, v in metrics.items()},
                 "chunk_s": round(dt, 3), "samples_per_s": round(sps, 1) if sps else None})
            if not np.isfinite(metrics["loss"]):
                stop_reason = "nan"
                break
            if state["step"] - last_eval >= tc.eval_every:
                run_eval()
            if time.time() - last_ckpt_t > tc.ckpt_every_s:
                checkpoint_now()
        if stop_reason != "nan":
            if state["step"] >= tc.steps:
                state["phase"] = 2
                stop_reason = "done"
            if last_eval != state["step"]:   # done or stopped by the budget: the weights it ships get evaluated
                run_eval()
            checkpoint_now({"eval": eval_out, "eval_step": eval_step} if eval_step is not None else {})
    elif state["phase"] == 2:
        stop_reason = "done"

    if eval_step is None and saved_eval.get("eval_step") == int(state["step"]):   # nothing trained since
        eval_out, eval_step = saved_eval["eval"], saved_eval["eval_step"]
    weights, weight_bytes = None, {}
    if state["phase"] >= 1:
        params = {"encoder": state["params"]["encoder"], "policy": state["params"]["policy"]}
        meta = {"policy_steps": int(state["step"] if state["phase"] == 1 else tc.steps),
                "samples_seen": int((state["step"] if state["phase"] == 1 else tc.steps) * samples_per_step),
                "device": str(jax.devices()[0]), "eval": eval_out, "eval_step": eval_step,
                "eval_on": "overfit_batch" if tc.overfit_one_batch else "heldout", "train_config": dataclasses.asdict(tc)}
        meta["init_weights"] = tc.init_weights or None
        wpath = checkpoint.save_weights(_weights_path(tc), params, cfg, meta, dtype=tc.weights_dtype)
        weights = str(wpath)
        weight_bytes = {f.name: f.stat().st_size for f in checkpoint.weight_files(wpath)}
    steps_this_call = int(state["step"]) - (step0[1] if step0[0] == int(state["phase"]) or step0[0] == 1 else 0)
    summary = {"done": state["phase"] == 2, "phase": state["phase"], "step": state["step"],
               "stop": stop_reason, "wall_s": round(time.time() - t0, 1), "steps_per_s": steps_per_s,
               "samples_per_s": round(steps_per_s * samples_per_step, 1) if steps_per_s else None, "metrics": metrics,
               "eval": eval_out, "eval_step": eval_step, "checkpoint": str(checkpoint.latest(ckdir)), "weights": weights,
               "weight_files_bytes": weight_bytes, "steps_this_call": steps_this_call,
               "samples": int((state["step"] if state["phase"] == 1 else tc.steps) * samples_per_step),
               "init_weights": tc.init_weights or None,
               "checkpoint_files_bytes": checkpoint.files_size(checkpoint.latest(ckdir)) if checkpoint.latest(ckdir) else {}}
    log({"event": "end", **summary})
    logf.close()
    return summary


def main(argv: list[str] | None = None) -> int:
    import tyro

    tc = tyro.cli(TrainConfig, args=argv, description=__doc__)
    try:
        tc.validate()
    except ValueError as e:
        print(f"train: {e}", file=sys.stderr)
        return 2
    summary = train(tc)
    print(json.dumps(summary))
    return 0 if summary["stop"] != "nan" else 1


if __name__ == "__main__":
    sys.exit(main())
