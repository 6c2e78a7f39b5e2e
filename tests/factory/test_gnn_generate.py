"""`generate --executor gnn`: the graph-diffusion policy drives the factory tick (plumbing only:
the weights here are an untrained tiny initialisation, so no success rate is asserted)."""

import json
import os

import jax
import pytest
from factory_common import assert_consistent

from radar_mjx import cli
from radar_mjx.policy import checkpoint, config, model


@pytest.mark.slow
def test_generate_runs_the_gnn_policy_in_the_loop(tmp_path, capsys):
    cfg = config.tiny()
    weights = tmp_path / "tiny_untrained.npz"
    checkpoint.save_weights(weights, model.init(jax.random.PRNGKey(0), cfg), cfg, {"note": "untrained, tests only"})
    out = str(tmp_path / "run")
    rc = cli.main(["generate", "--worlds", "2", "--task", "push_block", "--executor", "gnn", "--gnn-weights",
                   str(weights), "--episodes", "0", "--duration-s", "0", "--max-control-steps", "1000", "--no-progress", "--out", out])
    assert rc == 0
    with open(os.path.join(out, "summary.json")) as f:
        s = json.load(f)
    assert s["executor"] == "gnn" and s["control_steps_per_world"] > 0
    assert s["forward_attempts"] >= 1          # subtasks ended and were judged with the policy's actions
    assert s["failures"]["physics_blowup"] == 0
    assert_consistent(out)
    with open(os.path.join(out, "config.json")) as f:
        assert json.load(f)["executor"] == "gnn"
