"""Camera streams of `radar-mjx export lerobot --cameras`: the renderer reused per process, its presets,
render workers (same dataset for any number, errors and leftovers), and re-runs with cameras.

The reference is `export.render_episode`, the renderer the export used before export_cameras (a
WorldRenderer per camera made per episode, the scene camera's effects).
"""

import json
import multiprocessing
import os
import shutil

import numpy as np
import pytest

from lerobot_common import make_run, read_export

from radar_mjx import cli
from radar_mjx.commands import export as export_cmd
from radar_mjx.commands import export_cameras as ec
from radar_mjx.datasets.episode import read_episode

QUIET = ["--no-progress"]
SIZE = 64
CAMS = ("front", "wrist")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("run") / "r")
    make_run(path, steps=(10, 8, 10, 8))
    return path


def _episodes(run):
    rows = [json.loads(line) for line in open(os.path.join(run, "manifest.jsonl"))]
    return [read_episode(os.path.join(run, r["file"])) for r in rows]


def _leftovers(out):
    parent, base = os.path.split(out)
    return [n for n in os.listdir(parent) if n.startswith(base + ".tmp-") or n.startswith(base + ".old-")]


def _export(run, out, *extra):
    return cli.main(["export", "lerobot", run, "--out", out, "--cameras", ",".join(CAMS), "--image-size", str(SIZE),
                     *extra, *QUIET])


@pytest.mark.parametrize("effects", [True, False])
def test_one_reused_renderer_gives_the_reference_frames(run, effects):
    """`full` (and effects off): pixel-equal to the reference, for every episode rendered with one renderer,
    in any order (a second pass over episode 0 after episode 1 gives the same frames)."""
    eps = _episodes(run)[:2]
    with ec.CameraRenderer(ec.RenderSettings(CAMS, SIZE, effects, "full")) as r:
        got = [r.render(ep) for ep in eps] + [r.render(eps[0])]
        assert len(r._scenes) == 1                     # one scene: one renderer for all episodes and cameras
    refs = [export_cmd.render_episode(ep, CAMS, SIZE, effects=effects) for ep in eps]
    for ep, ref, frames in zip(eps + eps[:1], refs + refs[:1], got):
        for c in CAMS:
            assert frames[c].shape == (ep.num_steps, SIZE, SIZE, 3) and frames[c].dtype == np.uint8
            np.testing.assert_array_equal(frames[c], ref[c])


def _codec_roundtrip(frames, root):
    """frames [T, H, W, 3] through the export's mp4 encoder (libsvtav1, crf 30) and back."""
    av = pytest.importorskip("av")
    from radar_mjx.datasets.lerobot.video import VideoOptions, VideoStream

    vs = VideoStream(str(root), "cam", 50, frames.shape[1], frames.shape[2], VideoOptions(), max_file_mb=100,
                     chunks_size=1000)
    vs.add_episode(frames)
    vs.close()
    with av.open(vs.first_file) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def test_fast_preset_differs_from_full_by_less_than_the_codec(run, tmp_path):
    """`fast` (shadow map and slices sized to the image, no reflections) changes the frames by less than the
    mp4 codec changes `full`'s (measured at 64 px: 1.0 / 0.6 of 255 against the codec's 2.6 / 1.5); effects
    off: not at all."""
    ep = _episodes(run)[0]
    full = export_cmd.render_episode(ep, CAMS, SIZE, effects=True)
    with ec.CameraRenderer(ec.RenderSettings(CAMS, SIZE, True, "fast")) as r:
        fast = r.render(ep)
    for c in CAMS:
        err = np.abs(fast[c].astype(int) - full[c]).mean()
        codec = np.abs(_codec_roundtrip(full[c], tmp_path / c).astype(int) - full[c]).mean()
        assert 0 < err < codec, (c, err, codec)
    plain = export_cmd.render_episode(ep, CAMS, SIZE, effects=False)
    with ec.CameraRenderer(ec.RenderSettings(CAMS, SIZE, False, "fast")) as r:
        assert all(np.array_equal(f, plain[c]) for c, f in r.render(ep).items())


def test_an_episode_without_replay_is_refused(run):
    import dataclasses

    ep = _episodes(run)[0]
    with ec.CameraRenderer(ec.RenderSettings(CAMS, SIZE)) as r, pytest.raises(ValueError, match="no replay record"):
        r.render(dataclasses.replace(ep, replay=None))


def test_camera_rerun_skips_and_other_render_options_are_refused(run, tmp_path, capsys):
    """A camera export re-run skips (the worker count is not part of the request); another preset is another
    dataset: refused without --overwrite, the dataset untouched."""
    out = str(tmp_path / "ds")
    assert _export(run, out, "--render-workers", "0") == 0
    info = os.path.join(out, "meta", "info.json")
    before = os.stat(info).st_mtime_ns
    assert json.load(open(os.path.join(out, "meta", "radar_export.json")))["request"]["render_quality"] == "fast"
    capsys.readouterr()
    assert _export(run, out, "--render-workers", "3") == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["skipped"] is True
    assert _export(run, out, "--render-quality", "full", "--render-workers", "0") == 2
    assert "--overwrite" in capsys.readouterr().err and os.stat(info).st_mtime_ns == before and not _leftovers(out)


def test_workers_write_the_same_dataset_as_one_process(run, tmp_path):
    """--render-workers 2 and 0: the same frames table, episode rows and decoded video frames, in manifest order."""
    av = pytest.importorskip("av")
    outs = {n: str(tmp_path / f"ds{n}") for n in (0, 2)}
    for n, out in outs.items():
        assert _export(run, out, "--render-workers", str(n)) == 0
    a, b = read_export(outs[0]), read_export(outs[2])
    assert a["frames"].equals(b["frames"]) and a["tasks"] == b["tasks"]
    assert [e["radar/run_episode_index"] for e in b["episodes"]] == [0, 1, 2, 3]
    assert a["episodes"] == b["episodes"]
    for c in CAMS:
        videos = []
        for out in outs.values():
            with av.open(os.path.join(out, "videos", f"observation.images.{c}", "chunk-000", "file-000.mp4")) as f:
                videos.append(np.stack([fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]))
        np.testing.assert_array_equal(videos[0], videos[1])
    assert not multiprocessing.active_children()


def test_a_worker_error_exits_2_and_leaves_nothing(run, tmp_path, capsys):
    """An episode that cannot be rendered (no replay record) fails the export with exit 2 naming its file;
    no dataset, no temporary folder and no worker process is left."""
    import dataclasses

    from radar_mjx.datasets.episode import write_episode

    bad = str(tmp_path / "r")
    shutil.copytree(run, bad)
    rows = [json.loads(line) for line in open(os.path.join(bad, "manifest.jsonl"))]
    path = os.path.join(bad, rows[2]["file"])
    write_episode(path, dataclasses.replace(read_episode(path), replay=None))
    out = str(tmp_path / "ds")
    assert _export(bad, out, "--render-workers", "2") == 2
    err = capsys.readouterr().err
    assert rows[2]["file"] in err and "no replay record" in err, err
    assert not os.path.exists(out) and not _leftovers(out) and not multiprocessing.active_children()
