"""`--executor auto`: the graph-diffusion policy where it is measured at least as good as demo
retargeting and fast enough on the run's engine, demo retargeting otherwise.

The evidence is the evaluation record beside the weights, `<weights>.eval.json`, which
`benchmarks/policy_eval.py --compare-retarget --beside-weights` writes: per task, forward and
LIFO-reverse success of both executors on the same seeded worlds, and the policy's inference
throughput. The policy is chosen only if, for EVERY task of the run,

* the record has a closed-loop row with >= MIN_ROLLOUTS rollouts for both executors, and
* policy forward success >= retargeting forward success, and the same for the reverse
  (where both were measured),

and the engine is `mjx` with a measured throughput >= MIN_WORLD_CALLS_PER_S world-calls/s at
>= 1,024 worlds (one call yields 8 actions; at 50 Hz control, 20K calls/s serve 3,200 worlds
in real time). On the `cpu` engine the policy is never auto-chosen: one call of the default model
costs more CPU time than the physics of its 8 control steps.
"""

from __future__ import annotations

import dataclasses
import json
import os

MIN_ROLLOUTS = 100
MIN_WORLD_CALLS_PER_S = 20_000.0


@dataclasses.dataclass(frozen=True)
class Choice:
    """The executor a run uses and the one-line reason (recorded in the run's summary)."""

    executor: str    # "retarget" | "gnn"
    reason: str


def eval_record_path(weights: str | os.PathLike) -> str:
    return f"{os.fspath(weights)}.eval.json"


def _rate(row: dict, executor: str, key: str):
    r = row.get(executor) or {}
    return r.get(key), int(r.get("rollouts") or 0)


def choose(weights: str | os.PathLike, tasks: tuple[str, ...], engine: str) -> Choice:
    """Apply the rule of the module docstring; never raises for missing or partial evidence."""
    weights = os.fspath(weights)
    if not os.path.exists(weights):
        return Choice("retarget", f"no policy weights at {weights}")
    path = eval_record_path(weights)
    try:
        with open(path) as f:
            record = json.load(f)
    except (OSError, ValueError) as e:
        return Choice("retarget", f"no usable evaluation record at {path} ({type(e).__name__})")
    rows = {r.get("task"): r for r in record.get("closed_loop", []) if isinstance(r, dict)}
    for t in tasks:
        row = rows.get(t)
        if row is None:
            return Choice("retarget", f"the evaluation record has no closed-loop row for {t}")
        for key in ("forward_success", "reverse_success"):
            g, ng = _rate(row, "gnn", key)
            r, nr = _rate(row, "retarget", key)
            if key == "forward_success" and (g is None or r is None or min(ng, nr) < MIN_ROLLOUTS):
                return Choice("retarget", f"{t}: forward success of both executors over >= {MIN_ROLLOUTS} "
                                          "rollouts is not in the record")
            if g is not None and r is not None and g < r:
                return Choice("retarget", f"{t}: policy {key} {g:.2f} < retargeting {r:.2f}")
    if engine != "mjx":
        return Choice("retarget", f"the policy is only auto-chosen on the mjx engine (this run: {engine})")
    best = max((float(r.get("world_calls_per_s") or 0.0) for r in record.get("throughput", [])
                if int(r.get("worlds") or 0) >= 1024), default=0.0)
    if best < MIN_WORLD_CALLS_PER_S:
        return Choice("retarget", f"measured policy throughput {best:.0f} world-calls/s at >= 1024 worlds "
                                  f"is below {MIN_WORLD_CALLS_PER_S:.0f}")
    return Choice("gnn", f"policy >= retargeting on every task of the run and {best:.0f} world-calls/s")
