"""Evaluate trained IP-S weights: held-out pseudo-task errors, closed-loop task success beside the
retargeting executor, and inference throughput.

    python benchmarks/policy_eval.py                                  # shipped weights, all parts
    python benchmarks/policy_eval.py --weights runs/policy_weights.npz --parts heldout,closed_loop \\
        --tasks push_block,stack_block --rollouts 100

Parts:
  heldout      held-out pseudo-tasks (seeded, never trained on): translation cm and rotation deg
               per horizon step and grip accuracy, for the samplers of train_steps.EVAL_SAMPLERS
               (the default diffusion.DEFAULT_SAMPLER first) and the "stay still"
               baseline (train_steps.make_eval, the same numbers the trainer logs).
  closed_loop  each task's forward chain on --rollouts seeded worlds (cpu engine), then its LIFO
               reverse from where the forward left each world (--no-reverse skips it), the policy
               given cfg.n_demos library demos of each subtask's skill as context; with
               --compare-retarget the retargeting executor runs on the same seeds beside it.
               Reverse success is over the worlds whose forward succeeded.
  throughput   world-calls/s at --worlds, float32 and bfloat16 (benchmarks/policy_throughput.py).

Weights must exist: this script never evaluates a random initialisation as if it were trained
(exit code 2 names the missing file; train with `radar-mjx train-policy`). Writes JSON (default
benchmarks/results/policy_eval.json) after every row.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import environment, write_json  # noqa: E402

PARTS = ("heldout", "closed_loop", "throughput")


def heldout(params, cfg, *, tasks: int, samples: int, seed: int, num_steps: int) -> dict:
    import jax

    from radar_mjx.policy import meshes, pseudo, train_steps

    bank = pseudo.bank_to_device(meshes.get(None))
    pcfg = pseudo.PseudoConfig(samples_per_task=samples)
    batch = train_steps.strip_batch(pseudo.sample_batch(jax.random.PRNGKey(10 ** 6 + seed), bank, tasks, cfg, pcfg))
    out = jax.device_get(train_steps.make_eval(cfg, num_steps)(params, batch, jax.random.PRNGKey(2 * 10 ** 6 + seed)))
    return {n: {k: [round(float(x), 4) for x in v] for k, v in d.items()} for n, d in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=None, help="weights npz (default: the shipped policy/assets/ip_s.npz)")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of {PARTS}")
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--rollouts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-reverse", action="store_true", help="forward plans only")
    ap.add_argument("--compare-retarget", action="store_true", help="also run the retargeting executor, same seeds")
    ap.add_argument("--heldout-tasks", type=int, default=32)
    ap.add_argument("--num-steps", type=int, default=4, help="denoising steps K")
    ap.add_argument("--sampler", default=None,
                    help="closed-loop sampler, a name of policy.diffusion.SAMPLERS (default: DEFAULT_SAMPLER)")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 64, 1024, 4096], help="throughput world counts")
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--out", default="benchmarks/results/policy_eval.json")
    ap.add_argument("--resume", action="store_true",
                    help="keep the rows of an existing --out written for the same weights; skip the tasks it holds")
    ap.add_argument("--beside-weights", action="store_true",
                    help="also write the record to <weights>.eval.json, the evidence `--executor auto` reads")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        ap.error(f"--parts: unknown {bad}; choose from {PARTS}")
    if args.rollouts <= 0:
        ap.error("--rollouts must be positive")

    from radar_mjx.policy import checkpoint, diffusion, executor
    from radar_mjx.policy.config import IPConfig

    if args.sampler is not None and args.sampler not in diffusion.SAMPLERS:
        ap.error(f"--sampler: unknown {args.sampler!r}; choose from {list(diffusion.SAMPLERS)}")

    path = Path(args.weights) if args.weights else executor.DEFAULT_WEIGHTS
    if not path.exists():
        print(f"policy_eval: no weights at {path}; train them with `radar-mjx train-policy` (see policy/README.md) "
              "or pass --weights", file=sys.stderr)
        return 2
    params, cfg_d, meta = checkpoint.load_weights(path)
    cfg = checkpoint.config_from_dict(IPConfig, cfg_d)
    result = {"benchmark": "policy_eval", **environment(), "weights": str(path),
              "weights_meta": {k: meta.get(k) for k in ("policy_steps", "samples_seen", "device")},
              "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "seed": args.seed}
    if args.resume and Path(args.out).exists():
        old = json.loads(Path(args.out).read_text())
        if old.get("weights_meta") == result["weights_meta"] and old.get("seed") == args.seed:
            result = old
    write_json(args.out, result)

    if "heldout" in parts:
        result["heldout"] = heldout(params, cfg, tasks=args.heldout_tasks, samples=4, seed=args.seed,
                                    num_steps=args.num_steps)
        h = result["heldout"]
        print("held-out pseudo-tasks (mean over the horizon): " + ", ".join(
            f"{n}: {sum(d['trans_cm']) / len(d['trans_cm']):.2f} cm / {sum(d['rot_deg']) / len(d['rot_deg']):.2f} deg"
            f" / grip {sum(d['grip_acc']) / len(d['grip_acc']):.3f}" for n, d in h.items()), flush=True)
        write_json(args.out, result)

    if "closed_loop" in parts:
        from radar_mjx import evaluate
        from radar_mjx.datasets.library import Library
        from radar_mjx.envs import tasks as tasks_lib

        lib = Library.load()
        ids = tasks_lib.TASK_IDS if args.tasks == "all" else tuple(t.strip() for t in args.tasks.split(","))
        unknown = [t for t in ids if t not in tasks_lib.TASKS]
        if unknown:
            ap.error(f"--tasks: unknown {unknown}")
        mode, spacing = diffusion.SAMPLERS[args.sampler or diffusion.DEFAULT_SAMPLER]
        gnn = executor.GNNPolicy(params=params, cfg=cfg, num_steps=args.num_steps, mode=mode, spacing=spacing)
        result["closed_loop_sampler"] = args.sampler or diffusion.DEFAULT_SAMPLER
        rows = result.setdefault("closed_loop", [])
        rev = not args.no_reverse
        fmt = lambda x: "" if x is None else f"{x:.2f}"  # noqa: E731
        print(f"{'task':<18} {'gnn fwd':>8} {'gnn rev':>8} {'ret fwd':>8} {'ret rev':>8} {'wall s':>8}", flush=True)
        done = {r["task"] for r in rows if r.get("rollouts", args.rollouts) == args.rollouts}
        for tid in ids:
            if tid in done:
                continue
            t = tasks_lib.get_task(tid)
            r = evaluate.run_executor(t, worlds=args.rollouts, seed=args.seed, library=lib, policy=gnn, reverse=rev)
            row = {"task": tid, "rollouts": args.rollouts, "gnn": r.summary()}
            if args.compare_retarget:
                row["retarget"] = evaluate.run_executor(t, worlds=args.rollouts, seed=args.seed, library=lib,
                                                        reverse=rev).summary()
            rows.append(row)
            rt = row.get("retarget", {})
            print(f"{tid:<18} {fmt(row['gnn']['forward_success']):>8} {fmt(row['gnn'].get('reverse_success')):>8} "
                  f"{fmt(rt.get('forward_success')):>8} {fmt(rt.get('reverse_success')):>8} {r.wall_s:>8.1f}",
                  flush=True)
            write_json(args.out, result)

    if "throughput" in parts:
        import policy_throughput

        rows = result.setdefault("throughput", [])
        for dtype in ("float32", "bfloat16"):
            for W in args.worlds:
                try:
                    r = policy_throughput.bench(params, cfg, W, dtype, args.iters, args.num_steps)
                except Exception as e:  # out of memory at a large W: report and go on
                    r = {"worlds": W, "dtype": dtype, "error": f"{type(e).__name__}: {str(e)[:300]}"}
                rows.append(r)
                print(f"throughput W={W} {dtype}: {r.get('world_calls_per_s', r.get('error'))} world-calls/s", flush=True)
                write_json(args.out, result)
    print(f"wrote {args.out}")
    if args.beside_weights:
        from radar_mjx import executor_choice

        write_json(executor_choice.eval_record_path(path), result)
        print(f"wrote {executor_choice.eval_record_path(path)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
