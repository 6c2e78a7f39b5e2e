"""Scripted-expert success table: forward and LIFO-reverse success over seeded rollouts per task.

    python benchmarks/experts.py --rollouts 100 --engine cpu --out benchmarks/results/experts_cpu.json

Each task runs as one batch of `rollouts` worlds (world w of seed s always spawns the same
layout). Reverse success is counted over the worlds whose forward plan succeeded. Prints a
markdown table and writes JSON with the machine, versions and timings.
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
    ap.add_argument("--engine", default="cpu", choices=["cpu", "mjx"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", default="all", help="comma-separated task ids or 'all'")
    ap.add_argument("--out", default="benchmarks/results/experts.json")
    args = ap.parse_args()
    if args.rollouts <= 0:
        ap.error("--rollouts must be positive")

    from radar_mjx.envs import runner, tasks

    ids = tasks.TASK_IDS if args.tasks == "all" else tuple(args.tasks.split(","))
    rows = []
    out = {"benchmark": "experts", "rollouts": args.rollouts, "engine": args.engine, "seed": args.seed,
           **environment(), "tasks": rows}
    print("| task | forward | reverse (of fwd successes) | wall s |", flush=True)
    print("|---|---|---|---|", flush=True)
    t0 = time.perf_counter()
    for tid in ids:
        res = runner.run_experts(tasks.get_task(tid), worlds=args.rollouts, seed=args.seed, engine=args.engine)
        s = res.summary()
        s["forward_failures_by_subtask"] = (~res.forward_subtasks).sum(0).tolist()
        rows.append(s)
        print(f"| {tid} | {s['forward_success']:.2f} | {s['reverse_success']:.2f} ({s['reverse_attempts']}) "
              f"| {s['wall_s']:.1f} |", flush=True)
        out["total_wall_s"] = round(time.perf_counter() - t0, 1)
        write_json(args.out, out)
    print(json.dumps({"out": args.out, "total_wall_s": out["total_wall_s"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
