"""Issue 22 finding 5: the debugging tools say what they claim. The overfit mode fixes the data
only (fresh k and noise) and evaluates on that data; a run's shipped weights carry their own
final evaluation; a recorded closed-loop trace holds every chunk."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from policy_common import tiny_train_config

from radar_mjx import evaluate
from radar_mjx.datasets.library import Library
from radar_mjx.envs import tasks
from radar_mjx.policy import checkpoint, model, optim, train, train_steps


def _tc(ckpt_dir, bank_path, **kw):
    """test_train.py's shapes (one compile of the jitted chunk per session), a 600 s budget."""
    return tiny_train_config(ckpt_dir, bank_path, **({"time_budget_s": 600.0} | kw))


def _chunk_metrics(tc, tiny_bank):
    cfg, pcfg = tc.model_config(), tc.pseudo_config()
    params = model.init(jax.random.PRNGKey(0), cfg)
    p_init, _ = optim.adamw(1.0)
    chunk = train_steps.make_policy_chunk(cfg, pcfg, tc, 0)
    pp = jax.tree.map(jnp.copy, params["policy"])
    _, _, _, m = chunk(pp, p_init(pp), jax.random.PRNGKey(3), params["encoder"], tiny_bank, {},
                       train_steps.policy_hparams(tc))
    return jax.device_get(m)


@pytest.mark.slow
def test_overfit_mode_fixes_the_data_but_draws_fresh_noise(tmp_path, bank_path, tiny_bank):
    """With the learning rate at 0 the weights stay put: in overfit mode every step sees the same
    batch (identical cloud statistics) yet its loss changes from step to step (fresh k and noise);
    without it the batches differ."""
    m = _chunk_metrics(_tc(tmp_path, bank_path, lr=0.0, lr_final=0.0, overfit_one_batch=True), tiny_bank)
    assert np.ptp(m["cur_pts_mean"]) == 0 and np.ptp(m["demo_pts_mean"]) == 0
    assert len(np.unique(np.round(m["loss"], 6))) > 10
    m2 = _chunk_metrics(_tc(tmp_path, bank_path, lr=0.0, lr_final=0.0), tiny_bank)
    assert np.ptp(m2["demo_pts_mean"]) > 0


def _log(ckpt_dir):
    return [json.loads(line) for line in open(ckpt_dir / "log.jsonl")]


@pytest.mark.slow
def test_overfit_run_evaluates_on_the_batch_it_trains_on(tmp_path, bank_path, tiny_bank):
    """The evaluation of an overfit run scores the fixed training batch: its stay-still baseline
    is that batch's, not the held-out tasks'."""
    tc = _tc(tmp_path, bank_path, steps=25, eval_tasks=1, overfit_one_batch=True)
    train.train(tc)
    ev = [r for r in _log(tmp_path) if r.get("event") == "eval"]
    assert ev and ev[-1]["on"] == "overfit_batch"
    cfg, pcfg = tc.model_config(), tc.pseudo_config()
    batch = train_steps.overfit_batch(tiny_bank, {}, cfg, pcfg, tc.tasks_per_step, 0)
    stay = np.linalg.norm(np.asarray(batch["T_gt"][..., :3, 3]), axis=-1).mean((0, 1)) * 100
    np.testing.assert_allclose(ev[-1]["baseline_stay"]["trans_cm"], stay, atol=2e-4)


@pytest.mark.slow
def test_weights_stopped_by_the_budget_carry_their_own_evaluation(tmp_path, bank_path):
    """A call stopped by its time budget long before --steps and any eval_every still evaluates
    the weights it ships, and the weight file's meta says at which step."""
    tc = _tc(tmp_path, bank_path, steps=10 ** 5, eval_every=10 ** 6, eval_tasks=1, time_budget_s=60.0,
             compile_reserve_s=0.0)
    out = train.train(tc)
    assert out["stop"] == "budget" and 0 < out["step"] < 10 ** 5
    _, _, meta = checkpoint.load_weights(out["weights"])
    assert meta["eval_step"] == out["step"] == meta["policy_steps"] and meta["eval_on"] == "heldout"
    assert set(meta["eval"]) >= {"baseline_stay", "x0"}
    ev = [r for r in _log(tmp_path) if r.get("event") == "eval"]
    assert [r["step"] for r in ev] == [out["step"]]


@pytest.mark.slow
def test_recorded_trace_holds_every_chunk():
    """record=True on the cpu engine: one trace entry per control step of every chunk run (the
    ring buffer has 2 slots: views into it left only the last two chunks), all of them distinct."""
    lib = Library.load()
    calls = 5
    res = evaluate.run_executor(tasks.get_task("push_block"), worlds=1, seed=0, library=lib, max_calls=calls,
                                record=True)
    H = 8
    assert len(res.trace) == calls * H
    sd = np.stack([t[1][0] for t in res.trace])                  # [calls * H, ns]
    per_chunk = sd.reshape(calls, H, -1)
    for a in range(calls):
        for b in range(a + 1, calls):
            assert not np.allclose(per_chunk[a], per_chunk[b]), (a, b)
