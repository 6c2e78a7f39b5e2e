"""`radar-mjx generate`: run the closed-loop RADAR data factory and store validated episodes.

    radar-mjx generate --worlds 64
    radar-mjx generate --worlds 1024 --task container_cup --engine mjx --episodes 5000 --out runs/cup
    radar-mjx generate --worlds 64 --scene examples/scenes/tray_and_blocks.toml   # a scene file (README "Make a scene")
    radar-mjx generate --worlds 64 --vlm openai --vlm-url http://127.0.0.1:8000/v1 --vlm-model Qwen/Qwen2.5-VL-7B-Instruct
    radar-mjx generate --resume runs/cup                 # after a crash or kill: recover, re-derive, go on
    radar-mjx generate --resume runs/cup --episodes 10000  # or extend a finished run

Resume recovers the folder from its ledger (ledger.py), then re-runs the factory from the run's
seed and config.json: episodes already committed are re-derived and checked by sha256 (not
rewritten), so the manifest ends as an uninterrupted run's would for the episodes it covers.
With the deterministic scene-oracle that holds exactly; with an HTTP VLM a re-derived episode that
differs is counted as `mismatched` and the committed file is kept.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from radar_mjx.config import FactoryConfig
from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class GenerateConfig(FactoryConfig):
    """`radar-mjx generate` options: the factory's (FactoryConfig) and what to do with the finished run."""

    export: Literal["none", "lerobot"] = "none"
    """After the run, also export its stored episodes: `lerobot` writes a LeRobot v3.0 dataset (state,
    EE pose, action, tasks; `radar-mjx export lerobot` adds cameras and point clouds)."""
    export_out: str = ""
    """Folder of --export (default: <run>/lerobot)."""

    def validate(self) -> None:
        super().validate()
        if self.export_out and self.export == "none":
            raise UsageError("--export-out only applies with --export lerobot")


def _probe_vlm(cfg: GenerateConfig) -> None:
    """One request to the server before anything is written; UsageError (exit 2) naming URL and cause."""
    from radar_mjx.planner.openai_backend import VlmUnreachable, probe

    try:
        probe(cfg.openai_config(), timeout_s=min(cfg.vlm_timeout_s, 10.0))
    except (VlmUnreachable, ValueError) as e:
        raise UsageError(f"--vlm-url: {e}") from None


def run(cfg: GenerateConfig) -> dict:
    import sys

    from radar_mjx.datasets import ledger
    from radar_mjx.config import prepare_run_dir, resume_config
    from radar_mjx.factory import Factory

    export, export_out = cfg.export, cfg.export_out
    if cfg.resume:
        cfg = resume_config(cfg)
    if cfg.vlm == "openai":
        _probe_vlm(cfg)        # before the run folder exists: a dead server leaves nothing behind
        from radar_mjx.envs import headless

        headless.prefer_headless()   # the VLM sees rendered images
    run_dir = prepare_run_dir(cfg)
    recovery = ledger.recover(run_dir) if cfg.resume else None
    fac = Factory(cfg, run_dir, log=lambda *a: print(*a, file=sys.stderr), recovery=recovery)
    s = fac.run()
    if cfg.rerun:
        from radar_mjx.commands.view import ViewConfig, run as view

        try:
            s["rerun"] = view(ViewConfig(run=run_dir, out=cfg.rerun, worlds=cfg.rerun_worlds))["rrd"]
        except Exception as e:  # the dataset is complete either way; say why the recording is missing
            print(f"radar-mjx generate: --rerun not written: {e}", file=sys.stderr)
    if export == "lerobot":
        from radar_mjx.commands.export import export_run

        try:
            s["export"] = export_run(run_dir, export_out)["out"]
            print(f"radar-mjx generate: LeRobot dataset in {s['export']}", file=sys.stderr)
        except Exception as e:  # the run is complete either way; say why the dataset is missing
            print(f"radar-mjx generate: --export lerobot not written: {e}", file=sys.stderr)
    if cfg.report:   # a failure here only warns: the run is complete
        from radar_mjx.report import write_run_report

        s["report"] = write_run_report(run_dir, warn=lambda m: print(m, file=sys.stderr))
        if s["report"]:
            print(f"radar-mjx generate: report: {s['report']}", file=sys.stderr)
    keys = ("run", "worlds", "tasks", "engine", "executor", "executor_reason", "episodes_stored", "in_flight_dropped",
            "quotas", "dual_storage_D",
            "single_storage_E", "discarded_forward", "forward_success", "reverse_success", "physics_steps_per_s",
            "episodes_per_s", "wall_s", "interrupted", "stop_reason", "resumed", "rerun", "export", "report")
    return {k: s[k] for k in keys if k in s}
