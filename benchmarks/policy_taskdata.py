"""Task data for fine-tuning the policy: expert episodes of our own scenes, forward and LIFO reverse.

    python benchmarks/policy_taskdata.py --out policy/assets/taskdata.npz --worlds 6 --seed 200

For every skill variant of the affordance library's sources (`radar_mjx.library_record.SOURCES`:
pick_place into / out of the container and the tray, push and its reverse, stacking and
unstacking, opening and closing the box lid), the scripted experts run on `--worlds` seeded
worlds on the cpu engine (`envs.runner.run_experts`, seeds other than the library's 100); each
successful subtask is cut out as an Episode exactly as the library recorder does (EE pose, grip
command, body poses, the segmented cloud every 10 recorded steps and at every waypoint, rendered
by `envs.observation`, the code the factory observes with), then converted by
`policy.demos.from_episodes`: re-spaced to <= 1 cm / 3 deg steps with interpolated steps added,
grip continuous (the hook grip 0.2 -> -0.6), each step's cloud moved to that step with its
bodies. Stored compactly: `--store-points` points per step (float16, zero padding compressed
away), the demo-set layout of `policy/demos.py`; `train.py --real-demos FILE --real-frac 0.25`
mixes it with pseudo-demos (clouds padded to the model's P with invalid slots on load).

Prints one JSON line: demos per variant, steps, file size.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="policy/assets/taskdata.npz")
    ap.add_argument("--worlds", type=int, default=6, help="expert worlds per source task")
    ap.add_argument("--seed", type=int, default=200)
    ap.add_argument("--store-points", type=int, default=128, help="cloud points stored per step")
    ap.add_argument("--t-max", type=int, default=256)
    ap.add_argument("--tasks", default="", help="comma-separated source task ids (default: all)")
    ap.add_argument("--merge", nargs="+", default=None, metavar="NPZ",
                    help="instead of running experts: concatenate these demo sets into --out "
                         "(task ids offset per file; runs can be split into short ones this way)")
    ap.add_argument("--from-runs", nargs="+", default=None, metavar="RUN",
                    help="instead of running experts: the stored, ground-truth episodes of these factory run "
                         "folders, one demo per subtask (policy/subtasks.py), merged with any --merge sets")
    ap.add_argument("--with-library", default="", metavar="DIR",
                    help="with --from-runs: also this affordance library's demos, in the same task ids (the "
                         "factory's context demos beside its live episodes), e.g. datasets/library")
    args = ap.parse_args(argv)
    if args.worlds < 1 or args.store_points < 8:
        print("policy_taskdata: --worlds must be >= 1 and --store-points >= 8", file=sys.stderr)
        return 2
    from radar_mjx.policy import config, demo_sources, demos

    # The stored cloud size; the model pads to its own P on load (demos.fit_points).
    cfg = dataclasses.replace(config.IPConfig(), n_points=args.store_points, sa1_centroids=min(64, args.store_points),
                              scene_nodes=min(16, args.store_points))
    if args.merge or args.from_runs:
        sets = [demos.load(f) for f in args.merge or []]
        skipped = 0
        if args.from_runs:   # one conversion: demos of one skill and object kinds share a task id across runs
            eps = [d for r in args.from_runs for d in demo_sources.source_episodes(r)]
            if args.with_library:
                eps = demo_sources.source_episodes(args.with_library) + eps
            ds = demos.from_episodes(eps, cfg, t_max=args.t_max, seed=args.seed, skip_long=True)
            skipped = ds.pop("skipped_long")
            sets.append(ds)
        merged = demo_sources.merge(sets)
        merged["points"] = merged["points"].astype(np.float16)
        demos.save(args.out, merged)
        tasks = int(merged["task"].max()) + 1
        print(json.dumps({"out": args.out, "bytes": os.path.getsize(args.out), "demos": int(len(merged["length"])),
                          "tasks": tasks, "demos_per_task": np.bincount(merged["task"], minlength=tasks).tolist(),
                          "steps_min": int(merged["length"].min()), "steps_max": int(merged["length"].max()),
                          "steps_mean": round(float(merged["length"].mean()), 1), "skipped_long": skipped}))
        return 0

    from radar_mjx import library_record as lr

    t0 = time.time()
    want = set(args.tasks.split(",")) if args.tasks else None
    rcfg = lr.RecordConfig(root="", demos_per_variant=args.worlds, seed=args.seed)
    eps, counts = [], {}
    sources = [src for src in lr.SOURCES if not want or src[0] in want]
    for tid, plan_name, si in sources:
        counts[f"{tid}/{plan_name}{si}"] = 0
    log = lambda msg: print(msg, file=sys.stderr, flush=True)   # noqa: E731
    for tid, plan_name, si, _, ep in lr.expert_subtask_demos(rcfg, sources, log=log):
        eps.append(ep)
        counts[f"{tid}/{plan_name}{si}"] += 1
    if not eps:
        print("policy_taskdata: no successful expert subtask", file=sys.stderr)
        return 1
    ds = demos.from_episodes(eps, cfg, t_max=args.t_max, seed=args.seed)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    demos.save(args.out, ds)
    steps = ds["length"]
    g = ds["grips"]
    out = {"out": args.out, "bytes": os.path.getsize(args.out), "demos": len(eps), "per_variant": counts,
           "steps_min": int(steps.min()), "steps_max": int(steps.max()), "steps_mean": round(float(steps.mean()), 1),
           "tasks": int(ds["task"].max()) + 1, "store_points": args.store_points,
           "partial_grip_steps": int(np.sum((g > -0.9) & (g < 0))), "wall_s": round(time.time() - t0, 1)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
