"""`radar-mjx inspect RUN`: summarise a run folder (a table per task, then the run's counts, yield, throughput).

Per task (radar_mjx/task_table.py): forwards begun, forward and reverse success (judged by the VQA),
stored D / E / reverse episodes, false successes, dropped recordings and the top failure causes
(failures.jsonl, radar_mjx/outcomes.py).

    radar-mjx inspect runs/20261213-150000
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Annotated

import tyro

from radar_mjx.report import check_run_folder, read_run, totals
from radar_mjx.task_table import format_table, task_rows


@dataclasses.dataclass(frozen=True)
class InspectConfig:
    run: Annotated[str, tyro.conf.Positional]
    """Run folder written by `radar-mjx generate`."""
    check_files: bool = True
    """Also check that every manifest row's file exists and no partial file is visible."""

    def validate(self) -> None:
        check_run_folder(self.run)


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
    data = read_run(cfg.run)     # the numbers `radar-mjx report` plots (radar_mjx/report.py)
    rows, summary, tot = data.manifest, data.summary, totals(data)
    per_task = task_rows(data)
    print(format_table(per_task))   # the columns: README "A run folder", radar_mjx/task_table.py
    missing, partial = [], []
    if cfg.check_files:
        missing = [r["file"] for r in rows if not os.path.exists(os.path.join(cfg.run, r["file"]))]
        ep_dir = os.path.join(cfg.run, "episodes")
        if os.path.isdir(ep_dir):
            listed = {os.path.basename(r["file"]) for r in rows}
            partial = [f for f in os.listdir(ep_dir) if f.endswith(".mcap") and f not in listed]
    out = {"run": os.path.abspath(cfg.run), "episodes": tot.episodes, "forward": tot.forward, "reverse": tot.reverse,
           "dual_D": summary.get("dual_storage_D"), "single_E": summary.get("single_storage_E"),
           "mcap_encoding": mcap_encodings(cfg.run),
           "tasks": sorted({r["task"] for r in rows}), "false_successes": tot.false_successes,
           "missing_files": len(missing), "unlisted_files": len(partial),
           "forward_success": tot.forward_success, "reverse_success": tot.reverse_success,
           "yield": tot.yield_ if summary else None,
           "physics_steps_per_s": tot.physics_steps_per_s, "episodes_per_s": tot.episodes_per_s, "wall_s": tot.wall_s,
           "per_task": [r.to_json() for r in per_task]}
    return out
