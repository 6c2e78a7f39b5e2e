"""`radar-mjx tasks`: list the ten RADAR tasks, one line each.

    radar-mjx tasks
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class TasksConfig:
    """List the task registry (id, title, forward plan length, objects)."""


def run(cfg: TasksConfig) -> dict:
    from radar_mjx.envs import tasks

    for t in tasks.TASKS.values():
        kind = "atomic" if t.atomic else f"{len(t.forward)}-step"
        steps = " -> ".join(f"{s.skill}({s.obj}{', ' + s.dest if s.dest else ''})" for s in t.forward)
        print(f"{t.id:<18} {t.title:<28} {kind:<7} {steps}")
    return {"tasks": list(tasks.TASK_IDS), "count": len(tasks.TASK_IDS)}
