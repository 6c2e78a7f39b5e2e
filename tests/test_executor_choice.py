"""`--executor auto`: the policy only with evidence that it is as good and fast enough."""

import json

import pytest

from radar_mjx import executor_choice as ec
from radar_mjx.config import FactoryConfig


def _row(task, g_fwd, r_fwd, g_rev=None, r_rev=None, n=100):
    cell = lambda f, r: {"rollouts": n, "forward_success": f, "reverse_success": r}  # noqa: E731
    return {"task": task, "gnn": cell(g_fwd, g_rev), "retarget": cell(r_fwd, r_rev)}


@pytest.fixture
def weights(tmp_path):
    w = tmp_path / "ip_s.npz"
    w.write_bytes(b"not read by the rule")
    return w


def _record(weights, rows, calls=30_000.0, worlds=4096):
    with open(ec.eval_record_path(weights), "w") as f:
        json.dump({"closed_loop": rows, "throughput": [{"worlds": worlds, "world_calls_per_s": calls}]}, f)


def test_policy_chosen_only_with_complete_evidence(weights):
    _record(weights, [_row("push_block", 0.9, 0.85, 0.8, 0.8), _row("stack_block", 1.0, 1.0)])
    c = ec.choose(weights, ("push_block", "stack_block"), "mjx")
    assert c.executor == "gnn" and "30000" in c.reason
    assert ec.choose(weights, ("push_block", "stack_block"), "cpu").executor == "retarget"
    c = ec.choose(weights, ("push_block", "open_box"), "mjx")
    assert c.executor == "retarget" and "open_box" in c.reason


@pytest.mark.parametrize("rows,calls,words", [
    ([_row("push_block", 0.7, 0.8)], 30_000.0, "forward_success 0.70 < retargeting 0.80"),
    ([_row("push_block", 0.9, 0.8, 0.5, 0.6)], 30_000.0, "reverse_success 0.50"),
    ([_row("push_block", 0.9, 0.8, n=20)], 30_000.0, ">= 100 rollouts"),
    ([_row("push_block", 0.9, 0.8)], 5_000.0, "5000 world-calls/s"),
])
def test_each_missing_condition_keeps_retargeting(weights, rows, calls, words):
    _record(weights, rows, calls)
    c = ec.choose(weights, ("push_block",), "mjx")
    assert c.executor == "retarget" and words in c.reason


def test_no_weights_or_no_record(tmp_path, weights):
    assert "no policy weights" in ec.choose(tmp_path / "none.npz", ("push_block",), "mjx").reason
    assert "no usable evaluation record" in ec.choose(weights, ("push_block",), "mjx").reason


def test_config_resolves_auto_and_respects_explicit(weights):
    _record(weights, [_row("push_block", 0.9, 0.8)])
    cfg = FactoryConfig(task="push_block", gnn_weights=str(weights))
    cfg.validate()
    assert cfg.executor_choice("mjx").executor == "gnn"           # auto reads these weights' record
    assert cfg.executor_choice("cpu").executor == "retarget"
    assert FactoryConfig(task="push_block", executor="retarget").executor_choice("mjx").executor == "retarget"
    assert FactoryConfig(task="push_block", executor="gnn").executor_choice("cpu").executor == "gnn"
