"""Probe the policy's training data and trained weights on the CPU (issue 22 findings 1, 3, 4).

    python benchmarks/policy_probe.py --parts data                         # generator only, no weights
    python benchmarks/policy_probe.py --weights ../shared/policy_runs/2026-12-22/ip_s.npz --parts heldout,done

Parts:
  data     the generator as the trainer uses it (PseudoConfig defaults, --grip-hold-steps):
           the fraction of live samples at a grip hold (the EE does not move to the next step),
           the same for the real task data (--real-demos, waits at grip toggles after
           `demo_sources.load_source`) and for the trainer's mix (--real-frac), and the first move of
           every demo (start pose -> first waypoint): mean rotation (deg) and the fraction over
           90 deg, over all tasks and over the template tasks.
  heldout  the trainer's held-out evaluation (its seed, 32 tasks x 4 samples, the trainer's
           PseudoConfig) for the four samplers of diffusion.SAMPLERS: cm / deg at horizon
           steps 1 and 8 and grip accuracy.
  done     the executor's stillness rule (every target within 5 mm / 2 deg, grip unchanged) on
           held-out samples, and on the sample one chunk (H steps) later on the same live demo
           (no recovery or grip-flip augmentation): its firing rate per sample kind - hold
           (truth still over the horizon / moving within it), moving, end of the demo - for one
           still chunk (the old one-shot rule) and for two consecutive still chunks.

Writes JSON (default benchmarks/results/policy_probe.json) after every part.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import environment, write_json  # noqa: E402

PARTS = ("data", "heldout", "done")


def _pcfg(args, **kw):
    from radar_mjx.policy import pseudo

    over = {} if args.grip_hold_steps is None else {"grip_hold_steps": args.grip_hold_steps}
    return pseudo.PseudoConfig(**{**over, **kw})


def data_part(args, bank, cfg) -> dict:
    import jax
    import numpy as np

    from radar_mjx.policy import demo_sources, demos, pseudo

    pcfg = _pcfg(args)
    gen = jax.jit(lambda k: pseudo.sample_batch(k, bank, 64, cfg, pcfg))
    hold, first, kind, ok = [], [], [], []
    for i in range(args.data_batches):
        b = jax.device_get(gen(jax.random.PRNGKey(7000 + i)))
        hold.append(b["hold"][b["ok"]])
        first.append(b["first_rot"])
        kind.append(np.repeat(b["kind"][:, None], b["first_rot"].shape[1], 1))
        ok.append(b["ok"])
    hold, first, kind = np.concatenate(hold).ravel(), np.rad2deg(np.concatenate(first)), np.concatenate(kind)
    out = {"pseudo_config": dataclasses.asdict(pcfg), "tasks": 64 * args.data_batches,
           "ok_frac": round(float(np.concatenate(ok).mean()), 4),
           "hold_frac_pseudo": round(float(hold.mean()), 4)}
    tpl = kind < 5
    for name, m in (("all", np.ones_like(tpl)), ("templates", tpl)):
        out[f"first_move_{name}"] = {"mean_deg": round(float(first[m].mean()), 2),
                                     "frac_over_90": round(float((first[m] > 90).mean()), 4), "n": int(m.sum())}
    if args.real_demos:
        real = demo_sources.load_source(args.real_demos, cfg)
        m = demos.hold_mask(real)
        L = real["length"]
        # demos.sample_batch draws a demo, then a step, uniformly: the mean of per-demo fractions
        out["hold_frac_real"] = round(float(np.mean([m[d, :L[d]].mean() for d in range(len(L))])), 4)
        out["real_steps_mean"] = round(float(L.mean()), 1)
        out["hold_frac_mix"] = round((1 - args.real_frac) * out["hold_frac_pseudo"]
                                     + args.real_frac * out["hold_frac_real"], 4)
    return out


def heldout_part(args, bank, cfg, params) -> dict:
    import jax

    from radar_mjx.policy import diffusion, pseudo, train_steps

    pcfg = _pcfg(args)
    batch = train_steps.strip_batch(pseudo.sample_batch(jax.random.PRNGKey(10 ** 6), bank, 32, cfg, pcfg))
    ev = train_steps.make_eval(cfg, 4, tuple(diffusion.SAMPLERS))
    out = jax.device_get(ev(params, batch, jax.random.PRNGKey(2 * 10 ** 6)))
    return {n: {"trans_cm_1_8": [round(float(d["trans_cm"][0]), 3), round(float(d["trans_cm"][-1]), 3)],
                "rot_deg_1_8": [round(float(d["rot_deg"][0]), 3), round(float(d["rot_deg"][-1]), 3)],
                "grip_acc_8": round(float(d["grip_acc"][-1]), 4),
                "grip_acc_mean": round(float(d["grip_acc"].mean()), 4)} for n, d in out.items()}


def done_part(args, bank, cfg, params) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from radar_mjx.policy import diffusion, geometry as geo, model, pseudo, train_steps

    pcfg = _pcfg(args, p_recover=0.0, p_flip=0.0)
    H = cfg.horizon
    key = jax.random.PRNGKey(10 ** 6 + 17)
    n_tasks = args.done_tasks
    b0 = pseudo.sample_batch(key, bank, n_tasks, cfg, pcfg)
    b1 = pseudo.sample_batch(key, bank, n_tasks, cfg, pcfg, steps=b0["t"] + H)
    mode, spacing = diffusion.SAMPLERS[args.sampler]

    @jax.jit
    def still(batch, key):
        def task(tb, key):
            ctx = model.encode_context(params, tb["demo"], cfg)

            def one(cur, key):
                st = model.encode_current(params, ctx, cur, cfg)
                T, g = model.sample_actions(params, st, key, cfg, num_steps=4, mode=mode, spacing=spacing)
                s = (jnp.max(jnp.linalg.norm(T[:, :3, 3], axis=-1)) < 0.005) & (
                    jnp.max(geo.rot_angle(T[:, :3, :3])) < jnp.deg2rad(2.0))
                return s & jnp.all(jnp.abs(g - cur["g"]) < 0.25)

            return jax.vmap(one)(tb["cur"], jax.random.split(key, tb["T_gt"].shape[0]))

        return jax.vmap(task)(batch, jax.random.split(key, batch["T_gt"].shape[0]))

    s0 = np.asarray(still(train_steps.strip_batch(b0), jax.random.PRNGKey(1)))
    s1 = np.asarray(still(train_steps.strip_batch(b1), jax.random.PRNGKey(2)))
    b0 = jax.device_get(b0)
    T = b0["T_gt"]
    moves = (np.linalg.norm(T[..., :3, 3], axis=-1).max(-1) > 1e-4) | (
        np.asarray(geo.rot_angle(jnp.asarray(T[..., :3, :3]))).max(-1) > 1e-3) | (
        np.abs(b0["g_gt"] - b0["cur"]["g"][..., None]).max(-1) > 0.25)
    ok = np.broadcast_to(b0["ok"][:, None], moves.shape)
    kinds = {"hold_truth_still": b0["hold"] & ~moves, "hold_truth_moving": b0["hold"] & moves,
             "moving": ~b0["hold"] & moves, "end": ~b0["hold"] & ~moves}
    out = {"sampler": args.sampler, "tasks": n_tasks, "samples": int(ok.sum())}
    for name, m in kinds.items():
        m = m & ok
        n = int(m.sum())
        out[name] = {"n": n, "frac_of_samples": round(n / max(int(ok.sum()), 1), 4),
                     "fires_1_chunk": round(float(s0[m].mean()), 4) if n else None,
                     "fires_2_chunks": round(float((s0 & s1)[m].mean()), 4) if n else None}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=None, help="weights npz (needed by heldout and done)")
    ap.add_argument("--parts", default="data", help=f"comma-separated subset of {PARTS}")
    ap.add_argument("--grip-hold-steps", type=int, default=None, help="PseudoConfig.grip_hold_steps (default: its own)")
    ap.add_argument("--real-demos", default="policy/assets/taskdata.npz", help="real demo set for the data part ('' skips)")
    ap.add_argument("--real-frac", type=float, default=0.25, help="the trainer's --real-frac, for the mixed hold fraction")
    ap.add_argument("--data-batches", type=int, default=8, help="batches of 64 pseudo-tasks for the data part")
    ap.add_argument("--done-tasks", type=int, default=64, help="held-out tasks (x 4 samples) for the done part")
    ap.add_argument("--sampler", default="ddim_leading", help="sampler of the done part (diffusion.SAMPLERS)")
    ap.add_argument("--out", default="benchmarks/results/policy_probe.json")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        ap.error(f"--parts: unknown {bad}; choose from {PARTS}")
    if ("heldout" in parts or "done" in parts) and not (args.weights and Path(args.weights).is_file()):
        ap.error(f"--parts heldout/done need --weights FILE (got {args.weights!r})")

    import jax

    from radar_mjx.policy import checkpoint, diffusion, meshes, pseudo
    from radar_mjx.policy.config import IPConfig

    if args.sampler not in diffusion.SAMPLERS:
        ap.error(f"--sampler: unknown {args.sampler!r}; choose from {list(diffusion.SAMPLERS)}")
    bank = pseudo.bank_to_device(meshes.get(None))
    result = {"benchmark": "policy_probe", **environment(), "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
              "argv": sys.argv[1:] if argv is None else list(argv)}
    cfg, params = IPConfig(), None
    if args.weights:
        params, cfg_d, meta = checkpoint.load_weights(args.weights)
        cfg = checkpoint.config_from_dict(IPConfig, {**cfg_d, "compute_dtype": "float32"})
        params = jax.tree.map(lambda x: jax.numpy.asarray(x, jax.numpy.float32), params)
        result["weights"] = {"path": args.weights, **{k: meta.get(k) for k in ("policy_steps", "samples_seen")}}
    for part in parts:
        t = time.perf_counter()
        if part == "data":
            result["data"] = data_part(args, bank, cfg)
        elif part == "heldout":
            result["heldout"] = heldout_part(args, bank, cfg, params)
        else:
            result["done"] = done_part(args, bank, cfg, params)
        result[part]["wall_s"] = round(time.perf_counter() - t, 1)
        print(part, result[part], flush=True)
        write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
