"""Shared helpers of the benchmark scripts: atomic JSON output, the machine/version record, comma-list
flags and seeded worlds of a task on an engine."""

from __future__ import annotations

import os
import platform
import sys


def write_json(path: str, obj: dict) -> None:
    """Atomic JSON write (rewritten after every row, so a killed run keeps what it measured)."""
    from radar_mjx.datasets.files import write_json_atomic

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    write_json_atomic(path, obj)


def environment() -> dict:
    """Machine, devices and versions, recorded beside every result."""
    import jax
    import mujoco

    return {"machine": platform.node(), "processor": platform.processor(), "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "jax_backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "mujoco": mujoco.__version__, "python": sys.version.split()[0]}


def finish(path: str, out: dict) -> int:
    """Write the results and end the output with its one-line JSON summary; the exit status (0)."""
    import json

    write_json(path, out)
    print(json.dumps({"out": path, "rows": len(out.get("rows", ()))}))
    return 0


def int_list(ap, value: str, flag: str) -> list[int]:
    """A comma list of integers from a command-line value; a malformed one exits 2 naming the flag."""
    try:
        return [int(x) for x in value.split(",")]
    except ValueError:
        ap.error(f"{flag} must be a comma list of integers, got {value!r}")


def seeded_worlds(task_id: str, engine_name: str, w: int, seed: int):
    """W seeded worlds of a registry task on an engine: (task, model, SceneInfo, engine, SimInit)."""
    from radar_mjx.envs import engines, scene, spawn, tasks

    t = tasks.get_task(task_id)
    m, info, _ = scene.build_scene(t.objects)
    eng = engines.make_engine(engine_name, m, w)
    return t, m, info, eng, spawn.seeded_init(t, info, spawn.world_keys(seed, w))
