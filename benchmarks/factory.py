"""Factory throughput against raw physics of the same scene, world count and engine, in one run.

    python benchmarks/factory.py --task container_block --worlds 64 --duration 120 --engine cpu
    python benchmarks/factory.py --task container_block --worlds 1024,4096 --duration 240 --engine mjx   # GPU
    python benchmarks/factory.py --engine mjx --worlds 4096 --devices all --duration 240   # multi-GPU scaling

For each world count W:
1. raw physics: the scene's engine steps W worlds holding a pose (4 substeps per control step),
   after a warm-up, clock read after `block_until_ready`;
2. the factory (`radar-mjx generate` machinery: scene-oracle VLM, retargeting executor, MCAP
   writer) runs for `--duration` s on the same scene, W and engine. Its first tick (which
   compiles) is excluded: steady physics steps/s = W * 4 * control steps after the first tick
   / (wall - first tick).
Reports both rates and their ratio, validated episodes and transitions (control steps of stored
episodes) per second, time by phase (physics+control, planner, host routing, writing), host RSS
and, where the backend reports it, device memory per world.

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
    ap.add_argument("--duration", type=float, default=120.0)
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

    from radar_mjx.envs import scene
    from radar_mjx.factory import Factory, FactoryConfig, prepare_run_dir

    rows = []
    out = {"benchmark": "factory", "task": args.task, "engine": args.engine, **environment(), "rows": rows}
    base: dict[int, float] = {}
    for w_per, d in [(int(x), d) for x in args.worlds.split(",") for d in counts]:
        w = w_per * d
        raw = raw_physics(args.task, args.engine, w, 100, args.seed) if d == 1 else None
        with tempfile.TemporaryDirectory() as tmp:
            cfg = FactoryConfig(worlds=w, task=args.task, episodes=0, duration=args.duration, engine=args.engine,
                                seed=args.seed, out=os.path.join(tmp, "run"), progress=False, devices=str(d))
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
        first = s["time_by_phase_s"]["compile_first_tick"]
        steady_wall = s["wall_s"] - first
        steady_ctrl = (s["control_steps_per_world"] - 8) * w
        fac_sps = steady_ctrl * scene.N_SUBSTEPS / steady_wall
        trans = stored_steps / steady_wall
        if d == 1:
            base[w_per] = trans
        mem = [dev.memory_stats() or {} for dev in jax.local_devices()[:d]]
        dev_bytes = sum(m.get("peak_bytes_in_use", 0) for m in mem)
        row = {"worlds": w, "devices": d, "worlds_per_device": w_per,
               "raw_physics_steps_per_s": None if raw is None else round(raw, 1),
               "factory_physics_steps_per_s": round(fac_sps, 1),
               "factory_over_raw": None if raw is None else round(fac_sps / raw, 4), "first_tick_s": round(first, 2),
               "validated_transitions_per_s_per_device": round(trans / d, 1),
               "scaling_efficiency": round(trans / d / base[w_per], 3) if base.get(w_per) else None,
               "device_peak_bytes_per_world": round(dev_bytes / w) if dev_bytes else None,
               "wall_s": s["wall_s"], "episodes_stored": s["episodes_stored"],
               "validated_episodes_per_s": round(s["episodes_stored"] / steady_wall, 4),
               "validated_transitions_per_s": round(stored_steps / steady_wall, 1),
               "D": s["dual_storage_D"], "E": s["single_storage_E"], "time_by_phase_s": s["time_by_phase_s"],
               "host_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
               "host_rss_growth_mb": round((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, out)
    print(json.dumps({"out": args.out, "rows": len(rows)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
