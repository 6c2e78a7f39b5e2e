"""`radar-mjx replay`: stored episodes re-simulate on MuJoCo C exactly, and the check can fail."""

import json
import os

from factory_common import manifest

from radar_mjx import cli
from radar_mjx.commands.replay import replay_episode
from radar_mjx.datasets.episode import read_episode, write_episode


def test_every_episode_of_a_cpu_run_replays_exactly(run_a, capsys):
    """Audit of the whole run: zero pose and state deviation, every held predicate outcome the same."""
    assert cli.main(["replay", run_a, "--fraction", "1"]) == 0
    s = json.loads(capsys.readouterr().out.splitlines()[-1])
    n = len(manifest(run_a))
    assert s["replayed"] == n and s["predicate_checked"] == n and s["predicate_same"] == n
    assert s["max_pos_dev_m"] == 0.0 and s["max_state_dev"] == 0.0 and s["ok"] is True


def _edited(run_a, tmp_path, edit):
    ep = read_episode(os.path.join(run_a, manifest(run_a)[0]["file"]))
    edit(ep)
    path = str(tmp_path / "edited.mcap")
    write_episode(path, ep)
    return path


def test_a_changed_control_shows_as_a_pose_deviation(run_a, tmp_path):
    def edit(ep):
        ep.replay.ctrl[50:, 0] += 0.3        # rad on joint 1 from step 50 on
    r = replay_episode(_edited(run_a, tmp_path, edit))
    assert r["max_pos_dev_m"] > 1e-3 and r["ok"] is False


def test_a_stored_outcome_the_physics_contradicts_is_reported(run_a, tmp_path):
    """Moving the plan-start reference 10 cm makes the recomputed held predicate false for a
    back-to-initial goal; the recomputation must notice (predicate_same False)."""
    rows = manifest(run_a)
    rev = next(r for r in rows if r["kind"] == "reverse")
    ep = read_episode(os.path.join(run_a, rev["file"]))
    ep.meta["predicate_record"]["plan_start_obj_pos"][0][0] += 0.1
    path = str(tmp_path / "moved.mcap")
    write_episode(path, ep)
    r = replay_episode(path)
    assert r["ground_truth_stored"] is True and r["ground_truth_replayed"] is False
    assert r["predicate_same"] is False and r["ok"] is False


def test_an_episode_without_a_predicate_record_still_replays(run_a, tmp_path):
    """Episodes written before the predicate record: poses are compared, the outcome is unchecked (None)."""
    def edit(ep):
        del ep.meta["predicate_record"]
    r = replay_episode(_edited(run_a, tmp_path, edit))
    assert r["predicate_same"] is None and r["max_pos_dev_m"] == 0.0


def test_bad_targets_exit_2(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path / "missing.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    assert cli.main(["replay", str(tmp_path / "x.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert cli.main(["replay", str(tmp_path), "--fraction", "0"]) == 2
