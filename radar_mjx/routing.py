"""Host routing of one task group after a planner round: verdicts and plans -> FSM -> storage, respawn, new subtasks.

`route` runs once per group per tick, after the round's VQA verdicts and plans are in:

  1. verdicts: label-quality counts, each recording's per-subtask verdict and held predicate;
  2. plans: accepted plans set the chain lengths, rejected ones count towards a respawn;
  3. `fsm.transition` (jitted, on the host CPU device where the FSM lives) -> events; chain outcomes feed the planner's statistics and the
     failure streaks (fsm.chain_ends, fsm.fail_streak_after);
  4. storage: D stores the parked forward and the reverse, E the forward only (fsm.path_end);
     a discarded forward is dropped;
  5. respawn (fsm.respawn_causes): fresh seeded scenes, the arm at home;
  6. new subtasks: the executor of those worlds is configured (demo retrieval, mask, timeout,
     homing before a forward that starts away from home, anchors for back-to-initial goals).

Events, not sweeps: every step touches only the worlds an event names (a verdict, a plan, a
storage or discard, a respawn, a subtask start), with numpy masks and index arrays; a group
with no event this round returns at once. What routing reads comes from the tick it routes
(`GroupState.seen`: its carry holds the read-outs); what it writes goes to the carry of the tick
after, on the device, by scattering the rows of the worlds that begin a subtask
(`carry.scatter_fields`); nothing of the carry travels to the host and back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import fsm as fsm_lib
from radar_mjx import episode_buffer
from radar_mjx.carry import NO_CHUNK, PD, GroupState, Pending, copy_rows, scatter_fields, where_worlds
from radar_mjx.envs import predicates, scene as scene_lib, shapes
from radar_mjx.planner.oracle import dest_kind
from radar_mjx.task_group import H, HOME_LIFT_M, HOME_STEPS, HOME_TOL_RAD, SubtaskStart, TaskGroup, ee_pose

if TYPE_CHECKING:
    from radar_mjx.factory import Factory


def route(fac: "Factory", g: TaskGroup, s: GroupState, verdicts, plans) -> None:
    """Apply one round's verdicts [(world row, VqaOutcome)] and plans [(world row, PlanOutcome)] to group g."""
    if not verdicts and not plans and not s.blow.any():
        # No event: the transition would change nothing (it moves a world only on a plan, a
        # verdict or a blow-up) and no respawn rule can fire (their counters move only on those).
        return
    w = g.w
    done = np.zeros(w, bool)
    ok = np.zeros(w, bool)
    got = np.zeros(w, bool)
    if verdicts:
        c = s.seen   # the tick the verdicts are about (the one before the tick in flight, with overlap)
        truth = np.asarray(c.hold) >= predicates.HOLD_STEPS
        nsub_now = np.asarray(c.nsub)
        phase_v = np.asarray(s.fsm.phase)
    for wi, v in verdicts:
        done[wi], ok[wi], got[wi] = True, v.verdict, v.received
        # Label quality: every subtask verdict against the held predicate, per task and phase.
        cm = fac.confusion.setdefault(g.task.id, {}).setdefault(
            "forward" if phase_v[wi] == fsm_lib.B_FORWARD else "reverse",
            {"tp": 0, "fp": 0, "fn": 0, "tn": 0, "no_verdict": 0})
        if not v.received:
            cm["no_verdict"] += 1
        else:
            cm[("t" if bool(v.verdict) == bool(truth[wi]) else "f") + ("p" if v.verdict else "n")] += 1
        p = s.pending[wi]
        if p is not None:
            p.verdicts.append({"question": v.question, "answer": v.answer, "verdict": bool(v.verdict),
                               "received": bool(v.received)})
            p.truths.append(bool(truth[wi]))
            if p.spans and "num_steps" not in p.spans[-1]:
                p.spans[-1]["num_steps"] = int(nsub_now[wi])   # control steps the hold counter ran
    ready = np.zeros(w, bool)
    rejected = np.zeros(w, bool)
    nf = np.asarray(s.fsm.n_forward).copy()
    nr = np.asarray(s.fsm.n_reverse).copy()
    for wi, o in plans:
        if o.ok and o.plan is not None:
            ready[wi] = True
            s.plans[wi] = o.plan
            nf[wi], nr[wi] = len(o.plan.forward), len(o.plan.reverse)
            s.rejects[wi] = 0
        else:
            rejected[wi] = True
            s.rejects[wi] += 1
    phase_before = np.asarray(s.fsm.phase).copy()
    sub_before = np.asarray(s.fsm.subtask).copy()
    s.fsm, ev = fsm_lib.transition(   # on the FSM's device (the host CPU): numpy in, no accelerator round trip
        s.fsm, plan_ready=ready, plan_rejected=rejected, n_forward=nf, n_reverse=nr, subtask_done=done,
        verdict=ok, verdict_received=got, blowup=s.blow)
    ev = jax.tree.map(np.asarray, ev)
    phase = np.asarray(s.fsm.phase)
    _outcomes(fac, g, s, done, ok, got, phase_before, sub_before, nf, nr)
    _storage(fac, g, s, ev, phase, phase_before)
    respawn = _respawn(fac, g, s, ev, phase)
    starts = np.nonzero(ev.new_subtask & ~respawn)[0]
    new_forward = _begin_subtasks(fac, g, s, starts, done, phase, phase_before)
    # Remember where each world's forward plan started (for anchors).
    for wi in new_forward:
        s.set_forward_start(wi, s.chunk)
    if new_forward and fac.planner.needs_images:   # VQA compares the final image with this one
        for wi, im in zip(new_forward, g.render(s.sim, np.array(new_forward)).rgb):
            s.init_image[int(wi)] = im


def _outcomes(fac, g, s, done, ok, got, phase_before, sub_before, nf, nr) -> None:
    """Finished forward / reverse chains: the planner's success statistics and the failure streaks."""
    fwd_end, rev_end = fsm_lib.chain_ends(done, ok, phase_before, sub_before, nf, nr)
    success = ok & got
    for wi in np.nonzero(fwd_end | rev_end)[0]:
        tid = s.plans[wi].task_id if s.plans[wi] is not None else g.task.id   # composed tasks have their own id
        if fwd_end[wi]:
            s.fwd_ok.append(bool(success[wi]))
            fac.planner.record_forward(tid, bool(success[wi]))
        else:
            s.rev_ok.append(bool(success[wi]))
            fac.planner.record_reverse(tid, bool(success[wi]))
    s.fail_streak = fsm_lib.fail_streak_after(s.fail_streak, fwd_end, ok, got)


def _storage(fac, g, s, ev, phase, phase_before) -> None:
    """D / E storage and discards of this round's events; a finished forward is parked until its
    reverse decides D or E."""
    chunk_now = s.routed_chunk   # a recording that ends now ends before this chunk (not in the tick in flight)
    for wi in np.nonzero(ev.store_forward | ev.store_reverse | ev.discard_forward)[0]:
        p = s.pending[wi]
        if ev.store_forward[wi] and s.fwd_done.get(wi) is not None:
            fp, end = s.unpark_forward(wi)
            fp.fsm_path += fsm_lib.path_end("forward", dual=bool(ev.store_reverse[wi]))
            fac.store(g, s, wi, (fp, end))
        if ev.store_reverse[wi] and p is not None and p.kind == "reverse":
            p.fsm_path += fsm_lib.path_end("reverse", dual=True)
            fac.store(g, s, wi, (p, chunk_now))
            s.set_pending(wi, None)
        if ev.single[wi]:
            fac.counts["E"] += 1
            s.set_pending(wi, None)
        if ev.dual[wi]:
            fac.counts["D"] += 1
        if ev.discard_forward[wi]:
            fac.counts["discarded_forward"] += 1
            fac.writer.discard("forward")
            s.set_pending(wi, None)
            s.unpark_forward(wi)
    s.set_forward_start(phase == fsm_lib.A_PLAN, None)   # back in A: no plan start
    for wi in np.nonzero((phase_before == fsm_lib.B_FORWARD) & (phase == fsm_lib.C_REVERSE))[0]:
        s.park_forward(wi, (s.pending[wi], chunk_now))
        s.set_pending(wi, None)


def _respawn(fac, g, s, ev, phase) -> np.ndarray:
    """Respawn the worlds fsm.respawn_causes names; returns the mask [W]."""
    causes = fsm_lib.respawn_causes(ev.reset_scene, s.rejects, s.fail_streak, phase)
    respawn = causes["physics"] | causes["plan_rejected"] | causes["forward_failed"]
    if respawn.any():
        rows = np.nonzero(respawn)[0]
        fac.counts["respawns"] += int(len(rows))
        for k, v in causes.items():
            fac.counts["respawn_causes"][k] += int(v.sum())
        s.sim, s.c = g.respawn(s.sim, s.c, respawn)
        s.rejects[rows] = 0
        s.fail_streak[rows] = 0
    return respawn


def _begin_subtasks(fac, g, s, starts, done, phase, phase_before) -> list:
    """Configure the executor of the worlds `starts` for their next subtask (their carry rows are
    scattered on the device); returns the worlds that begin a forward plan (sub 0 of B)."""
    c = s.c
    if done.any():
        c = c.replace(ended=c.ended & ~jnp.asarray(done))  # consumed verdicts
    if not len(starts):
        s.c = g.place(c)
        return []
    sub = np.asarray(s.fsm.subtask)
    loop = np.asarray(s.fsm.loop)
    # Read-outs of the tick routing is about (s.seen: the worlds that start now were idle since);
    # nothing here waits for a tick in flight.
    seen = s.seen
    ro = seen.ro
    q_now = np.asarray(seen.q_cmd)[starts]
    ro_obj, init_obj = np.asarray(ro.obj_pos), np.asarray(seen.init_ro.obj_pos)
    todo, steps_of, homing_rows, new_forward = [], [], [], []
    for j, wi in enumerate(starts):
        plan = s.plans[wi]
        step = (plan.forward if phase[wi] == fsm_lib.B_FORWARD else plan.reverse)[int(sub[wi])]
        st = step.subtask
        ranked = tuple(step.demo_ids) or tuple(d.id for d in fac.library.nearest(
            st.skill, dest_kind(g.task.objects, st), shapes.object_descriptor(g.task.object(st.obj)), k=8))
        extra = 0
        kind = "forward" if phase[wi] == fsm_lib.B_FORWARD else "reverse"
        if int(sub[wi]) == 0:
            if kind == "forward":
                new_forward.append(wi)
                # A forward plan that starts where the last one (or its reverse) left the arm
                # first goes home: from a pose next to a just-released object the executor's
                # first target can sweep the hand through it (loop forwards, CPU: 0.85 -> 1.00 on
                # container_block, 0.84 -> 0.95 on container_laptop with homing).
                if np.max(np.abs(q_now[j] - np.asarray(scene_lib.Q_HOME))) > HOME_TOL_RAD:
                    homing_rows.append(j)
                    extra = HOME_STEPS
            ref = ro_obj if kind == "forward" else init_obj   # 'back to initial' goals refer to the plan start
            s.set_pending(wi, Pending(kind=kind, start_chunk=s.chunk,
                                      fsm_path=fsm_lib.path_begin(kind, from_plan=phase_before[wi] == fsm_lib.A_PLAN),
                                      loop=int(loop[wi]), plan_ref=ref[wi].tolist(), task_id=plan.task_id))
        todo.append(SubtaskStart(subtask=st, demo_ids=ranked, mask=tuple(step.mask), extra_steps=extra))
        steps_of.append(step)
    c, begun = g.begin_subtasks(c, starts, todo, fac.library)
    for j, wi in enumerate(starts):
        p = s.pending[wi]
        gs = g.plan_steps[int(begun.goal[j])]
        p.spans.append({"goal_index": int(begun.goal[j]), "skill": gs.skill, "obj": gs.obj, "dest": gs.dest,
                        "start_step": (s.chunk - p.start_chunk) * H})
        p.texts.append(steps_of[j].text)
        p.skills.append(todo[j].subtask.skill)
        p.relevant |= set(int(x) for x in begun.masks[j])
    if homing_rows:
        hs = starts[np.asarray(homing_rows)]
        lift = ee_pose(ro).at[:, 2, 3].add(HOME_LIFT_M)   # every world's, on the device (fixed shapes); hs's are used
        c = copy_rows(scatter_fields(c, hs, homing=np.full(len(hs), HOME_STEPS)), hs, home_lift=lift)
    if new_forward:
        # Plan start: goals 'back to initial' refer to this state; anchors are the object clouds now.
        nfw = np.zeros(g.w, bool)
        nfw[new_forward] = True
        c = c.replace(init_ro=where_worlds(jnp.asarray(nfw), ro, c.init_ro))
    # Anchors for back-to-initial steps: the object's cloud at plan start, from the episode buffer
    # (selected and scattered on the device).
    back = [j for j in np.nonzero(begun.dest_id == 0)[0] if _forward_start_held(s, starts[j])]
    if back:
        rows_ = starts[np.asarray(back)]
        chunks, obj = np.zeros(g.w, np.int64), np.zeros(g.w, np.int64)
        chunks[rows_], obj[rows_] = s.fwd_start_chunk[rows_], begun.obj_id[np.asarray(back)]
        pts, ok = episode_buffer.object_points(s.buf, chunks, obj, PD)
        c = copy_rows(c, rows_, anchor_pts=pts, anchor_ok=ok)
    s.c = g.place(c)
    return new_forward


def _forward_start_held(s: GroupState, wi: int) -> bool:
    """Whether world wi's forward plan has a start chunk the episode buffer still holds."""
    c0 = int(s.fwd_start_chunk[wi])
    return c0 != NO_CHUNK and 1 <= s.chunk - c0 <= s.capacity   # written, and not yet overwritten
