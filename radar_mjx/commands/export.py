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

`--cameras front,wrist` re-simulates each episode from its replay record (MuJoCo C, as
`radar-mjx replay` does) and renders every control step: `front` is the scene camera, `wrist` a
camera added on the hand looking along the fingers, `front_left` the scene's second camera. An
image shows the state at the end of its control step; observation.state and the poses come from
the sensors, which MuJoCo evaluates at the start of the step's last physics substep (5 ms earlier).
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

# --cameras name -> the MJCF camera rendered ("wrist" is added to the hand body at export).
CAMERAS = {"front": "scene", "wrist": "wrist", "front_left": "front_left"}
# The wrist camera in the hand frame: 8 cm off the hand's x axis, looking along the fingers
# (hand +z; a MuJoCo camera looks along its -z, hence the half turn about x), wide angle.
WRIST_POS_M = (0.08, 0.0, 0.0)
WRIST_QUAT = (0.0, 1.0, 0.0, 0.0)
WRIST_FOVY_DEG = 80.0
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
    """Render shadows and reflections (as the scene camera does for the VLM); off is ~10x faster
    with software OpenGL (no GPU), measured at 64-224 px."""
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
            given = [f"--{n.replace('_', '-')}" for n in ("image_size", "video_codec", "render_effects")
                     if getattr(self, n) != getattr(defaults, n)]
            if given:
                raise UsageError(f"{', '.join(given)} only apply with --cameras")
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
    return {"format": "lerobot", "export_version": EXPORT_FORMAT_VERSION, "run": run, "episodes": len(rows),
            "episodes_sha256": digest, "cameras": list(cfg.camera_names()),
            "image_size": cfg.image_size if cfg.cameras else None,
            "render_effects": cfg.render_effects if cfg.cameras else None,
            "video_codec": cfg.video_codec if cfg.cameras else None, "points": cfg.points}


def _render_model(ep, cameras: tuple[str, ...]):
    """The episode's scene MjModel for rendering, with the wrist camera added when asked for."""
    import mujoco

    spec = mujoco.MjSpec.from_string(ep.scene_xml)
    if "wrist" in cameras:
        spec.body("hand").add_camera(name=CAMERAS["wrist"], pos=list(WRIST_POS_M), quat=list(WRIST_QUAT),
                                     fovy=WRIST_FOVY_DEG)
    return spec.compile()


def render_episode(ep, cameras: tuple[str, ...], size: int, effects: bool = True) -> dict:
    """camera name -> [T, size, size, 3] uint8: frame t shows the re-simulated state after control step t."""
    import mujoco
    import numpy as np

    from radar_mjx.commands.replay import resimulate
    from radar_mjx.envs import engines, render, tasks

    if ep.replay is None or not ep.scene_xml:
        raise ValueError("no replay record or scene.xml attachment (nothing to render from)")
    _, states, m = resimulate(ep, state_every_k=1)            # states [T + 1, nstate]: before step 0 .. after T-1
    d = mujoco.MjData(m)
    qpos = np.empty((len(states) - 1, m.nq))
    for t, s in enumerate(states[1:]):
        mujoco.mj_setState(m, d, s, engines.FULLPHYSICS)
        qpos[t] = d.qpos
    T = len(qpos)
    mpos = np.broadcast_to(ep.replay.mocap_pos, (T, *ep.replay.mocap_pos.shape))
    mquat = np.broadcast_to(ep.replay.mocap_quat, (T, *ep.replay.mocap_quat.shape))
    rm = _render_model(ep, cameras)
    objects = tasks.get_task(ep.meta["task"]).objects
    out = {}
    for name in cameras:
        with render.WorldRenderer(rm, objects, height=size, width=size, camera=CAMERAS[name],
                                  effects=effects) as r:
            out[name] = r.render(qpos, mpos, mquat).rgb
    return out


def run(cfg: ExportConfig) -> dict:
    from radar_mjx.datasets import lerobot as lr
    from radar_mjx.datasets.episode import EpisodeFormatError, read_episode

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

    cams = tuple(cfg.camera_names())
    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=len(rows), desc="export lerobot", unit="ep", file=sys.stderr)
    writer = None
    try:
        for r in rows:
            path = os.path.join(run_dir, r["file"])
            try:
                ep = read_episode(path)
            except (EpisodeFormatError, OSError) as e:
                raise UsageError(f"RUN: cannot read {r['file']}: {e} (check the run with `radar-mjx runs check`)")
            try:
                if writer is None:
                    schema = lr.Schema.for_episode(ep, points=cfg.points, cameras=tuple(
                        lr.Camera(c, cfg.image_size, cfg.image_size) for c in cams))
                    writer = lr.LeRobotWriter(out, schema, video=lr.VideoOptions(codec=cfg.video_codec))
                images = render_episode(ep, cams, cfg.image_size, cfg.render_effects) if cams else {}
                writer.add_episode(lr.episode_columns(ep, writer.schema), lr.frame_tasks(ep), images,
                                   lr.episode_record(ep, r))
            except ValueError as e:
                raise UsageError(f"RUN: {r['file']}: {e}")
            if bar is not None:
                bar.update(1)
        prov = {"request": req, "source_episode_indices": [r["episode_index"] for r in rows]}
        summary = writer.finalize(prov | {"summary": {"episodes": len(rows), "frames": writer.frames}},
                                  replace=True)
    except BaseException:
        if writer is not None:
            writer.discard()
        raise
    finally:
        if bar is not None:
            bar.close()
    return {**summary, "run": run_dir, "selected": len(rows), "of": total, "skipped": False}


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
