"""`radar-mjx tasks`: list the ten RADAR tasks, or a scene file's tasks, one line each.

    radar-mjx tasks
    radar-mjx tasks --scene examples/scenes/tray_and_blocks.toml    # its fixed or proposed tasks
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class TasksConfig:
    """List the task registry (id, title, forward plan length, objects)."""

    scene: str = ""
    """A scene file: list its fixed tasks, or the tasks composed from its objects (open proposal)."""


def run(cfg: TasksConfig) -> dict:
    from radar_mjx.envs import tasks

    if cfg.scene:
        from radar_mjx.config import load_scene_file, scene_tasks

        s, specs = load_scene_file(cfg.scene), scene_tasks(cfg.scene)
    else:
        specs = tuple(tasks.TASKS.values())
    for t in specs:
        kind = "atomic" if t.atomic else f"{len(t.forward)}-step"
        steps = " -> ".join(f"{s.skill}({s.obj}{', ' + s.dest if s.dest else ''})" for s in t.forward)
        print(f"{t.id:<18} {t.title:<28} {kind:<7} {steps}")
    out = {"tasks": [t.id for t in specs], "count": len(specs)}
    return out | ({"scene": s.id, "proposed": bool(s.propose_steps)} if cfg.scene else {})
