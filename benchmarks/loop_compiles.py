"""XLA compiles inside the factory loop, and where they come from.

    python benchmarks/loop_compiles.py --engine cpu --worlds 64 --duration 150
    python benchmarks/loop_compiles.py --engine mjx --worlds 4096 --duration 200      # GPU

Runs one `generate`-equivalent factory run (container_block by default, retargeting, overlap on)
with a `jax.monitoring` listener on backend compiles. Every compile after the first tick is a
shape or a static argument the loop did not have before: one compile per configuration is the
rule (the 2026-12-21 fix). Each compile is attributed to the innermost radar_mjx frame that
caused it (the listener runs in the compiling thread). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import environment, finish  # noqa: E402

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


def call_site() -> str:
    """The innermost frame of our code on the current thread's stack ('file:line function')."""
    for fr in reversed(traceback.extract_stack()):
        f = fr.filename.replace(os.sep, "/")
        if "/radar_mjx/" in f or any(f"/{d}/" in f for d in ("envs", "policy", "planner", "datasets")):
            if "site-packages/jax" not in f and not f.endswith("loop_compiles.py"):
                return f"{f.split('/')[-2]}/{f.split('/')[-1]}:{fr.lineno} {fr.name}"
    return "(outside radar_mjx)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--engine", default="cpu")
    ap.add_argument("--task", default="container_block")
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--duration", type=float, default=150.0, help="run bound (s), setup and first tick included")
    ap.add_argument("--overlap", default="on", choices=("on", "off"))
    ap.add_argument("--executor", default="retarget")
    ap.add_argument("--gnn-weights", default="")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/loop_compiles.json")
    args = ap.parse_args(argv)

    import jax

    from radar_mjx.config import FactoryConfig, prepare_run_dir
    from radar_mjx.factory import Factory

    events, fac_box, t0 = [], [], time.perf_counter()
    lock = threading.Lock()

    def listener(name, secs, **_):
        if name != COMPILE_EVENT:
            return
        in_loop = bool(fac_box) and fac_box[0].timing["compile_first_tick"] > 0
        with lock:
            events.append({"t_s": round(time.perf_counter() - t0, 2), "secs": round(secs, 4), "in_loop": in_loop,
                           "site": call_site(), "thread": threading.current_thread().name})

    jax.monitoring.register_event_duration_secs_listener(listener)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = FactoryConfig(worlds=args.worlds, task=args.task, episodes=0, duration_s=args.duration,
                            engine=args.engine, seed=args.seed, out=os.path.join(tmp, "run"), progress=False,
                            overlap=args.overlap, executor=args.executor, gnn_weights=args.gnn_weights)
        cfg.validate()
        fac = Factory(cfg, prepare_run_dir(cfg), log=lambda *a: None)
        fac_box.append(fac)
        s = fac.run()
    loop = [e for e in events if e["in_loop"]]
    by_site = collections.defaultdict(lambda: [0, 0.0])
    for e in loop:
        by_site[e["site"]][0] += 1
        by_site[e["site"]][1] += e["secs"]
    sites = sorted(({"site": k, "compiles": n, "secs": round(t, 3)} for k, (n, t) in by_site.items()),
                   key=lambda r: -r["secs"])
    ph = s["time_by_phase_s"]
    row = {"worlds": args.worlds, "engine": args.engine, "executor": args.executor, "overlap": args.overlap,
           "compiles_total": len(events), "compile_s_total": round(sum(e["secs"] for e in events), 2),
           "compiles_in_loop": len(loop), "compile_s_in_loop": round(sum(e["secs"] for e in loop), 2),
           "control_steps_per_world": s["control_steps_per_world"], "episodes_stored": s["episodes_stored"],
           "host_routing_s": ph["host_routing"], "physics_and_control_s": ph["physics_and_control"],
           "sites_in_loop": sites, "events": events}
    print(f"W={args.worlds} {args.engine}: {len(events)} compiles ({row['compile_s_total']} s), "
          f"{len(loop)} after the first tick ({row['compile_s_in_loop']} s); host routing {ph['host_routing']} s")
    for r in sites[:15]:
        print(f"  {r['compiles']:4d}  {r['secs']:8.3f} s  {r['site']}")
    return finish(args.out, {"benchmark": "loop_compiles", **environment(), "rows": [row]})


if __name__ == "__main__":
    raise SystemExit(main())
