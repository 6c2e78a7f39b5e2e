"""LeRobot's own loader reads our export: `LeRobotDataset(repo_id, root=DIR)` over every frame, for each
release in lerobot_env.VERSIONS (0.4.4 on Python 3.11, 0.6.1 on Python 3.12).

Marked `lerobot` (not in the default `python -m pytest`; `.ci/run` runs it): each release needs its own
~7.5 GB environment (tests/datasets/lerobot_env.py), built once under ~/.cache/radar-mjx. Skipped, saying
why, when it cannot be built here (no Python of that version, no disk, pip cannot reach the package
index). With the environments cached it takes ~3 min here, most of it the shared `generate` run.

A child script (lerobot_check.py) runs in that environment and compares each frame with values
this side reads from the MCAP episodes. Video is decoded with LeRobot's `pyav` backend and with
its default `torchcodec` backend; torchcodec needs FFmpeg's shared libraries, which this machine
lacks, so the child is pointed at the FFmpeg 7 libraries inside lerobot's own PyAV wheel.
"""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from lerobot_common import read_export
from lerobot_env import FFMPEG_LIBS, VERSIONS, LeRobotEnv, Unavailable, lerobot_env

from radar_mjx import cli
from radar_mjx.commands.export import render_episode
from radar_mjx.datasets import lerobot as lr
from radar_mjx.datasets.episode import read_episode
from radar_mjx.datasets.rotations import mat_to_quat_xyzw

pytestmark = pytest.mark.lerobot

CHECK = Path(__file__).with_name("lerobot_check.py")
# A real factory run (tests/factory/factory_common.py ARGS): 2 worlds, 4 stored episodes (2 D pairs).
GENERATE = ["--worlds", "2", "--task", "container_block", "--episodes", "2", "--duration-s", "0",
            "--max-control-steps", "6000", "--no-progress", "--engine", "cpu"]
IMAGE_SIZE = 64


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


def _check(env: LeRobotEnv, root: str, expected: str, backend: str, tmp: Path) -> dict:
    report = tmp / f"report-{env.version}-{backend}-{Path(root).name}.json"
    child_env = {"PATH": os.environ.get("PATH", ""), "HOME": str(tmp), "HF_HUB_OFFLINE": "1",
           "HF_LEROBOT_HOME": str(tmp / "hf_lerobot"), "HF_DATASETS_CACHE": str(tmp / "hf_datasets"),
           "LD_LIBRARY_PATH": str(env.path / FFMPEG_LIBS)}
    p = subprocess.run([env.python, "-I", str(CHECK), root, expected, backend, str(report)],
                       capture_output=True, text=True, env=child_env, cwd=tmp, timeout=1800)
    assert p.returncode == 0, f"LeRobot {env.version} could not load {root} ({backend}):\n{p.stderr[-4000:]}"
    return json.loads(report.read_text())


@pytest.fixture(scope="module", params=list(VERSIONS))
def venv(request):
    """Each release's environment (built once, or waited for while .ci/run builds it)."""
    try:
        return lerobot_env(request.param)
    except Unavailable as e:
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """A `generate --export lerobot` run, a camera + points export of one episode, a data export split over files,
    made once for every release (the tests ask for `venv` first, so nothing is generated when all skip)."""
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


def _assert_frames_equal(rep: dict, env: LeRobotEnv, n_episodes: int) -> None:
    assert rep["lerobot"] == env.version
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
    _assert_frames_equal(rep, venv, len(exports["rows"]))
    assert rep["tasks"] == ["put the red block into the large container", "put the red block back to where it started"]
    assert {"radar/kind", "radar/storage", "radar/vqa_verdict", "radar/ground_truth"} <= set(rep["episode_columns"])
    assert {"observation.state", "action", "observation.ee_pose"} <= set(rep["stats_keys"])


def test_lerobot_reads_data_split_over_files(venv, exports):
    """Episodes spread over data/chunk-000/file-000 .. file-003 load in order."""
    root, expected = exports["split"]
    assert len(read_export(root)["data_files"]) > 1
    _assert_frames_equal(_check(venv, root, expected, "pyav", exports["tmp"]), venv, len(exports["rows"]))


@pytest.mark.parametrize("backend", ["pyav", "torchcodec"])
def test_lerobot_decodes_the_camera_streams(venv, exports, backend):
    """--cameras front,wrist --points: LeRobot decodes each frame at its timestamp, equal to the rendering
    within codec error (mean |error| per frame < 5 of 255, well under a 5-step misalignment), points exact."""
    root, expected = exports["cam"]
    rep = _check(venv, root, expected, backend, exports["tmp"])
    _assert_frames_equal(rep, venv, 1)
    assert rep["mismatches"]["points_mask"] == 0 and rep["mismatches"]["points"] == 0.0
    for c in ("front", "wrist"):
        im = rep[f"image:{c}"]
        assert im["frames"] == rep["num_frames"]
        assert im["max_mean_abs_err"] < 5.0 and im["mean_abs_err"] < im["shift5_mean_abs_err"], im
