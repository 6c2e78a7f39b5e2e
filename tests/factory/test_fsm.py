"""The FSM transition for every state x verdict combination (one world per case, batched)."""

import itertools

import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx import fsm as F

A, B, C = F.A_PLAN, F.B_FORWARD, F.C_REVERSE


def _state(phase, subtask=0, nf=2, nr=2, loop=0):
    s = F.init(1)
    return F.FsmState(phase=jnp.array([phase]), subtask=jnp.array([subtask]), n_forward=jnp.array([nf]),
                      n_reverse=jnp.array([nr]), loop=jnp.array([loop]), episodes=s.episodes,
                      failures=s.failures, plans=s.plans)


def _step(s, **kw):
    args = dict(plan_ready=False, plan_rejected=False, n_forward=2, n_reverse=2, subtask_done=False,
                verdict=False, verdict_received=False, blowup=False)
    args.update(kw)
    args = {k: (jnp.array([v]) if k not in ("n_forward", "n_reverse") else jnp.array([v], jnp.int32))
            for k, v in args.items()}
    return F.transition(s, **args)


def _one(x):
    return np.asarray(x)[0].item()


def test_plan_starts_forward():
    s, ev = _step(_state(A), plan_ready=True, n_forward=3, n_reverse=3)
    assert _one(s.phase) == B and _one(s.subtask) == 0 and _one(s.n_forward) == 3 and _one(ev.new_subtask)


def test_rejected_plan_stays_in_a_and_counts():
    s, ev = _step(_state(A), plan_rejected=True)
    assert _one(s.phase) == A and _one(s.failures[:, F.CAUSES.index("plan_rejected")]) == 1
    assert not _one(ev.store_forward)


def test_forward_success_advances_then_reverses():
    s, ev = _step(_state(B, 0), subtask_done=True, verdict=True, verdict_received=True)
    assert _one(s.phase) == B and _one(s.subtask) == 1 and _one(ev.new_subtask)
    s, ev = _step(s, subtask_done=True, verdict=True, verdict_received=True)
    assert _one(s.phase) == C and _one(s.subtask) == 0 and not _one(ev.store_forward)


def test_forward_failure_discards_and_replans():
    """B -> A: the forward is discarded, nothing stored."""
    s, ev = _step(_state(B, 1), subtask_done=True, verdict=False, verdict_received=True)
    assert _one(s.phase) == A and _one(ev.discard_forward) and not _one(ev.store_forward)
    assert _one(s.failures[:, F.CAUSES.index("forward_failed")]) == 1


def test_reverse_success_stores_both_and_loops_forward():
    """B -> C -> B: D storage, loop counter up, same plan (no re-plan)."""
    s, ev = _step(_state(C, 1, loop=2), subtask_done=True, verdict=True, verdict_received=True)
    assert _one(s.phase) == B and _one(s.subtask) == 0 and _one(s.loop) == 3
    assert _one(ev.dual) and _one(s.episodes) == 2 and _one(s.plans) == 0


def test_reverse_failure_stores_forward_only():
    """B -> C -> A: E storage, re-plan from the altered scene."""
    s, ev = _step(_state(C, 0), subtask_done=True, verdict=False, verdict_received=True)
    assert _one(s.phase) == A and _one(ev.single) and _one(s.episodes) == 1
    assert _one(s.failures[:, F.CAUSES.index("reverse_failed")]) == 1


@pytest.mark.parametrize("phase", [B, C])
def test_missing_verdict_never_stores(phase):
    """No verdict received: nothing stored, the world re-plans, the cause is counted."""
    s, ev = _step(_state(phase, 1), subtask_done=True, verdict=True, verdict_received=False)
    assert _one(s.phase) == A and not _one(ev.store_forward) and not _one(ev.store_reverse)
    assert _one(s.failures[:, F.CAUSES.index("vlm_no_verdict")]) == 1


@pytest.mark.parametrize("phase", [A, B, C])
def test_blowup_resets_and_replans(phase):
    s, ev = _step(_state(phase, 1), blowup=True, subtask_done=True, verdict=True, verdict_received=True,
                  plan_ready=True)
    assert _one(s.phase) == A and _one(ev.reset_scene) and not _one(ev.store_forward)
    assert _one(s.failures[:, F.CAUSES.index("physics_blowup")]) == 1


def test_every_state_verdict_combination():
    """Exhaustive table over phase x subtask position x done x received x verdict, in one batch."""
    combos = list(itertools.product([A, B, C], [0, 1], [False, True], [False, True], [False, True]))
    W = len(combos)
    s0 = F.init(W)
    s = F.FsmState(phase=jnp.array([c[0] for c in combos]), subtask=jnp.array([c[1] for c in combos]),
                   n_forward=jnp.full(W, 2), n_reverse=jnp.full(W, 2), loop=s0.loop, episodes=s0.episodes,
                   failures=s0.failures, plans=s0.plans)
    b = lambda i: jnp.array([c[i] for c in combos])  # noqa: E731
    new, ev = F.transition(s, plan_ready=jnp.zeros(W, bool), plan_rejected=jnp.zeros(W, bool),
                           n_forward=jnp.full(W, 2), n_reverse=jnp.full(W, 2), subtask_done=b(2),
                           verdict_received=b(3), verdict=b(4), blowup=jnp.zeros(W, bool))
    for w, (ph, st, done, rec, ver) in enumerate(combos):
        p, sf, sr = int(new.phase[w]), bool(ev.store_forward[w]), bool(ev.store_reverse[w])
        if ph == A or not done:
            assert (p, sf, sr) == (ph, False, False), combos[w]       # nothing happens
        elif not rec:
            assert (p, sf, sr) == (A, False, False), combos[w]        # no verdict: never store
        elif ph == B:
            want = (B if st == 0 else C) if ver else A
            assert (p, sf, sr) == (want, False, False), combos[w]
        else:  # C
            if ver:
                assert (p, sf, sr) == ((C, False, False) if st == 0 else (B, True, True)), combos[w]
            else:
                assert (p, sf, sr) == (A, True, False), combos[w]
