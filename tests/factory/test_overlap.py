"""`generate --overlap on`: the loop dispatches the next tick before it routes the last one (on the
cpu engine, whose physics runs on the host, that changes nothing but the timing of events).
A world with an event waits one tick more, so its later recordings are shifted in time, not in
content: the same outcomes and lengths as the reference run, the same trajectories for the first
forwards (no event precedes them), and every episode still replays exactly."""

import json
import os

import numpy as np
import pytest

from factory_common import ARGS, manifest

from radar_mjx import cli
from radar_mjx.datasets.episode import read_episode

OUTCOME = ("task", "world", "kind", "fsm_path", "verdict", "ground_truth", "num_steps", "skills")


@pytest.mark.slow
def test_routing_one_tick_behind_keeps_outcomes_and_exact_replays(run_a, tmp_path, capsys):
    out = str(tmp_path / "overlap")
    assert cli.main(["generate", *ARGS, "--overlap", "on", "--out", out]) == 0
    with open(os.path.join(out, "summary.json")) as f:
        assert json.load(f)["overlap"] is True
    rows, ref = manifest(out), manifest(run_a)
    assert rows and [{k: r[k] for k in OUTCOME} for r in rows] == [{k: r[k] for k in OUTCOME} for r in ref]
    first_forwards = [(r, a) for r, a in zip(rows, ref) if r["kind"] == "forward" and r["loop_index"] == 0]
    assert first_forwards
    for r, a in first_forwards:   # the same trajectories (the plan-start reference is read a tick earlier)
        x, y = read_episode(os.path.join(out, r["file"])), read_episode(os.path.join(run_a, a["file"]))
        assert np.array_equal(x.replay.states, y.replay.states) and np.array_equal(x.replay.ctrl, y.replay.ctrl)
    reverses = [(r, a) for r, a in zip(rows, ref) if r["kind"] == "reverse"]
    assert any(not np.array_equal(read_episode(os.path.join(out, r["file"])).replay.ctrl,
                                  read_episode(os.path.join(run_a, a["file"])).replay.ctrl)
               for r, a in reverses)   # shifted by the one-tick wait: overlap is not a no-op
    capsys.readouterr()
    assert cli.main(["replay", out, "--fraction", "1"]) == 0
    s = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert s["replayed"] == len(rows) and s["predicate_same"] == len(rows)
    assert s["max_pos_dev_m"] == 0.0 and s["max_state_dev"] == 0.0
