"""The RADAR finite state machine, one per world, held as device arrays with a world axis.

States: A (plan), B (forward), C (reverse). Storage actions are events of a transition:
D (dual storage: forward + reverse) and E (single storage: forward only). The three loops:

    B -> C -> B   forward and reverse succeed: store both (D), repeat the same plan, no re-plan
    B -> C -> A   reverse fails: store the forward only (E), re-plan from the altered scene
    B -> A        forward fails: discard it, re-plan

A plan is a chain of subtasks; `subtask` points into the forward (B) or reverse (C) chain and
advances on each positive verdict. Verdicts are judged per subtask (three-stage VQA). A
verdict that was not received (VLM failure) never stores anything: the world discards its
episode and re-plans, counted as a VLM failure. A physics blow-up discards and re-plans too.

`transition` is a pure function of arrays (jit-able): `jnp.where` over worlds, no Python
branching on values. The host-side rules around it live here too, as numpy functions over
worlds: which chains ended and how (`chain_ends`), the consecutive-failure streak
(`fail_streak_after`), when a world's scene is respawned (`respawn_causes`), and the FSM path
letters an episode records (`path_begin`, `path_end`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

A_PLAN, B_FORWARD, C_REVERSE = 0, 1, 2

# Failure causes counted per world.
CAUSES = ("forward_failed", "reverse_failed", "vlm_no_verdict", "plan_rejected", "physics_blowup")

# Respawn rules. A failed forward leaves the scene as it altered it; re-planning from there is
# RADAR's rule, but a scene that failed MAX_FORWARD_FAILURES forwards in a row rarely recovers:
# measured on push_block, 9 of 718 retries after a failure succeeded, against 106 of 118 after a
# reverse. A person would reset it; the simulator does. So do physics blow-ups and scenes whose
# plans the planner rejected MAX_PLAN_REJECTS times in a row.
MAX_FORWARD_FAILURES = 2   # consecutive failed forward plans of a world before its scene is respawned
MAX_PLAN_REJECTS = 2       # consecutive rejected plan rounds of a world before its scene is respawned
RESPAWN_CAUSES = ("physics", "plan_rejected", "forward_failed")


@dataclasses.dataclass(frozen=True)
class FsmState:
    """Per-world FSM arrays [W].

    phase: A/B/C. subtask: index into the current chain. n_forward / n_reverse: chain lengths
    of the world's plan. loop: completed B->C->B loops on the current plan. episodes: stored
    episode files. failures [W, len(CAUSES)]: counts by cause. plans: plans received.
    """

    phase: jax.Array
    subtask: jax.Array
    n_forward: jax.Array
    n_reverse: jax.Array
    loop: jax.Array
    episodes: jax.Array
    failures: jax.Array
    plans: jax.Array


@dataclasses.dataclass(frozen=True)
class Events:
    """What one transition did, per world [W] bool.

    store_forward / store_reverse: write that episode (D = both, E = forward only).
    discard_forward: drop the forward recording. new_subtask: an executor must begin the next
    subtask. reset_scene: the world's physics must be reset (blow-up).
    """

    store_forward: jax.Array
    store_reverse: jax.Array
    discard_forward: jax.Array
    new_subtask: jax.Array
    reset_scene: jax.Array

    @property
    def dual(self):
        return self.store_forward & self.store_reverse

    @property
    def single(self):
        return self.store_forward & ~self.store_reverse


for _cls in (FsmState, Events):
    jax.tree_util.register_dataclass(_cls, data_fields=[f.name for f in dataclasses.fields(_cls)], meta_fields=[])


def init(worlds: int) -> FsmState:
    z = jnp.zeros(worlds, jnp.int32)
    return FsmState(phase=z, subtask=z, n_forward=z, n_reverse=z, loop=z, episodes=z,
                    failures=jnp.zeros((worlds, len(CAUSES)), jnp.int32), plans=z)


def _count(failures, cause: str, mask):
    return failures.at[:, CAUSES.index(cause)].add(mask.astype(jnp.int32))


@jax.jit
def transition(fsm: FsmState, *, plan_ready, plan_rejected, n_forward, n_reverse, subtask_done, verdict,
               verdict_received, blowup) -> tuple[FsmState, Events]:
    """One step of every world's FSM. All inputs are [W] arrays.

    plan_ready: a validated plan arrived (worlds in A); n_forward/n_reverse: its chain lengths.
    plan_rejected: the planner gave up on this world this round (stays in A, counted).
    subtask_done: the executor finished its subtask and a VQA round judged it;
    verdict / verdict_received: that judgement and whether one was received at all.
    blowup: non-finite or out-of-bounds physics (reset and re-plan).
    """
    ph, st = fsm.phase, fsm.subtask
    in_a, in_b, in_c = ph == A_PLAN, ph == B_FORWARD, ph == C_REVERSE
    judged = subtask_done & (in_b | in_c) & ~blowup
    no_verdict = judged & ~verdict_received
    ok = judged & verdict_received & verdict
    bad = judged & verdict_received & ~verdict

    last_f = st >= fsm.n_forward - 1
    last_r = st >= fsm.n_reverse - 1
    b_next = in_b & ok & ~last_f            # next forward subtask
    b_to_c = in_b & ok & last_f             # forward done: start the reverse
    b_fail = in_b & (bad | no_verdict)      # B -> A, discard
    c_next = in_c & ok & ~last_r
    c_done = in_c & ok & last_r             # D: store both, loop B again
    c_fail = in_c & bad                     # E: store forward only, re-plan
    c_lost = in_c & no_verdict              # no verdict: store nothing, re-plan
    a_go = in_a & plan_ready & ~blowup

    to_a = b_fail | c_fail | c_lost | blowup
    phase = jnp.where(a_go | c_done, B_FORWARD, ph)
    phase = jnp.where(b_to_c, C_REVERSE, phase)
    phase = jnp.where(to_a, A_PLAN, phase)
    subtask = jnp.where(b_next | c_next, st + 1, st)
    subtask = jnp.where(a_go | b_to_c | c_done | to_a, 0, subtask)
    n_f = jnp.where(a_go, n_forward, fsm.n_forward)
    n_r = jnp.where(a_go, n_reverse, fsm.n_reverse)
    loop = jnp.where(c_done, fsm.loop + 1, jnp.where(a_go, 0, fsm.loop))

    store_f = c_done | c_fail
    store_r = c_done
    failures = fsm.failures
    failures = _count(failures, "forward_failed", in_b & bad)
    failures = _count(failures, "reverse_failed", c_fail)
    failures = _count(failures, "vlm_no_verdict", no_verdict)
    failures = _count(failures, "plan_rejected", in_a & plan_rejected & ~plan_ready)
    failures = _count(failures, "physics_blowup", blowup)
    episodes = fsm.episodes + store_f.astype(jnp.int32) + store_r.astype(jnp.int32)
    new = FsmState(phase=phase, subtask=subtask, n_forward=n_f, n_reverse=n_r, loop=loop, episodes=episodes,
                   failures=failures, plans=fsm.plans + a_go.astype(jnp.int32))
    ev = Events(store_forward=store_f, store_reverse=store_r,
                discard_forward=b_fail | c_lost | (blowup & (in_b | in_c)),
                new_subtask=a_go | b_next | b_to_c | c_next | c_done, reset_scene=blowup)
    return new, ev


# --- host-side rules (numpy, [W] arrays) ---------------------------------------------------------

def chain_ends(done, ok, phase_before, subtask_before, n_forward, n_reverse):
    """Worlds whose forward / reverse chain ended with this round's verdicts ([W] bool each):
    judged (done) in B / C, and either failed or judged on the chain's last subtask."""
    last_or_bad = ~ok
    forward = done & (phase_before == B_FORWARD) & (last_or_bad | (subtask_before == n_forward - 1))
    reverse = done & (phase_before == C_REVERSE) & (last_or_bad | (subtask_before == n_reverse - 1))
    return forward, reverse


def fail_streak_after(streak, forward_ended, ok, received):
    """Consecutive failed forwards [W] int: reset by a success, +1 by a received failure
    (a lost verdict counts as neither)."""
    return np.where(forward_ended, np.where(ok, 0, streak + received.astype(streak.dtype)), streak)


def respawn_causes(blowup, rejects, fail_streak, phase) -> dict[str, np.ndarray]:
    """Why each world's scene is respawned now, by RESPAWN_CAUSES ([W] bool each; at most one set).

    blowup: physics failure this round; rejects / fail_streak [W] int: consecutive rejected plan
    rounds / failed forwards; phase [W]: after this round's transition (forward failures respawn
    only a world back in A)."""
    plan = ~blowup & (rejects >= MAX_PLAN_REJECTS)
    forward = ~blowup & (rejects < MAX_PLAN_REJECTS) & (fail_streak >= MAX_FORWARD_FAILURES) & (phase == A_PLAN)
    return {"physics": blowup, "plan_rejected": plan, "forward_failed": forward}


def path_begin(kind: str, from_plan: bool) -> list[str]:
    """FSM letters a recording starts with: a forward from a fresh plan A B, a looped forward B,
    a reverse C."""
    if kind == "forward":
        return ["A", "B"] if from_plan else ["B"]
    return ["C"]


def path_end(kind: str, dual: bool) -> list[str]:
    """FSM letters a stored recording ends with: a forward C then D (its reverse stored too) or E;
    a reverse D."""
    if kind == "forward":
        return ["C", "D" if dual else "E"]
    return ["D"]
