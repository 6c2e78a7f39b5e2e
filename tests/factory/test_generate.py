"""`radar-mjx generate` end to end on the cpu engine: files, manifest, determinism, Ctrl-C.

Small on purpose (2 worlds of one task): the 64-world default run is measured in
benchmarks/RESULTS.md, not here.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from radar_mjx import cli
from radar_mjx.datasets.episode import read_episode

from factory_common import ARGS, assert_consistent  # the reference run `run_a` is a session fixture (conftest.py)


def _manifest(run):
    with open(os.path.join(run, "manifest.jsonl")) as f:
        return [json.loads(line) for line in f if line.strip()]


def test_generate_stores_dual_episodes(run_a):
    """Both worlds complete forward + reverse: D storage, two files each, manifest rows match."""
    rows = _manifest(run_a)
    assert len(rows) >= 2
    assert {r["kind"] for r in rows} == {"forward", "reverse"}
    assert all(r["fsm_path"][-1] in ("D", "E") for r in rows)
    files = sorted(os.listdir(os.path.join(run_a, "episodes")))
    assert files == sorted(os.path.basename(r["file"]) for r in rows)
    for name in ("config.json", "summary.json", "planner_stats.json"):
        assert os.path.exists(os.path.join(run_a, name))


def test_every_file_reads_back_with_crcs_and_counts_match_manifest(run_a):
    for r in _manifest(run_a):
        path = os.path.join(run_a, r["file"])
        counts = {}
        with open(path, "rb") as f:
            for _, ch, _ in make_reader(f, validate_crcs=True).iter_messages():
                counts[ch.topic] = counts.get(ch.topic, 0) + 1
        assert counts == r["message_counts"]
        ep = read_episode(path)
        assert ep.meta["vqa"]["verdict"] == r["verdict"] and ep.meta["ground_truth"] == r["ground_truth"]
        assert ep.replay is not None and ep.replay.states.shape[0] == ep.num_steps // ep.replay.state_every_k + 1
        assert ep.scene_xml and ep.points.shape[1] == 512


def test_rerun_mcap_check_passes(run_a):
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    if not os.path.exists(rerun):
        pytest.skip("rerun CLI not installed")
    for r in _manifest(run_a):
        res = subprocess.run([rerun, "mcap", "check", os.path.join(run_a, r["file"])], capture_output=True, text=True)
        assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.slow
def test_same_seed_same_manifest(run_a, tmp_path):
    """Seeded and deterministic: a second run gives the same manifest (file hashes included)."""
    out = str(tmp_path / "b")
    assert cli.main(["generate", *ARGS, "--out", out]) == 0
    strip = lambda rows: [{k: v for k, v in r.items()} for r in rows]  # noqa: E731
    assert strip(_manifest(out)) == strip(_manifest(run_a))


def test_existing_run_folder_is_refused(run_a, capsys):
    assert cli.main(["generate", *ARGS, "--out", run_a]) == 2
    assert "already exists" in capsys.readouterr().err


@pytest.mark.parametrize("args,msg", [(["--worlds", "0"], "--worlds must be a positive"),
                                      (["--task", "nope"], "unknown task"),
                                      (["--episodes", "0", "--duration-s", "0"], "give a bound"),
                                      (["--max-control-steps", "-1"], "must be >= 0")])
def test_bad_flags_exit_2_and_write_nothing(tmp_path, capsys, args, msg):
    out = tmp_path / "never"
    assert cli.main(["generate", *args, "--out", str(out)]) == 2
    assert msg in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_sigint_leaves_manifest_consistent_with_files(tmp_path):
    """Ctrl-C finishes the files being written; every manifest row has its file and vice versa. The
    signal goes to the whole process group, as a terminal's Ctrl-C does, so the encoder process
    (the default here; the in-thread path handles SIGINT in the main process only) gets it too."""
    out = str(tmp_path / "int")
    proc = subprocess.Popen([sys.executable, "-m", "radar_mjx.cli", "generate", "--worlds", "2", "--task",
                             "container_block", "--episodes", "0", "--duration-s", "0", "--max-control-steps", "100000",
                             "--no-progress",
                             "--writer-processes", "1", "--out", out],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 240
    man = os.path.join(out, "manifest.jsonl")
    while time.time() < deadline and not (os.path.exists(man) and os.path.getsize(man) > 0):
        time.sleep(1)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr[-2000:]
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["interrupted"] is True
    rows = _manifest(out)
    files = sorted(f for f in os.listdir(os.path.join(out, "episodes")))
    assert files == sorted(os.path.basename(r["file"]) for r in rows)   # no partial or unlisted file
    for r in rows:
        read_episode(os.path.join(out, r["file"]))


@pytest.mark.slow
def test_physics_blowup_resets_world_and_counts_cause(tmp_path, monkeypatch):
    """A world reported non-finite is reset, its episode discarded, the cause counted; the run goes on."""
    from radar_mjx import config, factory

    cfg = config.FactoryConfig(worlds=2, task="container_block", episodes=2, duration_s=0, max_control_steps=6000,
                                progress=False,
                                out=str(tmp_path / "blow"))
    cfg.validate()
    run_dir = config.prepare_run_dir(cfg)
    fac = factory.Factory(cfg, run_dir)
    eng = fac.groups[0].engine
    real = eng.is_finite
    calls = {"n": 0}

    def flaky(sim):
        calls["n"] += 1
        ok = real(sim).copy()
        if calls["n"] == 30:          # mid-forward for world 0
            ok[0] = False
        return ok

    monkeypatch.setattr(eng, "is_finite", flaky)
    s = fac.run()
    assert s["failures"]["physics_blowup"] == 1 and s["respawns"] >= 1
    assert s["discarded_forward"] >= 1
    rows = _manifest(run_dir)
    assert len(rows) >= 2


def test_real_nan_world_is_contained_respawned_and_loses_no_episode(tmp_path):
    """A NaN velocity written into world 0's physics state mid-run (a real blow-up, not a patched
    read-out): on every MuJoCo version (4.1.0 segfaulted here) the run goes on to its bound, world 0
    is respawned with the cause counted, its open forward is discarded, and every committed episode
    is on disk, in the manifest and finite."""
    import dataclasses

    from radar_mjx import config, factory

    cfg = config.FactoryConfig(worlds=2, task="container_block", episodes=4, duration_s=0, max_control_steps=6000,
                                progress=False, out=str(tmp_path / "nan"))
    cfg.validate()
    run_dir = config.prepare_run_dir(cfg)
    fac = factory.Factory(cfg, run_dir)
    eng = fac.groups[0].engine
    real_step, calls = eng.step, {"n": 0}

    def step(sim, ctrl, nsub):
        calls["n"] += 1
        if calls["n"] == 200:                       # ~190 control steps in: world 0 is mid-forward
            state = np.array(sim.state)
            state[0, 1 + eng.model.nq] = np.nan     # qvel of the first arm joint
            sim = dataclasses.replace(sim, state=state)
        return real_step(sim, ctrl, nsub)

    eng.step = step
    s = fac.run()
    assert calls["n"] > 200 and s["stop_reason"] == "episodes"
    assert s["failures"]["physics_blowup"] == 1 and s["respawn_causes"]["physics"] == 1
    assert s["discarded_forward"] >= 1
    assert_consistent(run_dir)
    rows = _manifest(run_dir)
    assert len(rows) >= 4
    for r in rows:
        ep = read_episode(os.path.join(run_dir, r["file"]))
        assert np.isfinite(ep.joint_pos).all()


def test_view_writes_rrd(run_a, tmp_path):
    """`radar-mjx view RUN` writes a rerun recording of the stored episodes (headless)."""
    out = tmp_path / "run.rrd"
    assert cli.main(["view", run_a, "--out", str(out), "--max-episodes", "1"]) == 0
    assert out.exists() and out.stat().st_size > 1000
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.path.exists(rerun):
        res = subprocess.run([rerun, "rrd", "verify", str(out)], capture_output=True, text=True)
        assert res.returncode == 0, res.stdout + res.stderr
