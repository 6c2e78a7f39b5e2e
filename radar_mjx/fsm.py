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
branching on values. The rules around it live here too, as array functions over worlds: which
chains ended and how (`chain_ends`), the consecutive-failure streak (`fail_streak_after`), when
a world's scene is respawned (`respawn_causes`); `route_step` runs all of them in one jitted call
and compacts the worlds with an event into fixed-size index arrays (`Routed`), which is all the
host's routing reads. The FSM path letters an episode records are `path_begin` / `path_end`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from radar_mjx.envs.rows import first_matches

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


# --- the rules around the transition (numpy or jnp [W] arrays; jitted together in `route_step`) -----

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
    return jnp.where(forward_ended, jnp.where(ok, 0, streak + received.astype(streak.dtype)), streak)


def respawn_causes(blowup, rejects, fail_streak, phase) -> dict:
    """Why each world's scene is respawned now, by RESPAWN_CAUSES ([W] bool each; at most one set).

    blowup: physics failure this round; rejects / fail_streak [W] int: consecutive rejected plan
    rounds / failed forwards; phase [W]: after this round's transition (forward failures respawn
    only a world back in A)."""
    plan = ~blowup & (rejects >= MAX_PLAN_REJECTS)
    forward = ~blowup & (rejects < MAX_PLAN_REJECTS) & (fail_streak >= MAX_FORWARD_FAILURES) & (phase == A_PLAN)
    return {"physics": blowup, "plan_rejected": plan, "forward_failed": forward}


@dataclasses.dataclass(frozen=True)
class Streaks:
    """Per-world counters [W] int32 the respawn rules read: rejects (consecutive rejected plan
    rounds), fail_streak (consecutive failed forwards)."""

    rejects: jax.Array
    fail_streak: jax.Array


@dataclasses.dataclass(frozen=True)
class RoundInputs:
    """One round's news for every world, [W] arrays: plan_ready / plan_rejected (worlds in A that
    got a plan round's outcome) with the accepted plans' chain lengths n_forward / n_reverse (read
    only where plan_ready); subtask_done / verdict / verdict_received (worlds judged this round);
    blowup (physics failure)."""

    plan_ready: jax.Array
    plan_rejected: jax.Array
    n_forward: jax.Array
    n_reverse: jax.Array
    subtask_done: jax.Array
    verdict: jax.Array
    verdict_received: jax.Array
    blowup: jax.Array


# Event bits of a routed world (Routed.flags).
F_JUDGED, F_STORE_FORWARD, F_STORE_REVERSE, F_DISCARD, F_PARK, F_TO_A = 1, 2, 4, 8, 16, 32
F_FORWARD_END, F_REVERSE_END, F_SUCCESS, F_RESPAWN, F_BEGIN, F_PLAN_OK, F_PLAN_REJECTED, F_RECEIVED = (
    64, 128, 256, 512, 1024, 2048, 4096, 8192)


@dataclasses.dataclass(frozen=True)
class Routed:
    """The worlds of one round with an event, compacted to fixed-size [W] arrays: entries [0, n)
    are the event worlds in ascending order, the rest don't-cares (so one compiled shape serves
    the run). rows: world index; flags: F_* bits; phase_before, phase, subtask, loop: the FSM
    before / after the transition; cause: index into RESPAWN_CAUSES (-1: no respawn).
    respawns [len(RESPAWN_CAUSES)]: worlds respawned by cause."""

    n: jax.Array
    rows: jax.Array
    flags: jax.Array
    phase_before: jax.Array
    phase: jax.Array
    subtask: jax.Array
    loop: jax.Array
    cause: jax.Array
    respawns: jax.Array


for _cls in (Streaks, RoundInputs, Routed):
    jax.tree_util.register_dataclass(_cls, data_fields=[f.name for f in dataclasses.fields(_cls)], meta_fields=[])


def init_streaks(worlds: int) -> Streaks:
    z = jnp.zeros(worlds, jnp.int32)
    return Streaks(rejects=z, fail_streak=z)


@jax.jit
def route_step(fsm: FsmState, streaks: Streaks, inp: RoundInputs) -> tuple[FsmState, Streaks, Routed]:
    """The FSM's part of routing one round, in one jitted call: the rejects streak, `transition`,
    the chains that ended (`chain_ends`) and the failure streak, the respawn rules
    (`respawn_causes`; a respawned world's streaks restart), and the compaction of every world with
    an event (Routed), so the host reads only those worlds."""
    ready, rejected = inp.plan_ready, inp.plan_rejected & ~inp.plan_ready
    rejects = jnp.where(ready, 0, jnp.where(rejected, streaks.rejects + 1, streaks.rejects))
    nf = jnp.where(ready, inp.n_forward, fsm.n_forward)
    nr = jnp.where(ready, inp.n_reverse, fsm.n_reverse)
    new, ev = transition(fsm, plan_ready=ready, plan_rejected=rejected, n_forward=nf, n_reverse=nr,
                         subtask_done=inp.subtask_done, verdict=inp.verdict,
                         verdict_received=inp.verdict_received, blowup=inp.blowup)
    done, ok, got = inp.subtask_done, inp.verdict, inp.verdict_received
    fwd_end, rev_end = chain_ends(done, ok, fsm.phase, fsm.subtask, nf, nr)
    streak = fail_streak_after(streaks.fail_streak, fwd_end, ok, got)
    causes = respawn_causes(ev.reset_scene, rejects, streak, new.phase)
    cause = jnp.full(ready.shape, -1, jnp.int32)
    for i, k in enumerate(RESPAWN_CAUSES):
        cause = jnp.where(causes[k] & (cause < 0), i, cause)
    respawn = cause >= 0
    park = (fsm.phase == B_FORWARD) & (new.phase == C_REVERSE)
    to_a = (new.phase == A_PLAN) & ((fsm.phase != A_PLAN) | rejected | inp.blowup)   # (back) to planning
    bits = [(done, F_JUDGED), (ev.store_forward, F_STORE_FORWARD), (ev.store_reverse, F_STORE_REVERSE),
            (ev.discard_forward, F_DISCARD), (park, F_PARK), (to_a, F_TO_A), (fwd_end, F_FORWARD_END),
            (rev_end, F_REVERSE_END), (ok & got, F_SUCCESS), (respawn, F_RESPAWN),
            (ev.new_subtask & ~respawn, F_BEGIN), (ready, F_PLAN_OK), (rejected, F_PLAN_REJECTED),
            (done & got, F_RECEIVED)]
    flags = sum(jnp.where(m, b, 0) for m, b in bits).astype(jnp.int32)
    event = flags != 0
    n, rows = jnp.sum(event.astype(jnp.int32)), first_matches(event, event.shape[0])
    routed = Routed(n=n, rows=rows, flags=flags[rows], phase_before=fsm.phase[rows], phase=new.phase[rows],
                    subtask=new.subtask[rows], loop=new.loop[rows], cause=cause[rows],
                    respawns=jnp.stack([jnp.sum(causes[k].astype(jnp.int32)) for k in RESPAWN_CAUSES]))
    streaks = Streaks(rejects=jnp.where(respawn, 0, rejects), fail_streak=jnp.where(respawn, 0, streak))
    return new, streaks, routed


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
