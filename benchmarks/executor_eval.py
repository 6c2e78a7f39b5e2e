"""Retargeting-executor success per task from ONE library demo per subtask, and the masking ablation.

    python benchmarks/executor_eval.py --rollouts 100 --out benchmarks/results/executor_eval.json
    python benchmarks/executor_eval.py --rollouts 100 --no-mask --tasks container_cup,container_block,push_block
    python benchmarks/executor_eval.py --rollouts 100 --reverse --out benchmarks/results/executor_eval_reverse.json

For each task the forward skill chain runs on `rollouts` seeded worlds (cpu engine), each
subtask imitating the top-ranked library demo for its skill (same object kind, then same
destination kind). Masking on: the executor sees only the subtask's relevant objects.
Masking off: it sees the whole scene, distractors included (the paper's Table II ablation).
With --reverse each task's LIFO reverse runs after the forward, from wherever the forward left
each world, back to the plan-start poses (as the factory does); its success is over the worlds
whose forward succeeded (`reverse_success`; `reverse_success_all` counts every world).
Prints a markdown table and writes JSON (machine, versions, demos used).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from _common import environment, write_json


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--no-mask", action="store_true", help="masking ablation: whole-scene clouds")
    ap.add_argument("--both", action="store_true", help="run masking on, then off for the Table II tasks")
    ap.add_argument("--reverse", action="store_true", help="also run each task's LIFO reverse after the forward")
    ap.add_argument("--library", default=None, help="library folder (default: the shipped one)")
    ap.add_argument("--out", default="benchmarks/results/executor_eval.json")
    args = ap.parse_args()
    if args.rollouts <= 0:
        ap.error("--rollouts must be positive")

    from radar_mjx import evaluate
    from radar_mjx.datasets.library import Library
    from radar_mjx.envs import tasks

    lib = Library.load(args.library)
    if lib.errors:
        print("library errors:", *lib.errors, sep="\n  ", file=sys.stderr)
    ids = tasks.TASK_IDS if args.tasks == "all" else tuple(args.tasks.split(","))
    runs = [(t, not args.no_mask) for t in ids]
    if args.both:
        runs += [(t, False) for t in ("container_cup", "container_block", "push_block") if t in ids]
    rows = []
    out = {"benchmark": "executor_eval", "executor": "retarget", "rollouts": args.rollouts, "seed": args.seed,
           "reverse": args.reverse,
           "engine": "cpu", **environment(), "library_size": len(lib), "rows": rows}
    rev_cols = " reverse success | reverse per subtask |" if args.reverse else ""
    print(f"| task | masking | forward success | per subtask |{rev_cols} demo(s) | wall s |", flush=True)
    print("|---|---|---|---|" + "---|---|" * args.reverse + "---|---|", flush=True)
    t0 = time.perf_counter()
    for tid, mask in runs:
        r = evaluate.run_executor(tasks.get_task(tid), worlds=args.rollouts, seed=args.seed, mask=mask, library=lib,
                                  reverse=args.reverse)
        s = r.summary()
        rows.append(s)
        rev = ""
        if args.reverse:
            rs = s["reverse_success"]
            rev = f" {'-' if rs is None else f'{rs:.2f}'} | {s['reverse_subtask_success']} |"
        print(f"| {tid} | {'on' if mask else 'off'} | {s['forward_success']:.2f} | {s['subtask_success']} |{rev} "
              f"{', '.join(s['demos'])} | {s['wall_s']:.0f} |", flush=True)
        out["total_wall_s"] = round(time.perf_counter() - t0, 1)
        write_json(args.out, out)
    print(json.dumps({"out": args.out, "rows": len(rows), "total_wall_s": out.get("total_wall_s", 0)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
