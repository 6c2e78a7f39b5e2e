"""`radar-mjx experts`: run the scripted experts (forward plan, then its LIFO reverse) and print success rates.

    radar-mjx experts --task stack_block --rollouts 100 --engine cpu --seed 0
    radar-mjx experts --scene my_scene.toml --rollouts 10      # every task of a scene file
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class ExpertsConfig:
    task: str = "stack_block"
    """Task id (see `radar-mjx tasks`), or `all`."""
    rollouts: int = 10
    """Seeded rollouts per task, run as one batch of worlds."""
    engine: Literal["auto", "cpu", "mjx"] = "auto"
    """Physics engine: `cpu` (MuJoCo C threads), `mjx` (MJX-JAX), `auto` = mjx on a GPU/TPU else cpu."""
    seed: int = 0
    """Spawn seed (world w of seed s always gets the same layout)."""
    scene: str = ""
    """A scene file instead of --task: its fixed tasks, or every task it proposes."""

    def validate(self) -> None:
        from radar_mjx.envs import tasks

        if self.scene:
            from radar_mjx.config import load_scene_file

            load_scene_file(self.scene)
        elif self.task != "all" and self.task not in tasks.TASKS:
            raise UsageError(f"--task: unknown task {self.task!r}; known tasks: {', '.join(tasks.TASK_IDS)}, all")
        if self.rollouts <= 0:
            raise UsageError(f"--rollouts must be a positive integer, got {self.rollouts}")


def run(cfg: ExpertsConfig) -> dict:
    from radar_mjx.envs import engines, runner, tasks

    engine = engines.default_engine_name() if cfg.engine == "auto" else cfg.engine
    if cfg.scene:
        from radar_mjx.config import scene_tasks

        specs = scene_tasks(cfg.scene)
    else:
        specs = [tasks.get_task(t) for t in (tasks.TASK_IDS if cfg.task == "all" else (cfg.task,))]
    rows = []
    for t in specs:
        tid = t.id
        res = runner.run_experts(t, worlds=cfg.rollouts, seed=cfg.seed, engine=engine)
        s = res.summary()
        rows.append(s)
        print(f"{tid:<18} forward {s['forward_success']:6.1%}  reverse {s['reverse_success']:6.1%} "
              f"({s['reverse_attempts']} attempts)  {s['wall_s']:.1f} s")
    if len(rows) == 1:
        r = rows[0]
        return {"task": r["task"], "rollouts": r["rollouts"], "engine": engine, "seed": cfg.seed,
                "forward_success": r["forward_success"], "reverse_success": r["reverse_success"]}
    return {"task": cfg.scene or "all", "rollouts": cfg.rollouts, "engine": engine, "seed": cfg.seed,
            "per_task": {r["task"]: {"forward_success": r["forward_success"],
                                     "reverse_success": r["reverse_success"]} for r in rows}}
