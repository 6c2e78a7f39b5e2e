"""`radar-mjx export lerobot`: the LeRobot v3.0 layout read back with pyarrow (and PyAV for video).

Format-level contract tests in our own environment; tests/datasets/test_lerobot_loader.py loads an
export with LeRobot itself.
"""

import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from lerobot_common import make_run, read_export

from radar_mjx import cli
from radar_mjx.commands import export as export_cmd
from radar_mjx.datasets import lerobot as lr
from radar_mjx.datasets.episode import read_episode
from radar_mjx.datasets.rotations import mat_to_quat_xyzw

QUIET = ["--no-progress"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("run") / "r")
    make_run(path)
    return path


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("export") / "ds")
    assert cli.main(["export", "lerobot", run, "--out", out, "--points", *QUIET]) == 0
    return out


def _episodes(run):
    rows = [json.loads(line) for line in open(os.path.join(run, "manifest.jsonl"))]
    return rows, [read_episode(os.path.join(run, r["file"])) for r in rows]


def _leftovers(out):
    parent, base = os.path.split(out)
    return [n for n in os.listdir(parent) if n.startswith(base + ".tmp-") or n.startswith(base + ".old-")]


def test_info_json_describes_a_v3_dataset(run, exported):
    """info.json: codebase v3.0, the control rate as fps, totals, paths and every feature's dtype/shape."""
    rows, eps = _episodes(run)
    info = read_export(exported)["info"]
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50 and info["robot_type"] == "panda"
    assert info["total_episodes"] == len(rows) and info["total_frames"] == sum(e.num_steps for e in eps)
    assert info["splits"] == {"train": f"0:{len(rows)}"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    f = info["features"]
    assert f["observation.state"]["shape"] == [8] and f["observation.state"]["names"][-1] == "gripper_opening"
    assert f["observation.ee_pose"]["shape"] == [7] and f["action"]["shape"] == [8]
    assert f["observation.points"] == {"dtype": "float32", "shape": [256, 3], "names": ["point", "xyz"]}
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[k]["shape"] == [1]


def test_frames_equal_the_mcap_source(run, exported):
    """Every frame's state, EE pose, action, task and indices equal the episode it came from."""
    rows, eps = _episodes(run)
    ex = read_export(exported)
    fr = ex["frames"].to_pydict()
    assert len(fr["index"]) == sum(e.num_steps for e in eps)
    assert fr["index"] == list(range(len(fr["index"])))              # global index contiguous
    start = 0
    for i, (row, ep, epm) in enumerate(zip(rows, eps, ex["episodes"])):
        T = ep.num_steps
        sl = slice(start, start + T)
        assert (epm["dataset_from_index"], epm["dataset_to_index"], epm["length"]) == (start, start + T, T)
        assert fr["episode_index"][sl] == [i] * T and fr["frame_index"][sl] == list(range(T))
        np.testing.assert_allclose(fr["timestamp"][sl], np.arange(T) / 50, atol=1e-6)
        state = np.array(fr["observation.state"][sl])
        np.testing.assert_array_equal(state[:, :7], ep.joint_pos[:, :7].astype(np.float32))
        np.testing.assert_array_equal(state[:, 7], ep.gripper.astype(np.float32))
        ee = np.array(fr["observation.ee_pose"][sl])
        np.testing.assert_array_equal(ee[:, :3], ep.ee_pose[:, :3, 3].astype(np.float32))
        np.testing.assert_allclose(ee[:, 3:], mat_to_quat_xyzw(ep.ee_pose[:, :3, :3]), atol=1e-7)
        assert np.all(ee[:, 6] >= 0)                                   # w >= 0
        act = np.array(fr["action"][sl])
        np.testing.assert_array_equal(act[:, :3], ep.action_ee[:, :3, 3].astype(np.float32))
        np.testing.assert_array_equal(act[:, 7], ep.action_grip.astype(np.float32))
        assert [ex["tasks"][t] for t in fr["task_index"][sl]] == lr.frame_tasks(ep)
        assert epm["tasks"] == list(dict.fromkeys(lr.frame_tasks(ep)))
        start += T


def test_episode_rows_carry_the_factory_outcome(run, exported):
    """meta/episodes: kind, D/E storage, VQA verdict, ground truth and the run's episode per row."""
    rows, _ = _episodes(run)
    eps = read_export(exported)["episodes"]
    got = [(e["radar/kind"], e["radar/storage"], e["radar/vqa_verdict"], e["radar/ground_truth"],
            e["radar/false_success"], e["radar/run_episode_index"], e["radar/source_sha256"]) for e in eps]
    assert got == [("forward", "D", True, True, False, 0, rows[0]["sha256"]),
                   ("reverse", "D", True, True, False, 1, rows[1]["sha256"]),
                   ("forward", "E", True, False, True, 2, rows[2]["sha256"]),
                   ("reverse", "D", None, True, False, 3, rows[3]["sha256"])]
    assert all(e["radar/task_id"] == "container_block" and e["meta/episodes/chunk_index"] == 0 for e in eps)


def test_stats_are_the_statistics_of_the_frames(exported):
    """stats.json: min/max/mean/std/count exact over all frames; quantiles the count-weighted mean of the episodes'."""
    ex = read_export(exported)
    fr = ex["frames"].to_pydict()
    for key in ("observation.state", "action", "timestamp"):
        x = np.array(fr[key], np.float64).reshape(len(fr["index"]), -1)
        s = ex["stats"][key]
        np.testing.assert_allclose(s["mean"], x.mean(0), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s["std"], x.std(0), rtol=1e-7, atol=1e-9)
        np.testing.assert_array_equal(s["min"], x.min(0))
        np.testing.assert_array_equal(s["max"], x.max(0))
        assert s["count"] == [len(x)]
        per_ep = [(np.array(e[f"stats/{key}/q50"]), e["length"]) for e in ex["episodes"]]
        want = sum(q * n for q, n in per_ep) / sum(n for _, n in per_ep)
        np.testing.assert_allclose(s["q50"], want, rtol=1e-9)
    pts = np.array(fr["observation.points"]).reshape(-1, 3)[np.array(fr["observation.points_mask"]).reshape(-1)]
    np.testing.assert_allclose(ex["stats"]["observation.points"]["mean"], pts.mean(0), rtol=1e-6)
    assert "observation.points_mask" not in ex["stats"]


def test_points_hold_the_latest_cloud_with_a_mask(run, exported):
    """Frame t holds the last cloud stored at or before t, padded to P slots; mask = object id > 0."""
    _, eps = _episodes(run)
    fr = read_export(exported)["frames"].to_pydict()
    ep, T = eps[0], eps[0].num_steps
    pts, mask = np.array(fr["observation.points"][:T]), np.array(fr["observation.points_mask"][:T])
    ids, src = np.array(fr["observation.points_object_id"][:T]), np.array(fr["observation.points_frame_index"][:T])
    for t in range(T):
        j = np.searchsorted(ep.points_step, t, side="right") - 1
        assert src[t] == ep.points_step[j]
        np.testing.assert_array_equal(ids[t], ep.point_ids[j])
        np.testing.assert_array_equal(mask[t], ep.point_ids[j] > 0)
        np.testing.assert_array_equal(pts[t], ep.points[j].astype(np.float32))


def test_where_selects_episodes(run, tmp_path):
    """--where uses the `runs drop` filter: kind=forward,storage=D keeps the one D forward."""
    out = str(tmp_path / "ds")
    assert cli.main(["export", "lerobot", run, "--out", out, "--where", "kind=forward,storage=D", *QUIET]) == 0
    eps = read_export(out)["episodes"]
    assert [(e["radar/kind"], e["radar/storage"], e["radar/run_episode_index"]) for e in eps] == [("forward", "D", 0)]


def test_rerun_skips_a_complete_export_and_overwrite_rewrites(run, tmp_path, capsys):
    """The same request again skips; other options are refused (exit 2, dataset untouched) unless --overwrite."""
    out = str(tmp_path / "ds")
    assert cli.main(["export", "lerobot", run, "--out", out, *QUIET]) == 0
    info = os.path.join(out, "meta", "info.json")
    before = os.stat(info).st_mtime_ns
    capsys.readouterr()
    assert cli.main(["export", "lerobot", run, "--out", out, *QUIET]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["skipped"] is True
    assert os.stat(info).st_mtime_ns == before
    assert cli.main(["export", "lerobot", run, "--out", out, "--points", *QUIET]) == 2
    assert "--overwrite" in capsys.readouterr().err and os.stat(info).st_mtime_ns == before
    assert cli.main(["export", "lerobot", run, "--out", out, "--points", "--overwrite", *QUIET]) == 0
    assert "observation.points" in read_export(out)["info"]["features"] and not _leftovers(out)


@pytest.mark.parametrize("args, words", [
    (["--where", "colour=red"], ["--where", "unknown key"]),
    (["--where", "kind=demo"], ["--where", "selects none"]),
    (["--cameras", "front,top"], ["--cameras", "top"]),
    (["--cameras", "front,front"], ["--cameras", "twice"]),
    (["--cameras", "front", "--image-size", "65"], ["--image-size"]),
    (["--image-size", "96"], ["--image-size", "only apply with --cameras"]),
    (["--render-workers", "2"], ["--render-workers", "only apply with --cameras"]),
    (["--cameras", "front", "--render-workers", "-2"], ["--render-workers"]),
])
def test_bad_flags_exit_2_and_write_nothing(run, tmp_path, capsys, args, words):
    """Misuse exits 2 with a message naming the flag; no dataset and no temporary folder appear."""
    out = str(tmp_path / "ds")
    assert cli.main(["export", "lerobot", run, "--out", out, *args, *QUIET]) == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err
    assert not os.path.exists(out) and not _leftovers(out)


def test_not_a_run_and_out_inside_the_run_exit_2(run, tmp_path, capsys):
    """RUN must be a run folder; --out may not be the run or lie in its episodes/."""
    assert cli.main(["export", "lerobot", str(tmp_path), "--out", str(tmp_path / "ds"), *QUIET]) == 2
    assert "not a run folder" in capsys.readouterr().err
    for bad in (run, os.path.join(run, "episodes", "ds")):
        assert cli.main(["export", "lerobot", run, "--out", bad, *QUIET]) == 2
        assert "--out" in capsys.readouterr().err
    assert not os.path.exists(os.path.join(run, "episodes", "ds"))


def test_a_failed_export_leaves_nothing_and_a_stale_temporary_is_removed(run, tmp_path, monkeypatch):
    """An error mid-export removes its temporary folder; a dead process's `DIR.tmp-<pid>` goes on the next run."""
    out = str(tmp_path / "ds")
    calls = []

    def boom(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full (simulated)")
        return real(self, *a, **k)

    real = lr.LeRobotWriter.add_episode
    monkeypatch.setattr(lr.LeRobotWriter, "add_episode", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        cli.main(["export", "lerobot", run, "--out", out, *QUIET])
    assert not os.path.exists(out) and not _leftovers(out)
    monkeypatch.setattr(lr.LeRobotWriter, "add_episode", real)
    stale = out + ".tmp-999999999"                      # no such process
    os.makedirs(os.path.join(stale, "data"))
    assert cli.main(["export", "lerobot", run, "--out", out, *QUIET]) == 0
    assert not os.path.exists(stale) and os.path.isfile(os.path.join(out, "meta", "info.json"))


def test_data_and_video_files_rotate_at_their_size_limit(run, tmp_path):
    """A tiny file limit spreads episodes over data/file-000, file-001, ...; each row says where its frames are."""
    rows, eps = _episodes(run)
    schema = lr.Schema.for_episode(eps[0], points=False)
    out = str(tmp_path / "ds")
    with lr.LeRobotWriter(out, schema, data_file_mb=1e-3) as w:
        for r, ep in zip(rows, eps):
            w.add_episode(lr.episode_columns(ep, schema), lr.frame_tasks(ep), {}, lr.episode_record(ep, r))
        w.finalize({"test": True})
    ex = read_export(out)
    assert len(ex["data_files"]) == len(rows)
    for e in ex["episodes"]:
        t = pq.read_table(os.path.join(out, "data", "chunk-000", f"file-{e['data/file_index']:03d}.parquet"))
        assert t.column("index").to_pylist() == list(range(e["dataset_from_index"], e["dataset_to_index"]))


def test_frame_tasks_follow_the_subtask_spans(run):
    """Each frame's task is its subtask's command; a text that does not split per span is used whole."""
    _, eps = _episodes(run)
    ep = eps[0]
    T = ep.num_steps
    ep.meta["text"] = "pick the cube; place it in the box"
    ep.meta["predicate_record"] = {"spans": [{"start_step": 0, "num_steps": 10}, {"start_step": 12, "num_steps": 20}]}
    assert lr.frame_tasks(ep) == ["pick the cube"] * 12 + ["place it in the box"] * (T - 12)
    ep.meta["text"] = "one command"
    assert lr.frame_tasks(ep) == ["one command"] * T


def test_cameras_encode_the_rendered_frames(run, tmp_path):
    """--cameras front,wrist: one mp4 per camera, every frame decodes, matches the rendering within codec error."""
    av = pytest.importorskip("av")
    out = str(tmp_path / "ds")
    assert cli.main(["export", "lerobot", run, "--out", out, "--where", "episode_index=0|1", "--cameras",
                     "front,wrist", "--image-size", "64", "--no-render-effects", "--render-workers", "0",
                     *QUIET]) == 0
    rows, eps = _episodes(run)
    ex = read_export(out)
    f = ex["info"]["features"]["observation.images.wrist"]
    assert f["dtype"] == "video" and f["shape"] == [64, 64, 3] and f["info"]["video.codec"] == "av1"
    for cam in ("front", "wrist"):
        key = f"observation.images.{cam}"
        with av.open(os.path.join(out, "videos", key, "chunk-000", "file-000.mp4")) as c:
            frames = [(float(fr.pts * fr.time_base), fr.to_ndarray(format="rgb24")) for fr in c.decode(video=0)]
        ref = np.concatenate([export_cmd.render_episode(ep, (cam,), 64, effects=False)[cam] for ep in eps[:2]])
        assert len(frames) == len(ref) == ex["info"]["total_frames"]
        np.testing.assert_allclose([t for t, _ in frames], np.arange(len(ref)) / 50, atol=1e-6)
        imgs = np.stack([img for _, img in frames]).astype(float)
        err = np.abs(imgs - ref).mean((1, 2, 3))            # mean |error| per frame, of 255
        assert err.max() < 5.0, err.max()                   # measured 3.3 (64 px, yuv420p, crf 30)
        assert err.mean() < np.abs(imgs[5:] - ref[:-5]).mean()   # aligned: 5 frames off is worse
        starts = [e[f"videos/{key}/from_timestamp"] for e in ex["episodes"]]
        assert starts == [0.0, eps[0].num_steps / 50]
        s = ex["stats"][key]
        assert np.array(s["mean"]).shape == (3, 1, 1) and 0 <= np.min(s["min"]) <= np.max(s["max"]) <= 1


def test_generate_export_out_needs_export(capsys):
    """`generate --export-out` without `--export lerobot` is misuse (exit 2), checked before the run."""
    assert cli.main(["generate", "--export-out", "/tmp/x", "--worlds", "2", "--task", "container_block",
                     "--no-progress"]) == 2
    assert "--export-out" in capsys.readouterr().err


def test_generate_export_replaces_its_own_stale_export(run, tmp_path):
    """`generate --export` (export_run) replaces an export of the same run made before it grew or shrank;
    the verb without --overwrite refuses that folder."""
    src = str(tmp_path / "r")
    make_run(src, steps=(20, 20, 20, 20))
    assert export_cmd.export_run(src)["episodes"] == 4
    manifest = os.path.join(src, "manifest.jsonl")
    lines = open(manifest).readlines()
    with open(manifest, "w") as f:
        f.writelines(lines[:2])
    assert cli.main(["export", "lerobot", src, *QUIET]) == 2
    assert export_cmd.export_run(src)["episodes"] == 2
    assert read_export(os.path.join(src, "lerobot"))["info"]["total_episodes"] == 2
    assert export_cmd.export_run(src)["skipped"] is True
