"""Contract tests for policy/train.py and checkpoint.py: overfit one batch, resume, checkpoint files.

Both training tests use the same shapes, so the jitted training chunk compiles once per session.
"""

import json

import numpy as np
import pytest

from radar_mjx.policy import checkpoint, meshes, train


@pytest.fixture(scope="module")
def bank_path(tmp_path_factory, tiny_bank_np):
    path = tmp_path_factory.mktemp("bank") / "bank.npz"
    meshes.save(path, tiny_bank_np)
    return str(path)


def _tc(ckpt_dir, bank_path, **kw):
    base = dict(ckpt_dir=str(ckpt_dir), model="tiny", compute_dtype="float32", mesh_bank=bank_path,
                tasks_per_step=1, samples_per_task=2, t_max=256, pretrain_steps=0, pretrain_batch=2,
                pretrain_queries=32, steps_per_call=25, eval_tasks=0, moments_dtype="float32",
                time_budget_s=600.0, ckpt_every_s=1e9, grip_hold_steps=4)
    base.update(kw)
    return train.TrainConfig(**base)


def _log(ckpt_dir):
    return [json.loads(line) for line in open(ckpt_dir / "log.jsonl")]


def test_overfit_one_batch_loss_falls_tenfold(tmp_path, bank_path):
    """Tiny config, one fixed batch (same data, k and noise): the L1 loss falls at least 10x in 200 steps."""
    tc = _tc(tmp_path, bank_path, steps=200, lr=3e-3, lr_final=1e-3, warmup_steps=10, weight_decay=0.0,
             overfit_one_batch=True)
    out = train.train(tc)
    assert out["done"] and out["step"] == 200
    rows = [r for r in _log(tmp_path) if r.get("event") == "train"]
    first, last = rows[0]["loss_first"], rows[-1]["loss_last"]
    assert last < first / 10, (first, last)


def test_resume_continues_the_step_count(tmp_path, bank_path):
    """A second call resumes phase, step, optimizer and key from the checkpoint and runs on to --steps;
    pretraining runs first and hands over to the policy phase."""
    tc = _tc(tmp_path, bank_path, steps=50, pretrain_steps=25)
    out1 = train.train(tc)
    assert out1["done"] and out1["step"] == 50 and out1["phase"] == 2
    ck = checkpoint.latest(tmp_path)
    tree, step, meta = checkpoint.load(ck)
    assert int(tree["step"]) == 50 and int(tree["opt"]["count"]) == 50 and meta["phase"] == 2
    # More steps requested: the finished run is reopened at step 50 and continues to 100.
    tc2 = _tc(tmp_path, bank_path, steps=100, pretrain_steps=25)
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


def test_train_policy_command_trains_resumes_and_ships(tmp_path, bank_path, monkeypatch, capsys):
    """`radar-mjx train-policy` (same tiny shapes as above, so no new compile): trains to --steps,
    writes a checkpoint and weights, and --ship installs the weights where GNNExecutor looks."""
    from radar_mjx import cli
    from radar_mjx.policy import executor

    shipped = tmp_path / "assets" / "ip_s.npz"
    shipped.parent.mkdir()
    monkeypatch.setattr(executor, "DEFAULT_WEIGHTS", shipped)
    args = ["train-policy", "--ckpt-dir", str(tmp_path / "run"), "--model", "tiny", "--compute-dtype", "float32",
            "--mesh-bank", bank_path, "--tasks-per-step", "1", "--samples-per-task", "2", "--t-max", "64",
            "--pretrain-steps", "0", "--pretrain-batch", "2", "--pretrain-queries", "32", "--steps-per-call", "25",
            "--eval-tasks", "0", "--moments-dtype", "float32", "--time-budget-s", "600", "--ckpt-every-s", "1e9",
            "--steps", "25", "--ship"]
    assert cli.main(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["done"] and out["step"] == 25 and out["shipped"] == str(shipped)
    params, cfg_d, meta = checkpoint.load_weights(shipped)
    assert meta["policy_steps"] == 25 and cfg_d["n_points"] > 0
    ex = executor.GNNExecutor.from_weights()          # the shipped file is the default now
    assert ex.cfg.n_points == cfg_d["n_points"]


def test_train_policy_command_rejects_bad_flags_with_exit_2(tmp_path, capsys):
    from radar_mjx import cli

    assert cli.main(["train-policy", "--ckpt-dir", str(tmp_path / "x"), "--real-frac", "0.5"]) == 2
    assert "--real-demos" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
