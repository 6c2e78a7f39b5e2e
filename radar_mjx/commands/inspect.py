"""`radar-mjx inspect RUN`: summarise a run folder (counts per task and outcome, yield, throughput).

    radar-mjx inspect runs/20261213-150000
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections import Counter
from typing import Annotated

import tyro

from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class InspectConfig:
    run: Annotated[str, tyro.conf.Positional]
    """Run folder written by `radar-mjx generate`."""
    check_files: bool = True
    """Also check that every manifest row's file exists and no partial file is visible."""

    def validate(self) -> None:
        if not os.path.isdir(self.run):
            raise UsageError(f"RUN: {self.run!r} is not a folder")
        if not os.path.exists(os.path.join(self.run, "manifest.jsonl")) and not os.path.exists(
                os.path.join(self.run, "config.json")):
            raise UsageError(f"RUN: {self.run!r} is not a radar-mjx run folder (no manifest.jsonl or config.json)")


def load_manifest(run: str) -> list[dict]:
    """Manifest rows; a torn last line (a killed run, not yet resumed or repaired) is left out."""
    from radar_mjx.datasets.ledger import read_jsonl

    return read_jsonl(os.path.join(run, "manifest.jsonl"))[0]


def mcap_encodings(run: str) -> str | None:
    """The episodes' MCAP message encoding from config.json ("json" for runs made before the flag;
    a merged run lists its sources' encodings, e.g. "json+protobuf"); None without a config.json."""
    path = os.path.join(run, "config.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        saved = json.load(f)
    configs = saved.get("configs", [saved]) if saved.get("merged_from") else [saved]
    return "+".join(sorted({c.get("mcap_encoding", "json") for c in configs}))


def run(cfg: InspectConfig) -> dict:
    rows = load_manifest(cfg.run)
    by = Counter((r["task"], r["kind"], "D" if "D" in r["fsm_path"] else "E") for r in rows)
    tasks = sorted({r["task"] for r in rows})
    print(f"{'task':<18} {'forward D':>9} {'forward E':>9} {'reverse':>8}  verdict/ground-truth agreement")
    for t in tasks:
        rs = [r for r in rows if r["task"] == t]
        agree = sum(r["verdict"] == r["ground_truth"] for r in rs)
        print(f"{t:<18} {by[(t, 'forward', 'D')]:>9} {by[(t, 'forward', 'E')]:>9} {by[(t, 'reverse', 'D')]:>8}  "
              f"{agree}/{len(rs)}")
    missing, partial = [], []
    if cfg.check_files:
        missing = [r["file"] for r in rows if not os.path.exists(os.path.join(cfg.run, r["file"]))]
        ep_dir = os.path.join(cfg.run, "episodes")
        if os.path.isdir(ep_dir):
            listed = {os.path.basename(r["file"]) for r in rows}
            partial = [f for f in os.listdir(ep_dir) if f.endswith(".mcap") and f not in listed]
    summary = {}
    sp = os.path.join(cfg.run, "summary.json")
    if os.path.exists(sp):
        with open(sp) as f:
            summary = json.load(f)
    out = {"run": os.path.abspath(cfg.run), "episodes": len(rows),
           "forward": sum(r["kind"] == "forward" for r in rows), "reverse": sum(r["kind"] == "reverse" for r in rows),
           "dual_D": summary.get("dual_storage_D"), "single_E": summary.get("single_storage_E"),
           "mcap_encoding": mcap_encodings(cfg.run),
           "tasks": tasks, "false_successes": sum(r["verdict"] and not r["ground_truth"] for r in rows),
           "missing_files": len(missing), "unlisted_files": len(partial),
           "forward_success": summary.get("forward_success"), "reverse_success": summary.get("reverse_success"),
           "yield": (round(len(rows) / max(1, (summary.get("forward_attempts") or 0) + (summary.get("reverse_attempts") or 0)), 4)
                     if summary else None),
           "physics_steps_per_s": summary.get("physics_steps_per_s"), "episodes_per_s": summary.get("episodes_per_s"),
           "wall_s": summary.get("wall_s")}
    return out
