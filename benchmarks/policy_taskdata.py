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
    args = ap.parse_args(argv)
    if args.merge:
        from radar_mjx.policy import demos

        sets = [demos.load(f) for f in args.merge]
        Tn = max(d["points"].shape[1] for d in sets)
        P = max(d["points"].shape[2] for d in sets)
        out, off = {k: [] for k in demos.KEYS}, 0
        for d in sets:
            d = demos.fit_points(d, P)
            padT = Tn - d["points"].shape[1]
            if padT:
                d = dict(d, points=np.pad(d["points"], [(0, 0), (0, padT), (0, 0), (0, 0)]),
                         valid=np.pad(d["valid"], [(0, 0), (0, padT), (0, 0)]),
                         poses=np.concatenate([d["poses"], np.repeat(d["poses"][:, -1:], padT, 1)], 1),
                         grips=np.concatenate([d["grips"], np.repeat(d["grips"][:, -1:], padT, 1)], 1))
            for k in demos.KEYS:
                out[k].append(d[k] + off if k == "task" else d[k])
            off += int(d["task"].max()) + 1
        merged = {k: np.concatenate(v) for k, v in out.items()}
        merged["points"] = merged["points"].astype(np.float16)
        demos.save(args.out, merged)
        print(json.dumps({"out": args.out, "bytes": os.path.getsize(args.out), "demos": int(len(merged["length"])),
                          "tasks": off, "steps_min": int(merged["length"].min()),
                          "steps_max": int(merged["length"].max())}))
        return 0
    if args.worlds < 1 or args.store_points < 8:
        print("policy_taskdata: --worlds must be >= 1 and --store-points >= 8", file=sys.stderr)
        return 2

    from radar_mjx import library_record as lr
    from radar_mjx.policy import config, demos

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
    cfg = dataclasses.replace(config.IPConfig(), n_points=args.store_points, sa1_centroids=min(64, args.store_points),
                              scene_nodes=min(16, args.store_points))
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
