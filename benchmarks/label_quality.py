"""Label quality: VQA verdicts against the held ground-truth predicate, with and without the gate.

    python benchmarks/label_quality.py                                  # the default grid (~15 min, 2 cores)
    python benchmarks/label_quality.py --rates 0,0.05,0.2 --tasks container_block,push_block --worlds 6

For every VQA error rate r (the scene-oracle answers wrongly with probability r, both ways:
--vqa-false-positive r --vqa-false-negative r) and every gate (`none`, `ground-truth`) it runs
`radar-mjx generate` on the cpu engine for a fixed wall time and reports

- per task and phase (forward / reverse subtask checks): the confusion matrix of verdicts against
  the held predicate (tp, fp, fn, tn; `no_verdict` = no reply), from the run's summary.json;
- per task: stored episodes and the false-success rate of the stored episodes (verdict true,
  ground truth false), from the manifest; and how many the gate refused.

The runs share a JAX persistent compilation cache (the same device functions compile once). Runs
are bounded by wall time (not by an episode count), so the gated and ungated runs of one rate
cover similar, not identical, stretches of simulation.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import environment, write_json  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def _jsonl(path):
    if not os.path.exists(path):      # a run that stored nothing has no manifest
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def measure(run_dir: str) -> dict:
    """Confusion matrices and stored false-success rates of one finished run folder."""
    with open(os.path.join(run_dir, "summary.json")) as f:
        s = json.load(f)
    rows = _jsonl(os.path.join(run_dir, "manifest.jsonl"))
    tasks = {}
    for t in s["tasks"]:
        rs = [r for r in rows if r["task"] == t]
        fs = sum(bool(r["verdict"] and not r["ground_truth"]) for r in rs)
        tasks[t] = {"confusion": s["verdict_confusion"].get(t, {}), "stored": len(rs), "stored_false_success": fs,
                    "false_success_rate": round(fs / len(rs), 4) if rs else None}
    fs = sum(bool(r["verdict"] and not r["ground_truth"]) for r in rows)
    tot = {"tp": 0, "fp": 0, "fn": 0, "tn": 0, "no_verdict": 0}
    for t in s["verdict_confusion"].values():
        for ph in t.values():
            for k in tot:
                tot[k] += ph[k]
    n = tot["tp"] + tot["fp"] + tot["fn"] + tot["tn"]
    return {"tasks": tasks, "confusion_all": tot, "verdict_accuracy": round((tot["tp"] + tot["tn"]) / n, 4) if n else None,
            "stored": len(rows), "stored_false_success": fs, "false_success_rate": round(fs / len(rows), 4) if rows else None,
            "gated": s["gated"], "wall_s": s["wall_s"], "compile_first_tick_s": s["time_by_phase_s"]["compile_first_tick"],
            "control_steps_per_world": s["control_steps_per_world"], "forward_success": s["forward_success"],
            "reverse_success": s["reverse_success"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="0,0.05,0.2", help="VQA error rates (comma-separated)")
    # Tasks where the retargeting executor fails most, so that ground truth is sometimes false and a false
    # success is possible at all (with an executor that always succeeds there is nothing to gate).
    ap.add_argument("--tasks", default="push_block,push_stack_blocks")
    ap.add_argument("--worlds", type=int, default=8)
    ap.add_argument("--duration", type=float, default=140.0, help="wall seconds per run, compile included")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "label_quality_cpu.json"))
    a = ap.parse_args()
    rates = [float(x) for x in a.rates.split(",")]
    radar = os.path.join(os.path.dirname(sys.executable), "radar-mjx")
    work = tempfile.mkdtemp(prefix="label_quality-")
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=os.path.join(work, "jax_cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    result = {"benchmark": "label_quality", "date": time.strftime("%Y-%m-%d"), "environment": environment(),
              "engine": "cpu", "vlm": "scene-oracle", "worlds": a.worlds, "tasks": a.tasks.split(","),
              "duration_s": a.duration, "seed": a.seed, "runs": []}
    for rate in rates:
        for gate in ("none", "ground-truth"):
            run_dir = os.path.join(work, f"r{rate}_{gate}")
            cmd = [radar, "generate", "--engine", "cpu", "--worlds", str(a.worlds), "--task", a.tasks,
                   "--episodes", "0", "--duration", str(a.duration), "--seed", str(a.seed),
                   "--vqa-false-positive", str(rate), "--vqa-false-negative", str(rate), "--gate", gate,
                   "--no-progress", "--out", run_dir]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if p.returncode != 0:
                raise SystemExit(f"generate failed ({p.returncode}): {p.stderr[-2000:]}")
            row = {"vqa_error_rate": rate, "gate": gate, "process_s": round(time.perf_counter() - t0, 1),
                   **measure(run_dir)}
            result["runs"].append(row)
            write_json(a.out, result)
            print(f"rate {rate:<5} gate {gate:<12} stored {row['stored']:>3}  false-success "
                  f"{row['stored_false_success']:>2} ({row['false_success_rate']})  gated {row['gated']:>2}  "
                  f"verdict acc {row['verdict_accuracy']}  {row['confusion_all']}", flush=True)
    print(json.dumps({"out": a.out, "runs": len(result["runs"]),
                      "false_success_rate_gated": [r["false_success_rate"] for r in result["runs"]
                                                   if r["gate"] == "ground-truth"]}))


if __name__ == "__main__":
    main()
