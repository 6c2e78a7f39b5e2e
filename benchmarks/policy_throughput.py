"""GNN executor inference throughput: world-calls/s at W worlds, float32 and bfloat16, compile times.

    python benchmarks/policy_throughput.py                        # W = 1, 64, 1024, 4096 (GPU)
    python benchmarks/policy_throughput.py --worlds 1 8 --iters 3 # a CPU smoke run

One "world-call" is one `GNNExecutor.act` (policy/protocol.py) for one world: encoder + sigma/phi on the current block,
then K denoising steps (sigma on the 8 action blocks + psi), Kabsch, and 8 EE targets. The demo
context is cached once per W by `begin` (its time is reported separately). Weights: the shipped
file if present (or --weights), else a random init of the same size (throughput does not depend
on the values). Compiles first, `block_until_ready` before reading the clock; the median of
--iters calls is reported. Prints a table and writes JSON (default
benchmarks/results/policy_throughput.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import checkpoint, executor, model
from radar_mjx.policy.config import IPConfig
from radar_mjx.policy.protocol import ExecObs


def _inputs(cfg: IPConfig, W: int, seed: int = 0):
    """One world's context row (shared by all W worlds) and an observation of W worlds."""
    rng = np.random.default_rng(seed)
    N, L, P = cfg.n_demos, cfg.n_waypoints, cfg.n_points
    poses = np.tile(np.eye(4, dtype=np.float32), (N, L, 1, 1))
    poses[..., :3, 3] = rng.uniform([0.3, -0.2, 0.05], [0.7, 0.2, 0.35], (N, L, 3))
    row = executor.GnnContextRow(points=rng.uniform([0.4, -0.1, 0.0], [0.6, 0.1, 0.1], (N, L, P, 3)).astype(np.float32),
                                 valid=np.ones((N, L, P), bool), poses=poses,
                                 grips=np.where(rng.uniform(size=(N, L)) < 0.5, 1.0, -1.0).astype(np.float32),
                                 mask=np.ones(N, bool))
    ee = np.tile(np.eye(4, dtype=np.float32), (W, 1, 1))
    ee[:, :3, 3] = rng.uniform([0.3, -0.2, 0.1], [0.7, 0.2, 0.35], (W, 3))
    obs = ExecObs(points=jnp.asarray(rng.uniform([0.4, -0.1, 0.0], [0.6, 0.1, 0.1], (W, P, 3)), jnp.float32),
                  object_id=jnp.ones((W, P), jnp.int32), valid=jnp.ones((W, P), bool), ee=jnp.asarray(ee),
                  grip=jnp.ones((W,), jnp.float32), obj_id=jnp.ones(W, jnp.int32), dest_id=jnp.full(W, 2, jnp.int32),
                  anchor_pts=jnp.zeros((W, 128, 3)), anchor_ok=jnp.zeros((W, 128), bool))
    return row, obs


def _params(weights: str | None):
    path = Path(weights) if weights else executor.DEFAULT_WEIGHTS
    if path.exists():
        params, cfg_d, meta = checkpoint.load_weights(path)
        return params, checkpoint.config_from_dict(IPConfig, cfg_d), str(path)
    cfg = IPConfig()
    return jax.device_get(model.init(jax.random.PRNGKey(0), cfg)), cfg, "random-init"


def bench(params, cfg: IPConfig, W: int, dtype: str, iters: int, num_steps: int, n_points: int | None = None) -> dict:
    """One row: `act` and `begin` times at W worlds. n_points: the cloud size the policy sees at inference
    (the weights do not depend on it; the observation is cut to its first n_points valid points)."""
    cfg = dataclasses.replace(cfg, compute_dtype=dtype, n_points=n_points or cfg.n_points)
    policy = executor.GNNPolicy(params=params, cfg=cfg, num_steps=num_steps)
    ex = executor.GNNExecutor(policy, rows=W)          # begin encodes all W contexts in one batch
    row, obs = _inputs(cfg, W)
    state = ex.set_context(ex.init(W), {w: row for w in range(W)})
    begin, act = jax.jit(ex.begin), jax.jit(ex.act)
    everyone = jnp.ones(W, bool)
    t = time.perf_counter()
    jax.block_until_ready(begin(ex.params, state, everyone, obs))
    begin_first = time.perf_counter() - t
    t = time.perf_counter()
    state = jax.block_until_ready(begin(ex.params, state, everyone, obs))
    begin_s = time.perf_counter() - t
    key = jax.random.PRNGKey(0)
    t = time.perf_counter()
    jax.block_until_ready(act(ex.params, state, obs, everyone, key))
    act_first = time.perf_counter() - t
    times = []
    for i in range(iters):
        k = jax.random.fold_in(key, i + 1)
        t = time.perf_counter()
        out = act(ex.params, state, obs, everyone, k)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    finite = bool(np.all(np.isfinite(np.asarray(out[1]))))
    return {"worlds": W, "dtype": dtype, "num_steps": num_steps, "n_points": cfg.n_points, "act_ms": round(1e3 * med, 3),
            "world_calls_per_s": round(W / med, 1), "actions_per_s": round(W * cfg.horizon / med, 1),
            "act_compile_s": round(act_first - med, 2), "begin_ms": round(1e3 * begin_s, 3),
            "begin_compile_s": round(begin_first - begin_s, 2), "finite": finite,
            "act_ms_min": round(1e3 * min(times), 3), "iters": iters}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"], choices=["float32", "bfloat16"])
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--num-steps", type=int, nargs="+", default=[4], help="denoising steps K (several: one row each)")
    ap.add_argument("--n-points", type=int, nargs="+", default=[0],
                    help="cloud points the policy sees (0: the weights' config; several: one row each)")
    ap.add_argument("--weights", default=None, help="weights npz (default: shipped, else random init)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "policy_throughput.json"))
    args = ap.parse_args(argv)

    params, cfg, source = _params(args.weights)
    dev = jax.devices()[0]
    print(f"device {dev.device_kind} ({dev.platform}), jax {jax.__version__}, weights {source}, "
          f"params {model.count_params(params)}", flush=True)
    rows = []
    print(f"{'W':>6} {'dtype':>9} {'K':>3} {'P':>5} {'act ms':>10} {'world-calls/s':>14} {'compile s':>10} {'begin ms':>10}")
    for dtype in args.dtypes:
        for W in args.worlds:
            for K in args.num_steps:
                for P in args.n_points:
                    try:
                        r = bench(params, cfg, W, dtype, args.iters, K, P or None)
                    except Exception as e:  # e.g. out of memory at a large W: report and go on
                        r = {"worlds": W, "dtype": dtype, "num_steps": K, "n_points": P or cfg.n_points,
                             "error": f"{type(e).__name__}: {str(e)[:300]}"}
                        print(f"{W:>6} {dtype:>9} {K:>3} {P:>5} error: {r['error']}", flush=True)
                        rows.append(r)
                        continue
                    rows.append(r)
                    print(f"{W:>6} {dtype:>9} {K:>3} {r['n_points']:>5} {r['act_ms']:>10.2f} "
                          f"{r['world_calls_per_s']:>14.1f} {r['act_compile_s']:>10.1f} {r['begin_ms']:>10.2f}", flush=True)
    result = {"benchmark": "policy_throughput", "device": dev.device_kind, "platform": dev.platform,
              "jax": jax.__version__, "python": platform.python_version(), "weights": source,
              "config": {"hidden": cfg.hidden, "n_points": cfg.n_points, "horizon": cfg.horizon,
                         "n_demos": cfg.n_demos, "n_waypoints": cfg.n_waypoints},
              "time": time.strftime("%Y-%m-%dT%H:%M:%S"), "results": rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps({"out": str(out), "results": [{k: r.get(k) for k in ("worlds", "dtype", "num_steps", "n_points",
                                                                     "world_calls_per_s")}
                                                   for r in rows]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
