"""`radar-mjx generate`: run the closed-loop RADAR data factory and store validated episodes.

    radar-mjx generate --worlds 64
    radar-mjx generate --worlds 1024 --task container_cup --engine mjx --episodes 5000 --out runs/cup
    radar-mjx generate --worlds 64 --vlm openai --vlm-url http://127.0.0.1:8000/v1 --vlm-model Qwen/Qwen2.5-VL-7B-Instruct
"""

from __future__ import annotations

from radar_mjx.factory import FactoryConfig as GenerateConfig


def run(cfg: GenerateConfig) -> dict:
    import sys

    from radar_mjx.factory import Factory, prepare_run_dir

    if cfg.vlm == "openai":   # the VLM sees rendered images
        from radar_mjx import headless

        headless.prefer_headless()
    run_dir = prepare_run_dir(cfg)
    fac = Factory(cfg, run_dir, log=lambda *a: print(*a, file=sys.stderr))
    s = fac.run()
    if cfg.rerun:
        from radar_mjx.commands.view import ViewConfig, run as view

        try:
            s["rerun"] = view(ViewConfig(run=run_dir, out=cfg.rerun, worlds=cfg.rerun_worlds))["rrd"]
        except Exception as e:  # the dataset is complete either way; say why the recording is missing
            print(f"radar-mjx generate: --rerun not written: {e}", file=sys.stderr)
    keys = ("run", "worlds", "tasks", "engine", "episodes_stored", "dual_storage_D", "single_storage_E",
            "discarded_forward", "forward_success", "reverse_success", "physics_steps_per_s", "episodes_per_s",
            "wall_s", "interrupted", "rerun")
    return {k: s[k] for k in keys if k in s}
