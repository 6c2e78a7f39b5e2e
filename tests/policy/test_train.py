"""Contract tests for policy/train.py and checkpoint.py: overfit one batch, resume, checkpoint files.

Both training tests use the same shapes, so the jitted training chunk compiles once per session.
The training tests are marked slow (that compile takes minutes on the 2-core VM). Their time budgets
are guards far above what they need, so a loaded machine does not end training before --steps.
"""

import json

import numpy as np
import pytest
from policy_common import tiny_train_config

from radar_mjx.policy import checkpoint, train


def _log(ckpt_dir):
    return [json.loads(line) for line in open(ckpt_dir / "log.jsonl")]


@pytest.mark.slow
def test_overfit_one_batch_loss_falls(tmp_path, bank_path):
    """Tiny config, one fixed batch of data with fresh k and noise every step: the mean L1 loss of
    the last 25-step chunk is under half the first's after 200 steps (0.30 -> 0.12 on the 2-core
    VM; with the noise fixed too it fell 10x, but that only memorised one noise draw)."""
    # A long budget: the trainer stops when 1.5 chunks no longer fit, and the first chunk includes
    # the compile (minutes on a loaded VM).
    tc = tiny_train_config(tmp_path, bank_path, steps=200, lr=3e-3, lr_final=1e-3, warmup_steps=10, weight_decay=0.0,
             overfit_one_batch=True, time_budget_s=3000.0)
    out = train.train(tc)
    assert out["done"] and out["step"] == 200
    rows = [r for r in _log(tmp_path) if r.get("event") == "train"]
    first, last = rows[0]["loss"], rows[-1]["loss"]
    assert last < first / 2, (first, last)


@pytest.mark.slow
def test_resume_continues_the_step_count(tmp_path, bank_path):
    """A second call resumes phase, step, optimizer and key from the checkpoint and runs on to --steps;
    pretraining runs first and hands over to the policy phase."""
    tc = tiny_train_config(tmp_path, bank_path, steps=50, pretrain_steps=25)
    out1 = train.train(tc)
    assert out1["done"] and out1["step"] == 50 and out1["phase"] == 2
    ck = checkpoint.latest(tmp_path)
    tree, step, meta = checkpoint.load(ck)
    assert int(tree["step"]) == 50 and int(tree["opt"]["count"]) == 50 and meta["phase"] == 2
    # More steps requested: the finished run is reopened at step 50 and continues to 100.
    tc2 = tiny_train_config(tmp_path, bank_path, steps=100, pretrain_steps=25)
    out2 = train.train(tc2)
    assert out2["step"] == 100 and out2["done"]
    starts = [r for r in _log(tmp_path) if r.get("event") == "start"]
    assert starts[-1]["phase"] == 1 and starts[-1]["step"] == 50
    tree2, _, _ = checkpoint.load(checkpoint.latest(tmp_path))
    assert int(tree2["opt"]["count"]) == 100
    wpath = tmp_path.parent / f"{tmp_path.name}_weights.npz"
    assert out2["weights"] == str(wpath)
    params, cfg_d, wmeta = checkpoint.load_weights(wpath)
    assert set(params) == {"encoder", "policy"} and cfg_d["hidden"] == 32 and wmeta["policy_steps"] == 100


def test_checkpoint_round_trip_shards_and_bf16(tmp_path):
    """save/load restores every leaf; shards stay under the size cap; cast subtrees come back bf16."""
    rng = np.random.default_rng(0)
    tree = {"params": {"a": rng.normal(size=(300, 70)).astype(np.float32), "b": np.arange(5, dtype=np.int32)},
            "opt": {"mu": {"a": rng.normal(size=(300, 70)).astype(np.float32)}}, "step": np.int64(7)}
    path = checkpoint.save(tmp_path, tree, step=7, meta={"x": 1}, cast={"opt/mu": "bfloat16"},
                           max_shard_bytes=40_000)
    sizes = checkpoint.files_size(path)
    assert max(v for k, v in sizes.items() if k.endswith(".npz")) <= 40_000 + 1024  # npz header slack
    back, step, meta = checkpoint.load(path)
    assert step == 7 and meta == {"x": 1}
    np.testing.assert_array_equal(back["params"]["a"], tree["params"]["a"])
    np.testing.assert_array_equal(back["params"]["b"], tree["params"]["b"])
    assert back["opt"]["mu"]["a"].dtype.name == "bfloat16"
    np.testing.assert_allclose(back["opt"]["mu"]["a"].astype(np.float32), tree["opt"]["mu"]["a"], rtol=1e-2)
    assert checkpoint.latest(tmp_path) == path


@pytest.mark.slow
def test_train_policy_command_trains_resumes_and_ships(tmp_path, bank_path, monkeypatch, capsys):
    """`radar-mjx train-policy` (same tiny shapes as above, so no new compile): trains to --steps,
    writes a checkpoint and weights, and --ship installs the weights where GNNExecutor looks."""
    from radar_mjx import cli
    from radar_mjx.policy import executor

    shipped = tmp_path / "assets" / "ip_s.npz"
    shipped.parent.mkdir()
    monkeypatch.setattr(executor, "DEFAULT_WEIGHTS", shipped)
    args = ["train-policy", "--ckpt-dir", str(tmp_path / "run"), "--model", "tiny", "--compute-dtype", "float32",
            "--mesh-bank", bank_path, "--tasks-per-step", "1", "--samples-per-task", "2", "--t-max", "256",
            "--grip-hold-steps", "4", "--pretrain-steps", "0", "--pretrain-batch", "2", "--pretrain-queries", "32", "--steps-per-call", "25",
            "--eval-tasks", "0", "--moments-dtype", "float32", "--time-budget-s", "3600", "--ckpt-every-s", "1e9",
            "--steps", "25", "--ship"]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["done"] and out["step"] == 25 and out["shipped"] == str(shipped)
    params, cfg_d, meta = checkpoint.load_weights(shipped)
    assert meta["policy_steps"] == 25 and cfg_d["n_points"] > 0
    ex = executor.GNNPolicy.from_weights()            # the shipped file is the default now
    assert ex.cfg.n_points == cfg_d["n_points"]


def test_train_policy_command_rejects_bad_flags_with_exit_2(tmp_path, capsys):
    from radar_mjx import cli

    assert cli.main(["train-policy", "--ckpt-dir", str(tmp_path / "x"), "--real-frac", "0.5"]) == 2
    assert "--real-demos" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_cli_trains_tiny_end_to_end_then_resumes_from_committed_weights(tmp_path, bank_path, capsys):
    """The GPU-window command on the tiny config: from scratch it writes bf16 weights (< 16 MiB
    per file) into --weights-dir and ends with a JSON line (steps, samples, losses, validation
    errors); a second run from --init-weights starts the policy phase at step 0 from those weights
    with a fresh AdamW. Same shapes as the overfit test (one compile); on an idle 2-core CPU the
    whole test takes well under a minute, on a loaded one (load 5-6) a few minutes."""
    common = ["--model", "tiny", "--compute-dtype", "float32", "--mesh-bank", bank_path, "--tasks-per-step", "1",
              "--samples-per-task", "2", "--t-max", "256", "--grip-hold-steps", "4", "--pretrain-steps", "0",
              "--steps-per-call", "25", "--eval-tasks", "1", "--time-budget-s", "3600", "--compile-reserve-s", "5",
              "--lr", "3e-3", "--lr-final", "1e-3", "--warmup-steps", "5"]
    w1 = tmp_path / "w1"
    assert train.main(common + ["--ckpt-dir", str(tmp_path / "run1"), "--weights-dir", str(w1), "--steps", "25",
                                "--eval-every", "25"]) == 0
    out1 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out1["done"] and out1["step"] == 25 and out1["samples"] == 50 and out1["steps_this_call"] == 25
    assert np.isfinite(out1["metrics"]["loss"]) and "trans_cm" in out1["eval"]["ddim_leading"]
    assert 0 < max(out1["weight_files_bytes"].values()) < 16 * 2 ** 20
    assert out1["metrics"]["cur_pts_max"] <= 64 and out1["metrics"]["cur_pts_min"] >= 1
    params, cfg_d, meta = checkpoint.load_weights(w1 / "ip_s.npz")
    with np.load(w1 / "ip_s.npz") as z:
        header = json.loads(bytes(z["__header__"]).decode())
    assert set(e["dtype"] for e in header["arrays"].values()) == {"bfloat16"}
    assert train.main(common + ["--ckpt-dir", str(tmp_path / "run2"), "--weights-dir", str(tmp_path / "w2"),
                                "--steps", "25", "--init-weights", str(w1 / "ip_s.npz"),
                                "--init-warmup-steps", "5"]) == 0
    out2 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out2["step"] == 25 and out2["init_weights"] == str(w1 / "ip_s.npz")
    starts = [r for r in _log(tmp_path / "run2") if r.get("event") == "start"]
    assert starts[-1]["phase"] == 1 and starts[-1]["step"] == 0
    tree, _, _ = checkpoint.load(checkpoint.latest(tmp_path / "run2"))
    assert int(tree["opt"]["count"]) == 25
    # The frozen encoder is the committed one (bf16-rounded), not a fresh initialisation.
    np.testing.assert_allclose(jax_leaf(tree["params"]["encoder"]), jax_leaf(params["encoder"]), atol=1e-6)


def jax_leaf(tree):
    """The first leaf of a nested dict (sorted keys)."""
    while isinstance(tree, dict):
        tree = tree[sorted(tree)[0]]
    return np.asarray(tree, np.float32)
