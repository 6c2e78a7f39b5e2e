"""Factory throughput against raw physics of the same scene, world count and engine, in one run.

    python benchmarks/factory.py --task container_block --worlds 64 --duration 120 --engine cpu
    python benchmarks/factory.py --task container_block --worlds 1024,4096 --duration 240 --engine mjx   # GPU
    python benchmarks/factory.py --engine mjx --worlds 4096 --devices all --duration 240   # multi-GPU scaling
    python benchmarks/factory.py --engine mjx --worlds 4096 --overlap on,off --duration 120  # overlap or not
    python benchmarks/factory.py --engine mjx --worlds 1024,4096 --executor retarget,gnn \
        --gnn-weights ../shared/policy_runs/2026-12-22/ip_s.npz --duration 240      # the policy in the loop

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
`--executor retarget,gnn` runs each executor on the same W (the graph-diffusion policy with
`--gnn-weights`): each row gives the host's share of the loop (routing + planner over the loop
time) and, for the policy, its factory rate over retargeting's at the same W and overlap.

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

from _common import environment, finish, int_list, seeded_worlds, write_json


def raw_physics(task_id: str, engine_name: str, w: int, steps: int, seed: int) -> float:
    import jax
    import jax.numpy as jnp

    from radar_mjx.envs import scene

    _, _, _, eng, init = seeded_worlds(task_id, engine_name, w, seed)
    sim = eng.reset(init)
    u = jnp.asarray(init.ctrl) if engine_name == "mjx" else init.ctrl
    for _ in range(3):
        sim = eng.step(sim, u, scene.N_SUBSTEPS)
    jax.block_until_ready(eng.qpos(sim))
    t0 = time.perf_counter()
    for _ in range(steps):
        sim = eng.step(sim, u, scene.N_SUBSTEPS)
    jax.block_until_ready(eng.qpos(sim))
    return w * scene.N_SUBSTEPS * steps / (time.perf_counter() - t0)


def run_factory(args, w: int, dur: float, d: int, wp: int, ov: str, executor: str) -> tuple[dict, int, int]:
    """One factory run: (summary, stored control steps, writer processes used)."""
    from radar_mjx.config import FactoryConfig, prepare_run_dir
    from radar_mjx.factory import Factory

    with tempfile.TemporaryDirectory() as tmp:
        cfg = FactoryConfig(worlds=w, task=args.task, episodes=0, duration_s=dur, engine=args.engine,
                            seed=args.seed, out=os.path.join(tmp, "run"), progress=False, devices=str(d),
                            writer_processes=wp, overlap=ov, executor=executor,
                            gnn_weights=args.gnn_weights if executor == "gnn" else "")
        cfg.validate()
        run_dir = prepare_run_dir(cfg)
        s = Factory(cfg, run_dir, log=lambda *a: None).run()
        manifest = os.path.join(run_dir, "manifest.jsonl")
        stored_steps = 0
        if os.path.exists(manifest):   # written with the first stored episode
            with open(manifest) as f:
                stored_steps = sum(json.loads(line)["num_steps"] for line in f if line.strip())
    return s, stored_steps, cfg.writer_process_count


def loop_row(s: dict, w: int, d: int, stored_steps: int) -> dict:
    """The rates of one run over its loop after the first tick: setup (warm-up compile), the first
    tick and the final drain of the writer queue are left out. Backpressure keeps the queue bounded,
    so writing that lags shows up inside the loop, not after it."""
    import jax

    from radar_mjx.envs import scene

    ph = s["time_by_phase_s"]
    steady_wall = s["wall_s"] - ph["setup"] - ph["compile_first_tick"] - ph["drain"]
    steady_ctrl = (s["control_steps_per_world"] - 8) * w
    fac_sps = steady_ctrl * scene.N_SUBSTEPS / steady_wall
    loop = ph["physics_and_control"] + ph["planner"] + ph["host_routing"]
    mem = [dev.memory_stats() or {} for dev in jax.local_devices()[:d]]
    dev_bytes = sum(m.get("peak_bytes_in_use", 0) for m in mem)
    return {"factory_physics_steps_per_s": round(fac_sps, 1), "steady_loop_s": round(steady_wall, 2),
            "host_share_of_loop": round((ph["planner"] + ph["host_routing"]) / loop, 4) if loop else None,
            "host_routing_share_of_loop": round(ph["host_routing"] / loop, 4) if loop else None,
            "planner_share_of_loop": round(ph["planner"] / loop, 4) if loop else None,
            # cpu: the loop's physics alone (engine.step inside the ticks, the first tick included),
            # against the raw rate of the same W: what the factory's own contacts cost.
            "physics_in_loop_steps_per_s": round(s["control_steps_per_world"] * w * scene.N_SUBSTEPS
                                                 / s["physics_only_s"], 1) if s.get("physics_only_s") else None,
            "device_peak_bytes": dev_bytes or None,
            "device_peak_bytes_per_world": round(dev_bytes / w) if dev_bytes else None,
            "validated_episodes_per_s": round(s["episodes_stored"] / steady_wall, 4),
            "validated_transitions_per_s": round(stored_steps / steady_wall, 1)}


def parse_args():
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
    ap.add_argument("--executor", default="retarget",
                    help="retarget, gnn, or a comma list to run each (retarget,gnn: the policy beside retargeting)")
    ap.add_argument("--gnn-weights", default="", help="policy weights (npz) for --executor gnn (default: the shipped)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--devices", default="1",
                    help="device counts to measure: 1, a comma list, or 'all' (1, 2, 4, ... up to every local device)")
    ap.add_argument("--out", default="benchmarks/results/factory.json")
    args = ap.parse_args()
    import jax

    n_local = len(jax.local_devices())
    if args.devices == "all":
        args.counts = sorted({d for d in (1, 2, 4, 8, 16, 32) if d <= n_local} | {n_local})
    else:
        args.counts = int_list(ap, args.devices, "--devices")
        if any(d < 1 or d > n_local for d in args.counts):
            ap.error(f"--devices {args.devices}: this machine has {n_local} local device(s)")
    args.world_counts = int_list(ap, args.worlds, "--worlds")
    durations = [float(x) for x in args.duration.split(",")]
    if len(durations) == 1:
        durations *= len(args.world_counts)
    if len(durations) != len(args.world_counts):
        ap.error(f"--duration gives {len(durations)} values for {len(args.world_counts)} --worlds entries")
    args.durations = durations
    args.procs = int_list(ap, args.writer_processes.replace("auto", "-1"), "--writer-processes")
    args.overlaps = args.overlap.split(",")
    if any(o not in ("on", "off") for o in args.overlaps):
        ap.error(f"--overlap must be on, off or a comma list of them, got {args.overlap!r}")
    args.executors = args.executor.split(",")
    if any(e not in ("retarget", "gnn") for e in args.executors):
        ap.error(f"--executor must be retarget, gnn or a comma list of them, got {args.executor!r}")
    if "gnn" in args.executors:
        from radar_mjx.policy.executor import DEFAULT_WEIGHTS

        if not os.path.exists(args.gnn_weights or DEFAULT_WEIGHTS):
            ap.error(f"--executor gnn: no policy weights at {args.gnn_weights or DEFAULT_WEIGHTS} (--gnn-weights FILE)")
    return args


def main() -> int:
    args = parse_args()
    rows = []
    out = {"benchmark": "factory", "task": args.task, "engine": args.engine, **environment(), "rows": rows}
    base: dict[tuple[int, int], float] = {}
    raws: dict[int, float] = {}
    retarget_sps: dict[tuple[int, int, str], float] = {}
    for w_per, dur, d, wp, ov, ex in [(x, t, d, p, o, e) for x, t in zip(args.world_counts, args.durations)
                                      for d in args.counts for p in args.procs for o in args.overlaps
                                      for e in args.executors]:
        w = w_per * d
        if d == 1 and (w not in raws or args.engine == "cpu"):
            raws[w] = raw_physics(args.task, args.engine, w, 100, args.seed)
        raw_before = raws.get(w) if d == 1 else None
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        s, stored_steps, n_procs = run_factory(args, w, dur, d, wp, ov, ex)
        raw, raw_after = raw_before, None
        if raw_before is not None and args.engine == "cpu":
            # A shared CPU's rate drifts within minutes: bracket the factory run with raw physics.
            raw_after = raw_physics(args.task, args.engine, w, 100, args.seed)
            raw = (raw_before + raw_after) / 2
        rates = loop_row(s, w, d, stored_steps)
        trans = rates["validated_transitions_per_s"]
        if d == 1 and ex == "retarget":
            base.setdefault((w_per, wp), trans)
        if ex == "retarget":
            retarget_sps[(w, d, ov)] = rates["factory_physics_steps_per_s"]
        ref = retarget_sps.get((w, d, ov)) if ex != "retarget" else None
        ph = s["time_by_phase_s"]
        row = {"worlds": w, "devices": d, "worlds_per_device": w_per, "executor": s["executor"],
               "raw_physics_steps_per_s": None if raw is None else round(raw, 1),
               "raw_physics_steps_per_s_before_after": None if raw_after is None
               else [round(raw_before, 1), round(raw_after, 1)],
               "factory_over_raw": None if raw is None else round(rates["factory_physics_steps_per_s"] / raw, 4),
               "factory_over_retarget": round(rates["factory_physics_steps_per_s"] / ref, 4) if ref else None,
               **rates, "first_tick_s": round(ph["compile_first_tick"], 2), "writer_processes": n_procs,
               "overlap": s["overlap"], "episode_buffer": s["episode_buffer"],
               "validated_transitions_per_s_per_device": round(trans / d, 1),
               "scaling_efficiency": round(trans / d / base[(w_per, wp)], 3) if base.get((w_per, wp)) else None,
               "wall_s": s["wall_s"], "episodes_stored": s["episodes_stored"],
               "D": s["dual_storage_D"], "E": s["single_storage_E"], "time_by_phase_s": ph,
               "host_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
               "host_rss_growth_mb": round((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024, 1)}
        if rates["steady_loop_s"] < 0.5 * dur:   # setup and compile ate the bound: too little loop to be a rate
            row["void"] = (f"the loop ran {rates['steady_loop_s']:.1f} s of the {dur:.0f} s bound (setup + first-tick "
                           f"compile {ph['setup'] + ph['compile_first_tick']:.1f} s); rerun with a larger --duration")
            print(f"warning: W={w}: {row['void']}", file=sys.stderr, flush=True)
        rows.append(row)
        print(json.dumps(row), flush=True)
        print(f"W={w} {row['executor']} overlap={ov}: factory/raw {row['factory_over_raw']}, validated transitions/s "
              f"{trans:,.0f}, host share {row['host_share_of_loop']} (routing {row['host_routing_share_of_loop']}, "
              f"planner {row['planner_share_of_loop']}), RSS {row['host_max_rss_mb']} MB, device peak "
              f"{row['device_peak_bytes']} B", flush=True)
        write_json(args.out, out)
    return finish(args.out, out)


if __name__ == "__main__":
    sys.exit(main())
