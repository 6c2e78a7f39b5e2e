"""`radar-mjx library list|show|record|import`: the affordance library of recorded demos.

    radar-mjx library list --skill pick_place
    radar-mjx library show pick_place-container_cup-forward0-s100w0
    radar-mjx library import my_demo.mcap --root my_library
    radar-mjx library record --root my_library --demos-per-variant 2 --seed 100
    radar-mjx library record --scene my_scene.toml --root my_library [--task open_lid.cabinet]
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal

import tyro

from radar_mjx.errors import UsageError


@dataclasses.dataclass(frozen=True)
class LibraryConfig:
    action: Annotated[Literal["list", "show", "record", "import"], tyro.conf.Positional]
    """list | show DEMO_ID | record | import FILE.mcap"""
    target: Annotated[str, tyro.conf.Positional] = ""
    """Demo id (show) or demo file (import)."""
    root: str = ""
    """Library folder (default: the shipped library inside the package)."""
    skill: str = ""
    """list: only this skill."""
    shape: str = ""
    """list: only objects of this shape (e.g. cuboid, cylinder, slab, box)."""
    demos_per_variant: int = 2
    """record: demos per skill variant (each from its own seeded world)."""
    seed: int = 100
    """record: spawn seed of the recording worlds."""
    scene: str = ""
    """record: a scene file whose atomic tasks the scripted experts demonstrate (forward and LIFO reverse),
    into --root (required; a new root starts with a copy of the shipped demos)."""
    task: str = ""
    """record --scene: only these of the scene's atomic tasks (comma-separated ids, see `radar-mjx tasks --scene`)."""

    def validate(self) -> None:
        if self.action in ("show", "import") and not self.target:
            raise UsageError(f"library {self.action} needs a {'demo id' if self.action == 'show' else 'file'}")
        if self.action == "record" and self.demos_per_variant <= 0:
            raise UsageError(f"--demos-per-variant must be positive, got {self.demos_per_variant}")
        if (self.scene or self.task) and self.action != "record":
            raise UsageError("--scene and --task are options of `library record`")
        if self.task and not self.scene:
            raise UsageError("--task needs --scene (the ten tasks' demos are recorded all together)")
        if self.scene and not self.root:
            raise UsageError("library record --scene needs --root: the shipped library stays as it ships")


def run(cfg: LibraryConfig) -> dict:
    from radar_mjx.datasets.library import DEFAULT_ROOT, Library, LibraryError

    root = cfg.root or DEFAULT_ROOT
    if cfg.action == "record":
        from radar_mjx.library_record import RecordConfig, record_library, scene_sources

        rc = RecordConfig(root=root, demos_per_variant=cfg.demos_per_variant, seed=cfg.seed)
        if not cfg.scene:
            return record_library(rc)
        from radar_mjx.envs import scene_file

        try:
            sources = scene_sources(scene_file.load(cfg.scene), [t for t in cfg.task.split(",") if t.strip()])
        except (scene_file.SceneError, ValueError) as e:
            raise UsageError(str(e)) from None
        return record_library(rc, sources, seed_library=Library.load(DEFAULT_ROOT))
    try:
        lib = Library.load(root)
    except LibraryError as e:
        raise UsageError(str(e)) from None
    for err in lib.errors:
        print(f"skipped: {err}")
    if cfg.action == "list":
        rows = lib.list(skill=cfg.skill or None, shape=cfg.shape or None)
        for d in rows:
            print(f"{d.id:<52} {d.skill:<10} {d.obj_kind:<7} -> {d.dest_kind:<9} {d.num_steps:>4} steps  {d.text}")
        return {"root": lib.root, "demos": len(rows), "skills": sorted({d.skill for d in rows}), "errors": len(lib.errors)}
    if cfg.action == "show":
        try:
            d = lib.info(cfg.target)
        except KeyError as e:
            raise UsageError(str(e)) from None
        ep = lib.episode(d.id)
        print(f"{d.id}: {d.text}")
        print(f"  skill {d.skill}, object {d.obj} ({d.obj_kind}, {d.obj_shape}) -> {d.dest or 'initial'} ({d.dest_kind})")
        print(f"  {ep.num_steps} steps over {ep.time_s[-1]:.2f} s, {len(ep.points_step)} clouds of {ep.num_points} points")
        for o in ep.meta["objects"]:
            print(f"  object {o['id']}: {o['label']} / {o['shape']}")
        return {"id": d.id, "skill": d.skill, "task": d.task, "num_steps": ep.num_steps, "file": lib.path(d.id)}
    try:
        info = lib.add(cfg.target)
    except LibraryError as e:
        raise UsageError(str(e)) from None
    return {"imported": info.id, "skill": info.skill, "root": lib.root, "demos": len(lib)}
