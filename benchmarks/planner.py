"""Planner throughput with the embedded scene-oracle: plan rounds and VQA rounds per second.

    python benchmarks/planner.py --worlds 64,1024 --out benchmarks/results/planner.json

Worlds are spread round-robin over the ten tasks (seeded spawn, states after mj_forward). A
*plan round* is what the factory sends when worlds need a plan: ground + propose + plan +
parse + validate (+ re-plan of refused worlds) for every world at once; a *VQA round* is
question + answer + decode for every world. Each is timed over repeated rounds after one
warm-up round, host side (the oracle runs on the CPU; no device work is involved). Rows are
given without noise and with 5% error rates (false positive, false negative, wrong object).
Prints a table, how a round's host time grows with the world count (each count's time per round over
the smallest count's), and writes JSON with the machine and versions.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

from _common import finish, int_list


def build_worlds(n: int, seed: int):
    """n (WorldState, VqaCheck) pairs over the ten tasks, round-robin."""
    import mujoco
    import numpy as np

    from radar_mjx.envs import predicates as P, scene, spawn, tasks
    from radar_mjx.planner import vqa_checks, world_states

    states, checks = [], []
    per = {tid: [w for w in range(n) if w % len(tasks.TASK_IDS) == i] for i, tid in enumerate(tasks.TASK_IDS)}
    for tid, worlds in per.items():
        if not worlds:
            continue
        t = tasks.get_task(tid)
        m, info, _ = scene.build_scene(t.objects)
        qpos, mpos, mquat = spawn.initial_state(t, info, spawn.sample_layouts(t, spawn.world_keys(seed, worlds)))
        d = mujoco.MjData(m)
        sd = []
        for i in range(len(worlds)):
            d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[i], mpos[i], mquat[i]
            mujoco.mj_forward(m, d)
            sd.append(d.sensordata.copy())
        ro = P.readout(info, np.stack(sd))
        rows = list(range(len(worlds)))
        states += world_states(info, ro, worlds, rows=rows)
        sub = t.forward[0]
        checks += vqa_checks(info, ro, ro, worlds, [tasks.subtask_text(t, sub)] * len(worlds), [(sub,)] * len(worlds),
                             rows=rows)
    return states, checks


def _version(pkg: str) -> str | None:
    try:
        return __import__(pkg).__version__
    except ImportError:
        return None


def time_rounds(fn, min_s: float, min_rounds: int) -> tuple[int, float]:
    fn()                                   # warm-up (eager JAX op caches, scene caches)
    n, t0 = 0, time.perf_counter()
    while n < min_rounds or time.perf_counter() - t0 < min_s:
        fn()
        n += 1
    return n, time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", default="64,1024", help="comma-separated world counts")
    ap.add_argument("--min-seconds", type=float, default=3.0, help="time each row for at least this long")
    ap.add_argument("--min-rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/planner.json")
    args = ap.parse_args()
    counts = int_list(ap, args.worlds, "--worlds")
    if any(c <= 0 for c in counts):
        ap.error("--worlds must be positive")

    import jax
    import mujoco
    import numpy as np

    from radar_mjx.envs.tasks import SKILLS
    from radar_mjx.planner import Planner

    library = {s: [f"{s}-{i}" for i in range(3)] for s in SKILLS}
    rows = []
    print("| worlds | noise | plan rounds/s | plan worlds/s | VQA rounds/s | VQA worlds/s | plan ok | requests/round "
          "(ground, plan, question, answer, decode) |", flush=True)
    print("|---|---|---|---|---|---|---|---|", flush=True)
    for n in counts:
        states, checks = build_worlds(n, args.seed)
        for noise in (0.0, 0.05):
            pl = Planner("scene-oracle", library=library, seed=args.seed, false_positive=noise,
                         false_negative=noise, wrong_object=noise)
            last = {}

            def plan():
                last["plan"] = pl.plan_round(states)

            def check():
                last["vqa"] = pl.vqa_round(checks)

            np_, tp = time_rounds(plan, args.min_seconds, args.min_rounds)
            nv, tv = time_rounds(check, args.min_seconds, args.min_rounds)
            summ = pl.log.summary()
            pl.close()
            ok = float(np.mean([o.ok for o in last["plan"].outcomes]))
            rpr = [summ[s]["requests_per_round"] for s in ("ground", "plan", "vqa_question", "vqa_answer", "decode")]
            row = {"worlds": n, "noise": noise, "plan_rounds": np_, "plan_s": round(tp, 4),
                   "plan_rounds_per_s": round(np_ / tp, 3), "plan_worlds_per_s": round(np_ * n / tp, 1),
                   "vqa_rounds": nv, "vqa_s": round(tv, 4), "vqa_rounds_per_s": round(nv / tv, 3),
                   "vqa_worlds_per_s": round(nv * n / tv, 1), "plan_ok_fraction": round(ok, 4),
                   "requests_per_round": dict(zip(("ground", "plan", "vqa_question", "vqa_answer", "decode"), rpr)),
                   "mean_stage_latency_s": {s: summ[s]["mean_latency_s"] for s in summ},
                   "rejections": summ["plan"]["rejections"]}
            row["host_s_per_plan_round"] = round(tp / np_, 5)
            row["host_s_per_vqa_round"] = round(tv / nv, 5)
            rows.append(row)
            print(f"| {n} | {noise:.2f} | {row['plan_rounds_per_s']:.2f} | {row['plan_worlds_per_s']:.0f} "
                  f"| {row['vqa_rounds_per_s']:.2f} | {row['vqa_worlds_per_s']:.0f} | {ok:.3f} "
                  f"| {', '.join(f'{x:g}' for x in rpr)} |", flush=True)
    # How a round's host time grows with the world count: each row's over the smallest count's.
    scaling = []
    for noise in (0.0, 0.05):
        mine = [r for r in rows if r["noise"] == noise]
        base = min(mine, key=lambda r: r["worlds"])
        for r in mine:
            scaling.append({"noise": noise, "worlds": r["worlds"], "over_worlds": base["worlds"],
                            "plan_round_time_ratio": round(r["host_s_per_plan_round"] / base["host_s_per_plan_round"], 3),
                            "vqa_round_time_ratio": round(r["host_s_per_vqa_round"] / base["host_s_per_vqa_round"], 3)})
            print(f"noise {noise:.2f}: {r['worlds']} / {base['worlds']} worlds: plan round x"
                  f"{scaling[-1]['plan_round_time_ratio']:.2f}, VQA round x{scaling[-1]['vqa_round_time_ratio']:.2f}")
    out = {
        "benchmark": "planner", "backend": "scene-oracle", "seed": args.seed, "scaling": scaling,
        "machine": platform.node(), "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "python": sys.version.split()[0], "numpy": np.__version__,
        "jax": jax.__version__, "jax_backend": jax.default_backend(), "mujoco": mujoco.__version__,
        "openai": _version("openai"), "rows": rows,
    }
    return finish(args.out, out)


if __name__ == "__main__":
    sys.exit(main())
