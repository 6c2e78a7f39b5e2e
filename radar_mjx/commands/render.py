"""`radar-mjx render TASK --out FILE.png`: render a task's seeded initial scene headless.

Without a display the EGL backend is chosen (override with MUJOCO_GL=osmesa).

    radar-mjx render container_cup --out scene.png --seed 3
"""

from __future__ import annotations

import dataclasses
import os
from typing import Annotated

import tyro

from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    task: Annotated[str, tyro.conf.Positional] = ""
    """Task id (see `radar-mjx tasks`)."""
    scene: str = ""
    """A scene file to render instead of a task (its objects at a seeded layout)."""
    out: str = "scene.png"
    """Output PNG path; written atomically (temp file, then rename)."""
    seed: int = 0
    """Spawn seed."""
    width: int = 640
    height: int = 480
    camera: str = "scene"
    """MJCF camera name."""

    def validate(self) -> None:
        from radar_mjx.envs import tasks

        if bool(self.task) == bool(self.scene):
            raise UsageError("give a TASK id or --scene FILE (one of them)")
        if self.scene:
            from radar_mjx.config import load_scene_file

            load_scene_file(self.scene)
        elif self.task not in tasks.TASKS:
            raise UsageError(f"--task: unknown task {self.task!r}; known tasks: {', '.join(tasks.TASK_IDS)}")
        if self.width <= 0 or self.height <= 0:
            raise UsageError(f"--width/--height must be positive, got {self.width}x{self.height}")
        if not self.out.lower().endswith(".png"):
            raise UsageError(f"--out must be a .png file, got {self.out!r}")


def run(cfg: RenderConfig) -> dict:
    from radar_mjx.envs import headless

    headless.prefer_headless()
    import mujoco
    from PIL import Image

    from radar_mjx.envs import scene, spawn, tasks

    if cfg.scene:
        from radar_mjx.config import load_scene_file

        t = load_scene_file(cfg.scene).base
    else:
        t = tasks.get_task(cfg.task)
    m, info, _ = scene.build_scene(t.objects)
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, cfg.width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, cfg.height)
    qpos, mpos, mquat = spawn.initial_state(t, info, spawn.sample_layouts(t, spawn.world_keys(cfg.seed, 1)))
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos[0], mpos[0], mquat[0]
    mujoco.mj_forward(m, d)
    r = headless.make_renderer(m, cfg.height, cfg.width)
    try:
        r.update_scene(d, camera=cfg.camera)
        rgb = r.render()
    finally:
        r.close()
    out = os.path.abspath(cfg.out)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    tmp = out + ".tmp.png"
    Image.fromarray(rgb).save(tmp)
    os.replace(tmp, out)
    return {"task": cfg.task or t.id, "seed": cfg.seed, "out": out, "width": cfg.width, "height": cfg.height}
