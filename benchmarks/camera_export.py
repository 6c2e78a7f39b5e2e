"""Camera export speed, old loop vs new, on the same episodes (issue 24 item 7).

    python benchmarks/camera_export.py                          # makes its own small cpu run first
    python benchmarks/camera_export.py --run runs/r0 --episodes 12 --modes legacy,fast --repeats 2
    python benchmarks/camera_export.py --modes legacy,full,fast,off --image-size 224

Exports `--cameras front,wrist` (`--image-size`, default 128) of a run's first `--episodes` stored
episodes, once per mode, each into its own folder, in this one process, one mode after another
(the order of --modes, reversed on every other repeat, so a change of machine load hits both):
- legacy: the export loop as it was before export_cameras: one process; per episode a
  re-simulation and one renderer per camera made for it (`export.render_episode`), the scene
  camera's effects, encoding in the same loop;
- full: `export lerobot --render-quality full`: render workers, one renderer per process (the
  same frames as legacy: checked below through the decoded videos);
- fast: the default export (`--render-quality fast`);
- off: `--no-render-effects`.
Render workers: `--render-workers` (-1: the export's default, one per CPU).

Per mode and repeat: wall s, CPU s (this process and its joined children, i.e. the render
workers), s per episode, camera frames/s (frames x cameras / wall), and per camera the mean and
max |difference| (of 255) of its decoded video from legacy's decoded video: 0 for `full`. Then, on
the first episode, each mode's raw frames against the reference renderer's, beside the codec's own
error (legacy's decoded video against the same raw frames). Also the
OpenGL renderer string (llvmpipe: software; a GPU's name: EGL on the GPU), MUJOCO_GL and the
load average around each mode (compare modes only within one run). Without `--run`, a small
`generate` run is made first on the cpu engine with JAX on the CPU (container_block, 4 worlds,
seed 0, 12 episodes: the same episodes on any machine up to floating point). A bare GPU machine
runs it unchanged (`. benchmarks/device_setup.sh` with `bash benchmarks/device_wheels.sh camera`);
headless, the CLI's rule picks EGL. Prints a table and writes JSON (`--out`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")   # the made run's executor and the replays run on the CPU

from _common import environment, write_json  # noqa: E402

GEN_ARGS = ["--worlds", "4", "--task", "container_block", "--engine", "cpu", "--seed", "0", "--duration-s", "0",
            "--max-control-steps", "20000", "--no-report", "--no-progress"]
CAMS = ("front", "wrist")
MODES = ("legacy", "full", "fast", "off")


def make_run(out: str, episodes: int) -> str:
    from radar_mjx import cli

    if cli.main(["generate", *GEN_ARGS, "--episodes", str(episodes), "--out", out]) != 0:
        sys.exit("camera_export: the generate run failed")
    return out


def gl_info() -> dict:
    """The OpenGL vendor and renderer of a context like the export's (llvmpipe = software)."""
    import mujoco
    from OpenGL import GL

    from radar_mjx.envs import headless

    r = headless.make_renderer(mujoco.MjModel.from_xml_string("<mujoco/>"), 64, 64)
    try:
        get = lambda k: GL.glGetString(k).decode(errors="replace")  # noqa: E731
        return {"backend": headless.active_backend(), "vendor": get(GL.GL_VENDOR), "renderer": get(GL.GL_RENDERER),
                "version": get(GL.GL_VERSION)}
    finally:
        r.close()


def export_legacy(run: str, rows: list[dict], out: str, size: int) -> None:
    """The export loop before export_cameras (the reference renderer, full effects, one process)."""
    from radar_mjx.commands.export import render_episode
    from radar_mjx.datasets import lerobot as lr
    from radar_mjx.datasets.episode import read_episode

    writer = None
    for r in rows:
        ep = read_episode(os.path.join(run, r["file"]))
        if writer is None:
            schema = lr.Schema.for_episode(ep, points=False, cameras=tuple(lr.Camera(c, size, size) for c in CAMS))
            writer = lr.LeRobotWriter(out, schema, video=lr.VideoOptions())
        images = render_episode(ep, CAMS, size, effects=True)
        writer.add_episode(lr.episode_columns(ep, writer.schema), lr.frame_tasks(ep), images, lr.episode_record(ep, r))
    writer.finalize({"benchmark": "legacy"}, replace=True)


def export_new(run: str, where: str, out: str, size: int, mode: str, workers: int) -> None:
    from radar_mjx.commands import export

    cfg = export.ExportConfig(format="lerobot", run=run, out=out, where=where, cameras=",".join(CAMS),
                              image_size=size, render_effects=mode != "off",
                              render_quality="full" if mode == "full" else "fast", render_workers=workers,
                              overwrite=True, progress=False)
    cfg.validate()
    export.run(cfg)


def decoded(out: str, cam: str):
    """Every frame ([H, W, 3] uint8) of a camera's videos, files in order, one at a time."""
    import av

    d = os.path.join(out, "videos", f"observation.images.{cam}")
    for f in sorted(os.path.join(r, f) for r, _, fs in os.walk(d) for f in fs if f.endswith(".mp4")):
        with av.open(f) as c:
            for fr in c.decode(video=0):
                yield fr.to_ndarray(format="rgb24")


def measure(mode: str, args, run: str, rows: list[dict], where: str, out: str) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    load0, t0, c0 = os.getloadavg()[0], time.perf_counter(), os.times()
    if mode == "legacy":
        export_legacy(run, rows, out, args.image_size)
    else:
        export_new(run, where, out, args.image_size, mode, args.render_workers)
    wall, c1 = time.perf_counter() - t0, os.times()
    cpu = (c1.user - c0.user) + (c1.system - c0.system) + (c1.children_user - c0.children_user) \
        + (c1.children_system - c0.children_system)
    frames = sum(r["num_steps"] for r in rows)
    return {"mode": mode, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "s_per_episode": round(wall / len(rows), 3),
            "cpu_s_per_episode": round(cpu / len(rows), 3), "camera_frames_per_s": round(frames * len(CAMS) / wall, 1),
            "load_avg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)]}


def video_difference(out: str, ref: str) -> dict:
    """Per camera: mean and max |difference| (of 255) of out's decoded frames from ref's; None if counts differ."""
    import itertools

    import numpy as np

    diff = {}
    for cam in CAMS:
        total, n, worst, same_count = 0.0, 0, 0, True
        for a, b in itertools.zip_longest(decoded(out, cam), decoded(ref, cam)):
            if a is None or b is None:
                same_count = False
                break
            e = np.abs(a.astype(np.int16) - b)
            total, n, worst = total + float(e.mean()), n + 1, max(worst, int(e.max()))
        diff[cam] = {"mean": round(total / n, 4), "max": worst} if same_count and n else {"mean": None, "max": None}
    return diff


def error_stats(a, b) -> dict:
    """|a - b| of two [..., H, W, 3] uint8 stacks: mean (of 255), 99.9th percentile and fraction > 16 of a pixel's worst channel."""
    import numpy as np

    e = np.abs(a.astype(np.int16) - b)
    px = e.max(-1)
    return {"mean": round(float(e.mean()), 3), "p99_9": float(np.percentile(px, 99.9)),
            "frac_over_16": round(float((px > 16).mean()), 5)}


def frame_check(run: str, row: dict, size: int, modes: list[str], legacy_out: str) -> dict:
    """The first episode's raw frames of each mode against the reference renderer's (`full` effects), and
    the codec's own error: legacy's decoded video against the same reference frames."""
    import itertools

    import numpy as np

    from radar_mjx.commands.export import render_episode
    from radar_mjx.commands.export_cameras import CameraRenderer, RenderSettings
    from radar_mjx.datasets.episode import read_episode

    ep = read_episode(os.path.join(run, row["file"]))
    ref = render_episode(ep, CAMS, size, effects=True)
    out = {}
    if os.path.isdir(legacy_out):
        out["codec_error_of_legacy"] = {c: error_stats(np.stack(list(itertools.islice(decoded(legacy_out, c),
                                                                                       ep.num_steps))), ref[c])
                                        for c in CAMS}
    for mode in (m for m in modes if m != "legacy"):
        settings = RenderSettings(CAMS, size, mode != "off", "full" if mode == "full" else "fast")
        with CameraRenderer(settings) as r:
            frames = r.render(ep)
        out[mode] = {c: error_stats(frames[c], ref[c]) for c in CAMS}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", default="", help="run folder whose episodes are exported (default: make one)")
    ap.add_argument("--episodes", type=int, default=12, help="the run's first N stored episodes")
    ap.add_argument("--modes", default="legacy,fast", help=f"comma-separated, of {', '.join(MODES)}")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--render-workers", type=int, default=-1, help="-1: the export's default (one per CPU)")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        ap.error(f"--modes: give some of {', '.join(MODES)}")

    from radar_mjx.commands import export
    from radar_mjx.commands.export import render_workers, select_rows
    from radar_mjx.envs import headless

    headless.prefer_headless()
    tmp = tempfile.mkdtemp(prefix="camera_export_")
    try:
        run = os.path.abspath(args.run or make_run(os.path.join(tmp, "run"), args.episodes))
        rows = select_rows(run, "")[0][:args.episodes]
        where = "episode_index=" + "|".join(str(r["episode_index"]) for r in rows)
        gl = gl_info()
        kind = "gpu" if "llvmpipe" not in gl["renderer"] and "softpipe" not in gl["renderer"] else "cpu"
        out_json = args.out or f"benchmarks/results/camera_export_{kind}.json"
        workers = render_workers(export.ExportConfig(format="lerobot", run=run, cameras=",".join(CAMS),
                                                     image_size=args.image_size,
                                                     render_workers=args.render_workers), rows)
        result = {"environment": environment(), "gl": gl, "mujoco_gl": os.environ.get("MUJOCO_GL", ""),
                  "run": run, "episodes": len(rows), "frames": sum(r["num_steps"] for r in rows),
                  "cameras": list(CAMS), "image_size": args.image_size, "render_workers": workers, "rows": []}
        print(f"{len(rows)} episodes, {result['frames']} frames x {len(CAMS)} cameras at {args.image_size} px; "
              f"GL: {gl['renderer']} ({gl['backend']}); render workers {workers}", flush=True)
        for rep in range(args.repeats):
            for mode in (modes if rep % 2 == 0 else modes[::-1]):
                row = measure(mode, args, run, rows, where, os.path.join(tmp, f"ds_{mode}"))
                if mode != "legacy" and "legacy" in modes and os.path.isdir(os.path.join(tmp, "ds_legacy")):
                    row["video_diff_from_legacy"] = video_difference(os.path.join(tmp, f"ds_{mode}"),
                                                                     os.path.join(tmp, "ds_legacy"))
                row["repeat"] = rep
                result["rows"].append(row)
                print(f"  {mode:<7} rep {rep}: {row['s_per_episode']:8.2f} s/episode  {row['cpu_s_per_episode']:8.2f} "
                      f"CPU-s/episode  {row['camera_frames_per_s']:8.1f} camera frames/s  load {row['load_avg_1min']}"
                      f"  {row.get('video_diff_from_legacy', '')}", flush=True)
                write_json(out_json, result)
        result["raw_frames_vs_reference"] = frame_check(run, rows[0], args.image_size, modes,
                                                        os.path.join(tmp, "ds_legacy"))
        print("first episode's raw frames against the reference renderer (mean, p99.9, fraction > 16 of 255):")
        for k, v in result["raw_frames_vs_reference"].items():
            print(f"  {k:<22} " + "  ".join(f"{c}: {d['mean']}, {d['p99_9']}, {d['frac_over_16']}" for c, d in v.items()))
        by = {m: [r for r in result["rows"] if r["mode"] == m] for m in modes}
        if "legacy" in by:
            base = sum(r["wall_s"] for r in by["legacy"])
            result["speedup_vs_legacy"] = {m: round(base / sum(r["wall_s"] for r in rs), 2) for m, rs in by.items()}
            print("speed-up vs legacy (wall, summed over repeats):", result["speedup_vs_legacy"])
        write_json(out_json, result)
        print("wrote", out_json)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
