"""`radar-mjx export lerobot RUN --out DIR`: a run's stored episodes as a LeRobot v3.0 dataset.

    radar-mjx export lerobot runs/r0 --out datasets/r0                       # state, EE pose, action, tasks
    radar-mjx export lerobot runs/r0 --out datasets/r0_dual --where storage=D # dual-stored episodes only
    radar-mjx export lerobot runs/r0 --out datasets/r0_cam --cameras front,wrist --image-size 128 --points

Each stored episode (manifest order; `--where` filters as in `radar-mjx runs drop`) becomes one
LeRobot episode whose frames are its control steps (fps = the control rate): observation.state
(arm joints + finger opening), observation.ee_pose and action (EE target + gripper), the command
of the current subtask as the frame's task, and per episode the factory's outcome (kind, D/E
storage, VQA verdict, held ground truth; columns `radar/*` of meta/episodes). Layout and
features: radar_mjx.datasets.lerobot.

`--cameras front,wrist` re-simulates each episode once from its replay record (MuJoCo C, as
`radar-mjx replay` does) and renders every control step: `front` is the scene camera, `wrist` a
camera added on the hand looking along the fingers, `front_left` the scene's second camera. An
image shows the state at the end of its control step; observation.state and the poses come from
the sensors, which MuJoCo evaluates at the start of the step's last physics substep (5 ms earlier).
Episodes are rendered by `--render-workers` processes (default: one per CPU), each reusing one
renderer for all its episodes and cameras; `--render-quality fast` (default) sizes the shadow map
and the geometry's detail to the image and skips the table's faint reflections, `full` renders what
the scene camera shows the VLM (radar_mjx.commands.export_cameras).
Episodes of the `mjx` engine are rendered from their MuJoCo C re-simulation, which drifts from the
recorded trajectory by what `radar-mjx replay` reports for them (cpu episodes replay exactly).
Videos are mp4 (libsvtav1 by default, as LeRobot encodes them). `--points` adds the segmented
point cloud (the latest stored one per frame, padded to a fixed size with a mask).

Writing is atomic: everything goes to `DIR.tmp-<pid>` and is renamed to DIR at the end. A re-run
with the same request finds DIR complete and skips (a killed export leaves only the temporary
folder, which the next one deletes and redoes); DIR made from other episodes or options is
refused unless `--overwrite`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import sys
from typing import Annotated, Literal

import tyro

from radar_mjx.errors import EnvironmentProblem, UsageError

from radar_mjx.commands.export_cameras import CAMERAS, QUALITIES, RenderSettings

EXPORT_FORMAT_VERSION = 1      # of radar_mjx's export (meta/radar_export.json); bump when its content changes


@dataclasses.dataclass(frozen=True)
class ExportConfig:
    """Export a run's stored episodes to a training dataset format."""

    format: Annotated[Literal["lerobot"], tyro.conf.Positional]
    """Dataset format: `lerobot` (LeRobot v3.0: parquet + mp4, lerobot >= 0.4)."""
    run: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """The run folder to export."""
    out: str = ""
    """The dataset folder (default: RUN/lerobot)."""
    where: str = ""
    """Export only the episodes this filter selects, e.g. `kind=forward,storage=D` (the syntax of
    `radar-mjx runs drop --where`); empty: every stored episode."""
    cameras: str = ""
    """Comma-separated camera streams rendered from the replay record: front, wrist, front_left."""
    image_size: int = 128
    """Height and width of the rendered images, pixels (even, 64..1024)."""
    render_effects: bool = True
    """Render shadows (and with `--render-quality full` reflections, as the scene camera does for the
    VLM); off: a flatter, brighter look, ~1.6x less CPU than `fast` with software OpenGL."""
    render_quality: Literal["fast", "full"] = "fast"
    """With effects: `fast` sizes the shadow map, the round geoms' slices and the table's lighting quads
    to the image and leaves out the table's reflections (~3.7x less CPU with software OpenGL at 128
    px; under 1 of 255 from `full`, below the codec's error); `full` renders exactly what the scene
    camera shows the VLM."""
    render_workers: int = -1
    """Processes rendering episodes in parallel (-1: one per CPU, at most one per episode and as many
    as a quarter of the RAM holds frames for; 0: in this process). The dataset is the same for any number."""
    video_codec: Literal["libsvtav1", "h264", "hevc"] = "libsvtav1"
    """mp4 codec of the camera streams (LeRobot's default is libsvtav1)."""
    points: bool = False
    """Add the segmented point cloud per frame (observation.points [P, 3] + a mask and object ids)."""
    overwrite: bool = False
    """Write the dataset again even if DIR exists (complete or made from other episodes or options)."""
    progress: bool = True
    """Show a progress bar on stderr."""

    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.strip() for c in self.cameras.split(",") if c.strip())

    def out_dir(self) -> str:
        return os.path.abspath(self.out or os.path.join(self.run, "lerobot"))

    def validate(self) -> None:
        run = os.path.abspath(self.run)
        if not os.path.isfile(os.path.join(run, "config.json")) or not os.path.isfile(os.path.join(run, "manifest.jsonl")):
            raise UsageError(f"RUN: {self.run!r} is not a run folder (no config.json and manifest.jsonl)")
        if self.where:
            from radar_mjx.commands.runs import parse_where

            parse_where(self.where)
        names = self.camera_names()
        unknown = [c for c in names if c not in CAMERAS]
        if unknown:
            raise UsageError(f"--cameras: unknown camera(s) {unknown}; known: {', '.join(CAMERAS)}")
        if len(set(names)) != len(names):
            raise UsageError(f"--cameras: {self.cameras!r} names a camera twice")
        if not names:
            defaults = ExportConfig(format=self.format, run=self.run)
            given = [f"--{n.replace('_', '-')}" for n in ("image_size", "video_codec", "render_effects",
                                                           "render_quality", "render_workers")
                     if getattr(self, n) != getattr(defaults, n)]
            if given:
                raise UsageError(f"{', '.join(given)} only apply with --cameras")
        if self.render_quality not in QUALITIES:
            raise UsageError(f"--render-quality must be one of {', '.join(QUALITIES)}, got {self.render_quality!r}")
        if self.render_workers < -1:
            raise UsageError(f"--render-workers must be -1 (one per CPU), 0 (this process) or more, "
                             f"got {self.render_workers}")
        if not (64 <= self.image_size <= 1024 and self.image_size % 2 == 0):
            raise UsageError(f"--image-size must be an even number of pixels in 64..1024, got {self.image_size}")
        out = self.out_dir()
        if out == run or out.startswith(os.path.join(run, "episodes") + os.sep) or run.startswith(out + os.sep):
            raise UsageError(f"--out {out!r} would overwrite the run itself; give a folder outside it or RUN/lerobot")
        if os.path.exists(out) and not os.path.isdir(out):
            raise UsageError(f"--out {out!r} exists and is not a folder")
        if names:
            from radar_mjx.datasets.lerobot.video import require_av

            try:
                require_av()
            except ImportError as e:
                raise EnvironmentProblem(f"--cameras: {e}") from None


def select_rows(run: str, where: str) -> tuple[list[dict], int]:
    """(the manifest rows `where` selects, in manifest order; the manifest's row count)."""
    from radar_mjx.commands.runs import matches, parse_where
    from radar_mjx.datasets.ledger import MANIFEST, read_jsonl

    rows, _ = read_jsonl(os.path.join(run, MANIFEST))
    if not where:
        return rows, len(rows)
    tests = parse_where(where)
    return [r for r in rows if matches(r, tests)], len(rows)


def request(cfg: ExportConfig, run: str, rows: list[dict]) -> dict:
    """What an export is made of: the source episodes (by sha256) and every option that changes its content."""
    digest = hashlib.sha256("\n".join(f"{r['file']} {r.get('sha256', '')}" for r in rows).encode()).hexdigest()
    req = {"format": "lerobot", "export_version": EXPORT_FORMAT_VERSION, "run": run, "episodes": len(rows),
           "episodes_sha256": digest, "cameras": list(cfg.camera_names()),
           "image_size": cfg.image_size if cfg.cameras else None,
           "render_effects": cfg.render_effects if cfg.cameras else None,
           "video_codec": cfg.video_codec if cfg.cameras else None, "points": cfg.points}
    if cfg.cameras and cfg.render_effects:      # only then does the preset change the frames
        req["render_quality"] = cfg.render_quality
    return req


def render_episode(ep, cameras: tuple[str, ...], size: int, effects: bool = True) -> dict:
    """camera name -> [T, size, size, 3] uint8: frame t shows the re-simulated state after control step t.

    The reference renderer (what the export did before export_cameras): a WorldRenderer per camera,
    made for this episode, with the scene camera's effects (`full`). Tests compare the export with it."""
    import mujoco
    import numpy as np

    from radar_mjx.commands.export_cameras import render_model, replay_states
    from radar_mjx.commands.replay import episode_objects
    from radar_mjx.envs import engines, render

    states = replay_states(ep)                                 # [T, nstate]: after steps 0 .. T-1
    m = mujoco.MjModel.from_xml_string(ep.scene_xml)
    d = mujoco.MjData(m)
    qpos = np.empty((len(states), m.nq))
    for t, s in enumerate(states):
        mujoco.mj_setState(m, d, s, engines.FULLPHYSICS)
        qpos[t] = d.qpos
    T = len(qpos)
    mpos = np.broadcast_to(ep.replay.mocap_pos, (T, *ep.replay.mocap_pos.shape))
    mquat = np.broadcast_to(ep.replay.mocap_quat, (T, *ep.replay.mocap_quat.shape))
    rm = render_model(ep.scene_xml, cameras)
    objects = episode_objects(ep)
    out = {}
    for name in cameras:
        with render.WorldRenderer(rm, objects, height=size, width=size, camera=CAMERAS[name],
                                  effects=effects) as r:
            out[name] = r.render(qpos, mpos, mquat).rgb
    return out


def run(cfg: ExportConfig) -> dict:
    from radar_mjx.datasets import lerobot as lr

    run_dir = os.path.abspath(cfg.run)
    out = cfg.out_dir()
    rows, total = select_rows(run_dir, cfg.where)
    if not rows:
        raise UsageError(f"--where {cfg.where!r} selects none of the run's {total} episodes" if cfg.where
                         else f"RUN: {run_dir} has no stored episodes (manifest.jsonl is empty)")
    req = request(cfg, run_dir, rows)
    lr.remove_stale_temporaries(out)
    if os.path.exists(out) and os.listdir(out):
        prov = lr.read_provenance(out)
        if prov is not None and prov.get("request") == req and not cfg.overwrite:
            return {"out": out, "skipped": True, "reason": "complete: the same episodes and options",
                    "episodes": prov["summary"]["episodes"], "frames": prov["summary"]["frames"]}
        if not cfg.overwrite:
            what = "an export of other episodes or options" if prov is not None else "not a radar-mjx export"
            raise UsageError(f"--out {out!r} exists ({what}); pass --overwrite to replace it")

    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(rows), desc="export lerobot", unit="ep", file=sys.stderr)
    try:
        summary = _write(cfg, run_dir, out, rows, req, bar)
    finally:
        if bar is not None:
            bar.close()
    workers = {"render_workers": render_workers(cfg, rows)} if cfg.cameras else {}
    return {**summary, **workers, "run": run_dir, "selected": len(rows), "of": total, "skipped": False}


def render_workers(cfg: ExportConfig, rows: list[dict]) -> int:
    """The render worker processes of an export of `rows` (0: none, rendered in this process)."""
    from radar_mjx.commands import export_cameras

    if cfg.render_workers >= 0:
        return cfg.render_workers
    steps = max((int(r.get("num_steps", 0)) for r in rows), default=0)
    return export_cameras.default_workers(len(rows), steps * len(cfg.camera_names()) * cfg.image_size ** 2 * 3)


def _frames(cfg: ExportConfig, run_dir: str, rows: list[dict]):
    """The camera frames of each row's episode, in row order (an iterator of dicts; None: no cameras)."""
    from radar_mjx.commands import export_cameras

    cams = cfg.camera_names()
    if not cams:
        return None
    settings = RenderSettings(cams, cfg.image_size, cfg.render_effects, cfg.render_quality)
    return export_cameras.render_episodes([os.path.join(run_dir, r["file"]) for r in rows], settings,
                                          render_workers(cfg, rows))


def _write(cfg: ExportConfig, run_dir: str, out: str, rows: list[dict], req: dict, bar) -> dict:
    """Write every row's episode into `out` (atomically: see the module docstring); the writer's summary."""
    from radar_mjx.datasets import lerobot as lr
    from radar_mjx.datasets.episode import EpisodeFormatError, read_episode

    cams = cfg.camera_names()
    writer = None
    frames = _frames(cfg, run_dir, rows)
    try:
        for r in rows:
            try:
                ep = read_episode(os.path.join(run_dir, r["file"]))
            except (EpisodeFormatError, OSError) as e:
                raise UsageError(f"RUN: cannot read {r['file']}: {e} (check the run with `radar-mjx runs check`)")
            try:
                if writer is None:
                    schema = lr.Schema.for_episode(ep, points=cfg.points, cameras=tuple(
                        lr.Camera(c, cfg.image_size, cfg.image_size) for c in cams))
                    writer = lr.LeRobotWriter(out, schema, video=lr.VideoOptions(codec=cfg.video_codec))
                images = next(frames) if frames is not None else {}
                writer.add_episode(lr.episode_columns(ep, writer.schema), lr.frame_tasks(ep), images,
                                   lr.episode_record(ep, r))
            except ValueError as e:
                raise UsageError(f"RUN: {r['file']}: {e}")
            if bar is not None:
                bar.update(1)
        prov = {"request": req, "source_episode_indices": [r["episode_index"] for r in rows]}
        return writer.finalize(prov | {"summary": {"episodes": len(rows), "frames": writer.frames}}, replace=True)
    except BaseException:
        if writer is not None:
            writer.discard()
        raise
    finally:
        if frames is not None:
            frames.close()          # ends the render workers (at once if episodes are still in flight)


def export_run(run_dir: str, out: str = "", *, replace_stale: bool = True) -> dict:
    """`generate --export lerobot`: export a finished run with the default options. replace_stale: an
    earlier export of this run made from other episodes (the run was resumed or edited) is replaced."""
    from radar_mjx.datasets import lerobot as lr

    cfg = ExportConfig(format="lerobot", run=run_dir, out=out, progress=False)
    cfg.validate()
    run_abs = os.path.abspath(run_dir)
    prov = lr.read_provenance(cfg.out_dir()) if os.path.isdir(cfg.out_dir()) else None
    stale = (prov is not None and prov.get("request", {}).get("run") == run_abs
             and prov["request"] != request(cfg, run_abs, select_rows(run_abs, "")[0]))
    return run(dataclasses.replace(cfg, overwrite=replace_stale and stale))
