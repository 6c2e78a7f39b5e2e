"""LeRobot's own loader reads our export: `LeRobotDataset(repo_id, root=DIR)` over every frame.

lerobot pins rerun-sdk < 0.27 (ours is >= 0.41) and torch < 2.11, so it gets its own virtual
environment, built once with `pip install lerobot==LEROBOT_VERSION` under
~/.cache/radar-mjx/lerobot-venv-<version> (RADAR_LEROBOT_VENV overrides; ~7.5 min and ~7.5 GB the
first time on the 2-core VM: torch comes with its CUDA libraries from PyPI). Skipped, saying why,
when pip cannot reach the package index. In the default suite (CI runs it); with the environment
cached it takes ~3 min here, most of it the `generate` run.

A child script (lerobot_check.py) runs in that environment and compares each frame with values
this side reads from the MCAP episodes. Video is decoded with LeRobot's `pyav` backend and with
its default `torchcodec` backend; torchcodec needs FFmpeg's shared libraries, which this machine
lacks, so the child is pointed at the FFmpeg 7 libraries inside lerobot's own PyAV wheel.
"""

import fcntl
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_common import read_export

from radar_mjx import cli
from radar_mjx.commands.export import render_episode
from radar_mjx.datasets import lerobot as lr
from radar_mjx.datasets.episode import read_episode
from radar_mjx.datasets.rotations import mat_to_quat_xyzw

LEROBOT_VERSION = "0.4.4"
VENV = Path(os.environ.get("RADAR_LEROBOT_VENV")
            or Path.home() / ".cache" / "radar-mjx" / f"lerobot-venv-{LEROBOT_VERSION}")
MARKER = "radar-mjx-venv.json"       # written last: the environment is complete
FFMPEG_LIBS = "ffmpeg-libs"          # sonames -> the FFmpeg libraries bundled in the venv's PyAV wheel
CHECK = Path(__file__).with_name("lerobot_check.py")
# A real factory run (tests/factory/factory_common.py ARGS): 2 worlds, 4 stored episodes (2 D pairs).
GENERATE = ["--worlds", "2", "--task", "container_block", "--episodes", "2", "--duration-s", "0",
            "--max-control-steps", "6000", "--no-progress", "--engine", "cpu"]
IMAGE_SIZE = 64


def _offline_reason(py: str) -> str | None:
    """Why pip cannot fetch lerobot (one quick download attempt), or None when it can."""
    with tempfile.TemporaryDirectory() as d:
        p = subprocess.run([py, "-m", "pip", "download", "--no-deps", "--retries", "0", "--timeout", "20",
                            "-d", d, f"lerobot=={LEROBOT_VERSION}"], capture_output=True, text=True, timeout=300)
    if p.returncode == 0:
        return None
    return (p.stderr.strip().splitlines() or ["(no message)"])[-1]


def _link_ffmpeg(venv: Path) -> None:
    """venv/ffmpeg-libs/libavcodec.so.61 etc. -> PyAV's bundled copies (what torchcodec dlopens by soname).
    Relative links, remade when broken: the environment is built under a temporary name, then renamed."""
    py = str(venv / "bin" / "python")
    libs = Path(subprocess.run([py, "-I", "-c", "import av, os; print(os.path.dirname(av.__file__) + '.libs')"],
                               capture_output=True, text=True, check=True).stdout.strip())
    out = venv / FFMPEG_LIBS
    if out.is_dir() and any(out.iterdir()) and all(p.exists() for p in out.iterdir()):
        return
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    for f in libs.glob("lib*-*.so.*"):
        name, rest = f.name.split("-", 1)
        if name in ("libavcodec", "libavdevice", "libavfilter", "libavformat", "libavutil", "libswresample",
                    "libswscale"):
            (out / f"{name}.so.{rest.split('.so.')[1].split('.')[0]}").symlink_to(os.path.relpath(f, out))


NEEDS_DISK_GB = 10                   # torch with its CUDA libraries, from PyPI


def lerobot_venv() -> Path:
    """The cached lerobot environment, built on first use (atomically: a temporary folder renamed at the end).

    One builder at a time (a lock file beside it): .ci/run starts a build in the background before
    the suite, and this test, arriving while it runs, waits for it instead of building a second one."""
    if (VENV / MARKER).is_file():
        _link_ffmpeg(VENV)
        return VENV
    VENV.parent.mkdir(parents=True, exist_ok=True)
    free_gb = shutil.disk_usage(VENV.parent).free / 2 ** 30
    if free_gb < NEEDS_DISK_GB:
        pytest.skip(f"not enough disk for lerobot's environment: {free_gb:.1f} GB free at {VENV.parent}, "
                    f"it needs ~{NEEDS_DISK_GB} GB")
    with open(f"{VENV}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (VENV / MARKER).is_file():      # built by the process that held the lock
            _link_ffmpeg(VENV)
            return VENV
        return _build_venv()


def _build_venv() -> Path:
    reason = _offline_reason(sys.executable)
    if reason:
        pytest.skip(f"offline: pip cannot fetch lerobot=={LEROBOT_VERSION} to build {VENV} ({reason})")
    tmp = Path(f"{VENV}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(tmp)], check=True)
    py = str(tmp / "bin" / "python")
    p = subprocess.run([py, "-m", "pip", "install", "-q", f"lerobot=={LEROBOT_VERSION}"], capture_output=True,
                       text=True, timeout=3600)
    if p.returncode:
        shutil.rmtree(tmp, ignore_errors=True)
        pytest.fail(f"pip install lerobot=={LEROBOT_VERSION} failed:\n{p.stderr[-3000:]}")
    freeze = subprocess.run([py, "-m", "pip", "freeze"], capture_output=True, text=True, check=True).stdout
    (tmp / MARKER).write_text(json.dumps({"lerobot": LEROBOT_VERSION, "build_s": round(time.perf_counter() - t0, 1),
                                          "freeze": freeze.splitlines()}, indent=1))
    VENV.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.rename(tmp, VENV)
    except OSError:                 # another process finished first: use its environment
        shutil.rmtree(tmp, ignore_errors=True)
    _link_ffmpeg(VENV)
    return VENV


def _expected(run: str, rows: list[dict], path: str, cameras=(), points: bool = False) -> str:
    """EXPECTED.npz of the rows' episodes, read from the MCAP files (the spec of each feature, not the writer)."""
    cols = {k: [] for k in ("state", "ee_pose", "action", "timestamp", "episode_index", "frame_index",
                            "points", "points_mask")}
    tasks, images = [], {c: [] for c in cameras}
    for i, r in enumerate(rows):
        ep = read_episode(os.path.join(run, r["file"]))
        T = ep.num_steps
        cols["state"].append(np.concatenate([ep.joint_pos[:, :7], ep.gripper[:, None]], 1))
        cols["ee_pose"].append(np.concatenate([ep.ee_pose[:, :3, 3], mat_to_quat_xyzw(ep.ee_pose[:, :3, :3])], 1))
        cols["action"].append(np.concatenate([ep.action_ee[:, :3, 3], mat_to_quat_xyzw(ep.action_ee[:, :3, :3]),
                                              ep.action_grip[:, None]], 1))
        cols["timestamp"].append(np.arange(T) / 50.0)
        cols["episode_index"].append(np.full(T, i))
        cols["frame_index"].append(np.arange(T))
        tasks += lr.frame_tasks(ep)
        if points:
            j = np.searchsorted(ep.points_step, np.arange(T), side="right") - 1
            cols["points"].append(ep.points[j].astype(np.float32))
            cols["points_mask"].append(ep.point_ids[j] > 0)
        for c, im in (render_episode(ep, tuple(cameras), IMAGE_SIZE, effects=False).items() if cameras else ()):
            images[c].append(im)
    arrays = {k: np.concatenate(v) for k, v in cols.items() if v}
    for k in ("state", "ee_pose", "action"):
        arrays[k] = arrays[k].astype(np.float32)
    arrays.update({f"image:{c}": np.concatenate(v) for c, v in images.items()})
    np.savez(path, tasks_json=json.dumps(tasks), **arrays)
    return path


def _check(venv: Path, root: str, expected: str, backend: str, tmp: Path) -> dict:
    report = tmp / f"report-{backend}-{Path(root).name}.json"
    env = {"PATH": os.environ.get("PATH", ""), "HOME": str(tmp), "HF_HUB_OFFLINE": "1",
           "HF_LEROBOT_HOME": str(tmp / "hf_lerobot"), "HF_DATASETS_CACHE": str(tmp / "hf_datasets"),
           "LD_LIBRARY_PATH": str(venv / FFMPEG_LIBS)}
    p = subprocess.run([str(venv / "bin" / "python"), "-I", str(CHECK), root, expected, backend, str(report)],
                       capture_output=True, text=True, env=env, cwd=tmp, timeout=1800)
    assert p.returncode == 0, f"LeRobot could not load {root} ({backend}):\n{p.stderr[-4000:]}"
    return json.loads(report.read_text())


@pytest.fixture(scope="module")
def venv():
    return lerobot_venv()


@pytest.fixture(scope="module")
def exports(venv, tmp_path_factory):
    """A `generate --export lerobot` run, a camera + points export of one episode, a data export split over files."""
    tmp = tmp_path_factory.mktemp("lerobot")
    run = str(tmp / "run")
    assert cli.main(["generate", *GENERATE, "--export", "lerobot", "--out", run]) == 0
    rows = [json.loads(line) for line in open(os.path.join(run, "manifest.jsonl"))]
    cam = str(tmp / "cam")
    assert cli.main(["export", "lerobot", run, "--out", cam, "--where", "episode_index=1", "--cameras", "front,wrist",
                     "--image-size", str(IMAGE_SIZE), "--no-render-effects", "--points", "--no-progress"]) == 0
    split = str(tmp / "split")
    eps = [read_episode(os.path.join(run, r["file"])) for r in rows]
    schema = lr.Schema.for_episode(eps[0], points=False)
    with lr.LeRobotWriter(split, schema, data_file_mb=0.05) as w:
        for r, ep in zip(rows, eps):
            w.add_episode(lr.episode_columns(ep, schema), lr.frame_tasks(ep), {}, lr.episode_record(ep, r))
        w.finalize({"test": "split"})
    return {"tmp": tmp, "run": run, "rows": rows,
            "full": (os.path.join(run, "lerobot"), _expected(run, rows, str(tmp / "full.npz"))),
            "cam": (cam, _expected(run, rows[1:2], str(tmp / "cam.npz"), ("front", "wrist"), points=True)),
            "split": (split, _expected(run, rows, str(tmp / "split.npz")))}


def _assert_frames_equal(rep: dict, n_episodes: int) -> None:
    assert rep["lerobot"] == LEROBOT_VERSION
    assert rep["num_frames"] == rep["expected_frames"] and rep["num_episodes"] == n_episodes and rep["fps"] == 50
    for k in ("observation.state", "observation.ee_pose", "action"):
        assert rep["max_abs_err"][k] <= 1e-7, (k, rep["max_abs_err"][k])      # float32 of the float64 source
    assert rep["max_abs_err"]["timestamp"] < 1e-6
    assert rep["mismatches"]["episode_index"] == rep["mismatches"]["frame_index"] == 0
    assert rep["mismatches"]["task"] == 0, rep["first_bad_task"]


def test_lerobot_loads_the_generate_export_frame_for_frame(venv, exports):
    """`generate --export lerobot`: every frame LeRobotDataset returns equals the MCAP source; metadata loads."""
    root, expected = exports["full"]
    rep = _check(venv, root, expected, "pyav", exports["tmp"])
    _assert_frames_equal(rep, len(exports["rows"]))
    assert rep["tasks"] == ["put the red block into the large container", "put the red block back to where it started"]
    assert {"radar/kind", "radar/storage", "radar/vqa_verdict", "radar/ground_truth"} <= set(rep["episode_columns"])
    assert {"observation.state", "action", "observation.ee_pose"} <= set(rep["stats_keys"])


def test_lerobot_reads_data_split_over_files(venv, exports):
    """Episodes spread over data/chunk-000/file-000 .. file-003 load in order."""
    root, expected = exports["split"]
    assert len(read_export(root)["data_files"]) > 1
    _assert_frames_equal(_check(venv, root, expected, "pyav", exports["tmp"]), len(exports["rows"]))


@pytest.mark.parametrize("backend", ["pyav", "torchcodec"])
def test_lerobot_decodes_the_camera_streams(venv, exports, backend):
    """--cameras front,wrist --points: LeRobot decodes each frame at its timestamp, equal to the rendering
    within codec error (mean |error| per frame < 5 of 255, well under a 5-step misalignment), points exact."""
    root, expected = exports["cam"]
    rep = _check(venv, root, expected, backend, exports["tmp"])
    _assert_frames_equal(rep, 1)
    assert rep["mismatches"]["points_mask"] == 0 and rep["mismatches"]["points"] == 0.0
    for c in ("front", "wrist"):
        im = rep[f"image:{c}"]
        assert im["frames"] == rep["num_frames"]
        assert im["max_mean_abs_err"] < 5.0 and im["mean_abs_err"] < im["shift5_mean_abs_err"], im


if __name__ == "__main__":   # `python tests/datasets/test_lerobot_loader.py --build`: .ci/run's background build
    if sys.argv[1:] != ["--build"]:
        sys.exit("usage: test_lerobot_loader.py --build")
    try:
        print(f"lerobot environment ready: {lerobot_venv()}")
    except BaseException as e:  # pytest's skip/fail outcomes are exceptions outside pytest too
        print(f"lerobot environment not built: {type(e).__name__}: {e}")
