"""Raw physics throughput per task scene against world count, and the env overhead ratio.

    python benchmarks/physics.py --engine cpu --worlds 1,16,64,256 --out benchmarks/results/physics_cpu.json
    python benchmarks/physics.py --engine mjx --worlds 1024,4096,16384        # on a GPU

For every (task, W), in one process and on the same scene:
* raw physics: `engine.step(sim, ctrl, n)` over `--control-steps` control steps of 4 substeps
  (the arm holds a pose), compile/warm-up excluded, `block_until_ready` before reading the clock;
  physics steps/s = W * 4 * steps / seconds (one "step" = one 5 ms substep of one world);
* env overhead per control step: batched IK (8 DLS iterations), the segmented point cloud
  (512 points, 3 virtual cameras) and the success predicates + settled test, jit-compiled,
  timed the same way; ratio = overhead time / physics time per control step.
Prints a markdown table and writes JSON with the machine, devices and versions.
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import environment, finish, int_list, seeded_worlds, write_json


def _block(x):
    import jax

    return jax.block_until_ready(x)


def bench_task(tid: str, engine_name: str, w: int, steps: int, seed: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from radar_mjx.envs import ik, kinematics, observation, predicates, scene
    from radar_mjx.envs.math import down_grasp_rotation, make_pose

    t, m, info, eng, init = seeded_worlds(tid, engine_name, w, seed)
    ctrl = init.ctrl
    ctrl_dev = jnp.asarray(ctrl) if engine_name == "mjx" else ctrl

    t0 = time.perf_counter()
    sim = eng.reset(init)
    sim = eng.step(sim, ctrl_dev, scene.N_SUBSTEPS)
    _block(eng.qpos(sim))
    compile_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    for _ in range(steps):
        sim = eng.step(sim, ctrl_dev, scene.N_SUBSTEPS)
    _block(eng.qpos(sim))
    phys_s = time.perf_counter() - t0
    sd = eng.sensordata(sim)
    finite = bool(np.asarray(eng.is_finite(sim)).all())

    # Env overhead: IK + observation + predicates for all worlds, one jit.
    chain = kinematics.ArmChain.from_model(m)
    spec = observation.CloudSpec.from_model(m, info.object_bodies(), samples_per_object=1024, seed=seed)
    init_ro = predicates.readout(info, jnp.asarray(sd))
    plan = t.forward

    @jax.jit
    def env_step(sd, q, key):
        ro = predicates.readout(info, sd)
        target = make_pose(down_grasp_rotation(jnp.zeros(w)), ro.tcp_pos)
        q, _, _ = ik.solve_batch(chain, q, target, iters=8)
        pos, quat = info.body_poses(sd, spec.tracked_bodies)
        cloud = observation.observe_batch(spec, pos, quat, jax.random.split(key, w), num_points=512)
        ok = predicates.plan_holds(t, info, plan, ro, init_ro) & predicates.settled(info, ro)
        return q, cloud.points, ok

    sd_j = jnp.asarray(sd)
    q = jnp.tile(jnp.asarray(scene.Q_HOME), (w, 1))
    key = jax.random.PRNGKey(seed)
    t0 = time.perf_counter()
    _block(env_step(sd_j, q, key))
    env_compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(steps):
        out = env_step(sd_j, q, jax.random.fold_in(key, i))
    _block(out)
    env_s = time.perf_counter() - t0

    sps = w * scene.N_SUBSTEPS * steps / phys_s
    return {"task": tid, "engine": engine_name, "worlds": w, "control_steps": steps,
            "substeps": scene.N_SUBSTEPS, "physics_steps_per_s": round(sps, 1),
            "control_steps_per_s": round(w * steps / phys_s, 1),
            "physics_ms_per_control_step": round(1e3 * phys_s / steps, 3),
            "env_ms_per_control_step": round(1e3 * env_s / steps, 3),
            "env_over_physics": round(env_s / phys_s, 3), "compile_s": round(compile_s, 2),
            "env_compile_s": round(env_compile_s, 2), "finite": finite,
            "max_contact_points": info.max_contact_points, "nv": m.nv}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--engine", default="cpu", choices=["cpu", "mjx"])
    ap.add_argument("--worlds", default="1,16,64,256")
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--control-steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/results/physics.json")
    args = ap.parse_args()
    worlds = int_list(ap, args.worlds, "--worlds")
    if min(worlds) <= 0 or args.control_steps <= 0:
        ap.error("--worlds and --control-steps must be positive")

    from radar_mjx.envs import tasks

    ids = tasks.TASK_IDS if args.tasks == "all" else tuple(args.tasks.split(","))
    rows = []
    out = {"benchmark": "physics", "engine": args.engine, **environment(), "rows": rows}
    print("| task | worlds | physics steps/s | control steps/s | env/physics | compile s |", flush=True)
    print("|---|---|---|---|---|---|", flush=True)
    for tid in ids:
        for w in worlds:
            r = bench_task(tid, args.engine, w, args.control_steps, args.seed)
            rows.append(r)
            print(f"| {tid} | {w} | {r['physics_steps_per_s']:,.0f} | {r['control_steps_per_s']:,.0f} | "
                  f"{r['env_over_physics']:.2f} | {r['compile_s']:.1f} |", flush=True)
            write_json(args.out, out)
    return finish(args.out, out)


if __name__ == "__main__":
    sys.exit(main())
