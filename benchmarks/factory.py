"""Factory throughput against raw physics of the same scene, world count and engine, in one run.

    python benchmarks/factory.py --task container_block --worlds 64 --duration 120 --engine cpu
    python benchmarks/factory.py --task container_block --worlds 1024,4096 --duration 240 --engine mjx   # GPU
    python benchmarks/factory.py --engine mjx --worlds 4096 --devices all --duration 240   # multi-GPU scaling
    python benchmarks/factory.py --engine mjx --worlds 4096 --overlap on,off --duration 120  # overlap or not

For each world count W:
1. raw physics: the scene's engine steps W worlds holding a pose (4 substeps per control step),
   after a warm-up, clock read after `block_until_ready`; on `cpu` measured before and after each
   factory run and averaged (a shared CPU's rate drifts; the row keeps both), on `mjx` once per W;
2. the factory (`radar-mjx generate` machinery: scene-oracle VLM, retargeting executor, MCAP
   writer) runs for `--duration` s on the same scene, W and engine. Setup (spawn and warm-up
   compile), the first tick (which compiles) and the final drain of the writer queue are
   excluded: steady physics steps/s = W * 4 * control steps after the first tick / loop time.
   The writer's queue is bounded, so a writer that cannot keep up slows the loop itself.
Reports both rates and their ratio, validated episodes and transitions (control steps of stored
episodes) per second, time by phase (physics+control, planner, host routing, writing; on `cpu` also
the physics alone, `physics_in_loop_steps_per_s`: what the factory's contacts cost against raw), host RSS
and, where the backend reports it, device memory per world (the episode buffer's share: the row's
`episode_buffer.bytes_per_world`). `--overlap on,off` runs the factory both ways at each W.

`--devices all` (or a list such as 1,2,4) measures scaling: for each device count d the factory
runs W worlds *per device* (W * d in all, `generate --devices d`), and the row gives validated
transitions/s per device and the scaling efficiency (per-device rate / the one-device rate).
Raw physics is measured on one device only. Writes JSON with the machine, devices and versions.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time

from _common import environment, write_json


def raw_physics(task_id: str, engine_name: str, w: int, steps: int, seed: int) -> float:
    import jax
    import jax.numpy as jnp

    from radar_mjx.envs import engines, scene, spawn, tasks

    t = tasks.get_task(task_id)
    m, info, _ = scene.build_scene(t.objects)
    eng = engines.make_engine(engine_name, m, w)
    init = spawn.seeded_init(t, info, spawn.world_keys(seed, w))
    ctrl = init.ctrl
    sim = eng.reset(init)
    u = jnp.asarray(ctrl) if engine_name == "mjx" else ctrl
    for _ in range(3):
        sim = eng.step(sim, u, scene.N_SUBSTEPS)
    jax.block_until_ready(eng.qpos(sim))
    t0 = time.perf_counter()
    for _ in range(steps):
        sim = eng.step(sim, u, scene.N_SUBSTEPS)
    jax.block_until_ready(eng.qpos(sim))
    return w * scene.N_SUBSTEPS * steps / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="container_block")
    ap.add_argument("--worlds", default="64")
    ap.add_argument("--engine", default="cpu", choices=["cpu", "mjx"])
    ap.add_argument("--duration", default="120",
                    help="seconds per factory run: one value, or a comma list, one per --worlds entry")
    ap.add_argument("--writer-processes", default="auto",
                    help="MCAP encoder processes: 'auto', N, or a comma list to compare (e.g. auto,0)")
    ap.add_argument("--overlap", default="off",
                    help="routing one tick behind the device: on, off, or a comma list to compare (on,off)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", default="1",
                    help="device counts to measure: 1, a comma list, or 'all' (1, 2, 4, ... up to every local device)")
    ap.add_argument("--out", default="benchmarks/results/factory.json")
    args = ap.parse_args()
    import jax

    n_local = len(jax.local_devices())
    if args.devices == "all":
        counts = sorted({d for d in (1, 2, 4, 8, 16, 32) if d <= n_local} | {n_local})
    else:
        try:
            counts = [int(x) for x in args.devices.split(",")]
        except ValueError:
            ap.error(f"--devices must be 'all' or a comma list of integers, got {args.devices!r}")
        if any(d < 1 or d > n_local for d in counts):
            ap.error(f"--devices {args.devices}: this machine has {n_local} local device(s)")

    worlds = [int(x) for x in args.worlds.split(",")]
    durations = [float(x) for x in args.duration.split(",")]
    if len(durations) == 1:
        durations *= len(worlds)
    if len(durations) != len(worlds):
        ap.error(f"--duration gives {len(durations)} values for {len(worlds)} --worlds entries")
    try:
        procs = [-1 if x == "auto" else int(x) for x in args.writer_processes.split(",")]
    except ValueError:
        ap.error(f"--writer-processes must be 'auto', N or a comma list, got {args.writer_processes!r}")
    overlaps = args.overlap.split(",")
    if any(o not in ("on", "off") for o in overlaps):
        ap.error(f"--overlap must be on, off or a comma list of them, got {args.overlap!r}")

    from radar_mjx.envs import scene
    from radar_mjx.config import FactoryConfig, prepare_run_dir
    from radar_mjx.factory import Factory

    rows = []
    out = {"benchmark": "factory", "task": args.task, "engine": args.engine, **environment(), "rows": rows}
    base: dict[tuple[int, int], float] = {}
    raws: dict[int, float] = {}
    for w_per, dur, d, wp, ov in [(x, t, d, p, o) for x, t in zip(worlds, durations) for d in counts for p in procs
                                  for o in overlaps]:
        w = w_per * d
        if d == 1 and (w not in raws or args.engine == "cpu"):
            raws[w] = raw_physics(args.task, args.engine, w, 100, args.seed)
        raw_before = raws.get(w) if d == 1 else None
        with tempfile.TemporaryDirectory() as tmp:
            cfg = FactoryConfig(worlds=w, task=args.task, episodes=0, duration_s=dur, engine=args.engine,
                                seed=args.seed, out=os.path.join(tmp, "run"), progress=False, devices=str(d),
                                writer_processes=wp, overlap=ov)
            cfg.validate()
            run_dir = prepare_run_dir(cfg)
            fac = Factory(cfg, run_dir, log=lambda *a: None)
            rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            s = fac.run()
            manifest = os.path.join(run_dir, "manifest.jsonl")
            stored_steps = 0
            if os.path.exists(manifest):   # written with the first stored episode
                with open(manifest) as f:
                    stored_steps = sum(json.loads(line)["num_steps"] for line in f if line.strip())
        raw, raw_after = raw_before, None
        if raw_before is not None and args.engine == "cpu":
            # A shared CPU's rate drifts within minutes: bracket the factory run with raw physics.
            raw_after = raw_physics(args.task, args.engine, w, 100, args.seed)
            raw = (raw_before + raw_after) / 2
        ph = s["time_by_phase_s"]
        first = ph["compile_first_tick"]
        # The loop after its first tick: setup (warm-up compile), the first tick and the final drain of
        # the writer queue are left out. Backpressure keeps the queue bounded, so writing that lags
        # shows up inside the loop, not after it.
        steady_wall = s["wall_s"] - ph["setup"] - first - ph["drain"]
        steady_ctrl = (s["control_steps_per_world"] - 8) * w
        fac_sps = steady_ctrl * scene.N_SUBSTEPS / steady_wall
        trans = stored_steps / steady_wall
        if d == 1:
            base.setdefault((w_per, wp), trans)
        mem = [dev.memory_stats() or {} for dev in jax.local_devices()[:d]]
        dev_bytes = sum(m.get("peak_bytes_in_use", 0) for m in mem)
        row = {"worlds": w, "devices": d, "worlds_per_device": w_per,
               "raw_physics_steps_per_s": None if raw is None else round(raw, 1),
               "raw_physics_steps_per_s_before_after": None if raw_after is None
               else [round(raw_before, 1), round(raw_after, 1)],
               "factory_physics_steps_per_s": round(fac_sps, 1),
               "factory_over_raw": None if raw is None else round(fac_sps / raw, 4), "first_tick_s": round(first, 2),
               # cpu: the loop's physics alone (engine.step inside the ticks, the first tick included),
               # against the raw rate of the same W: what the factory's own contacts cost.
               "physics_in_loop_steps_per_s": round(s["control_steps_per_world"] * w * scene.N_SUBSTEPS
                                                    / s["physics_only_s"], 1) if s.get("physics_only_s") else None,
               "steady_loop_s": round(steady_wall, 2), "writer_processes": cfg.writer_process_count,
               "overlap": s["overlap"], "episode_buffer": s["episode_buffer"],
               "validated_transitions_per_s_per_device": round(trans / d, 1),
               "scaling_efficiency": round(trans / d / base[(w_per, wp)], 3) if base.get((w_per, wp)) else None,
               "device_peak_bytes_per_world": round(dev_bytes / w) if dev_bytes else None,
               "wall_s": s["wall_s"], "episodes_stored": s["episodes_stored"],
               "validated_episodes_per_s": round(s["episodes_stored"] / steady_wall, 4),
               "validated_transitions_per_s": round(stored_steps / steady_wall, 1),
               "D": s["dual_storage_D"], "E": s["single_storage_E"], "time_by_phase_s": s["time_by_phase_s"],
               "host_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
               "host_rss_growth_mb": round((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024, 1)}
        if steady_wall < 0.5 * dur:   # setup and compile ate the bound: too little loop to be a rate
            row["void"] = (f"the loop ran {steady_wall:.1f} s of the {dur:.0f} s bound (setup + first-tick compile "
                           f"{ph['setup'] + first:.1f} s); rerun with a larger --duration")
            print(f"warning: W={w}: {row['void']}", file=sys.stderr, flush=True)
        rows.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, out)
    print(json.dumps({"out": args.out, "rows": len(rows)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
