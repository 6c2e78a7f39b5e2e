"""Per-task outcomes of a run: attempts, successes, storage, and every attempt that stored nothing.

`<run>/failures.jsonl` has one row per recording that did not become a stored episode, with its
cause (a `Failure`); summary.json's `per_task` has the counts (`TaskCounts`) that `radar-mjx
inspect` prints beside the manifest's. Causes, in the order a recording meets them:

    timeout             the subtask reached its time limit before the executor finished and the
                        scene settled, and the VQA judged it failed
    vqa_fail            the executor finished in time, the VQA judged the subtask failed (the held
                        goal predicate agrees)
    vqa_false_negative  the VQA judged the subtask failed although its goal held (a label error)
    no_verdict          the VLM gave no verdict (no reply, after retries)
    physics             the physics blew up (non-finite state, an object off the table); the scene
                        is respawned
    reverse_lost        a forward that succeeded, dropped because its reverse ended without a
                        verdict (no_verdict, physics, or the run's end): D or E was never decided
    too_long            the recording outgrew the episode buffer (--episode-buffer-s)
    gated               refused by --gate ground-truth (verdict success, goal not held)
    quota               its task's --episodes quota was full (quotas.py)
    in_flight           still running when the run ended
    empty               a recording of no control step (not expected; counted so nothing is lost)

A forward that failed (timeout ... no_verdict) is discarded; a reverse that failed makes its
forward single storage (E). Every forward begun ends as exactly one of: judged (a success or one
of the first four causes), physics, in_flight; every forward judged a success as exactly one of:
stored (D or E), reverse_lost, too_long, gated, quota. The same holds for reverses (without
reverse_lost). tests/factory/test_outcomes.py checks these sums on a run.

The file is appended a round at a time (each row one write of JSON + newline, flushed; a torn last
line is skipped by its readers). A resumed run re-derives the run from its start, so it rewrites the
file from its first row and ends with the uninterrupted run's rows.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from radar_mjx.chunk import H, SETTLE_STEPS
from radar_mjx.datasets.ledger import FAILURES
from radar_mjx.envs import predicates
from radar_mjx.records import Pending, Verdict

JUDGED_CAUSES = ("timeout", "vqa_fail", "vqa_false_negative", "no_verdict")
CAUSES = JUDGED_CAUSES + ("physics", "reverse_lost", "too_long", "gated", "quota", "in_flight", "empty")


@dataclasses.dataclass(frozen=True)
class Failure:
    """One recording that was not stored (a failures.jsonl row). task: the plan's task; world: the
    world's index in the run; seed; loop_index: B->C->B loop; kind: forward | reverse; cause: CAUSES;
    step: the run's control step (per world) at which it ended; num_steps: control steps it recorded;
    subtask / skill: the subtask whose check ended it (None where none did); vqa: that check
    (records.Verdict) or None; verdict / ground_truth: the recording's (every judged subtask judged
    a success / its goal held; None for one still running); respawn: its scene was respawned."""

    task: str
    world: int
    seed: int
    loop_index: int
    kind: str
    cause: str
    step: int
    num_steps: int
    subtask: int | None = None
    skill: str | None = None
    vqa: Verdict | None = None
    verdict: bool | None = None
    ground_truth: bool | None = None
    respawn: bool = False

    def to_row(self) -> dict:
        d = dataclasses.asdict(self)
        d["vqa"] = None if self.vqa is None else self.vqa.to_meta()
        return d


def _row(p: Pending, cause: str, *, task: str, world: int, seed: int, step: int, kind: str | None = None,
         judged: bool = True, respawn: bool = False, subtask_check: bool = False) -> Failure:
    """The Failure of recording p (its last judged subtask named where `subtask_check`)."""
    last = len(p.verdicts) - 1
    return Failure(task=p.task_id or task, world=world, seed=seed, loop_index=p.loop, kind=kind or p.kind,
                   cause=cause, step=step, num_steps=max(0, step - p.start_chunk * H),
                   subtask=last if subtask_check else None, skill=p.skills[last] if subtask_check else None,
                   vqa=p.verdicts[-1] if subtask_check else None, verdict=p.verdict if judged else None,
                   ground_truth=p.ground_truth if judged else None, respawn=respawn)


def judged_cause(received: bool, verdict: bool, truth: bool, settled: bool) -> str:
    """Why a judged subtask ended its chain (a failed verdict or none): JUDGED_CAUSES."""
    if not received:
        return "no_verdict"
    if verdict:
        raise ValueError("judged_cause: a positive verdict ends no chain in failure")
    if truth:
        return "vqa_false_negative"
    return "vqa_fail" if settled else "timeout"


def round_failures(events, state, result, *, world_ids, seed: int) -> list[Failure]:
    """The recordings one routed round ends without storage (pure: reads routing.RoundEvents `events`,
    the GroupState `state` as it was before `result` (routing.RouteResult) is applied): failed
    chains (JUDGED_CAUSES), blow-ups (physics), and forwards whose reverse ended without a verdict."""
    seen = events.seen
    step = state.routed_chunk * H
    respawned = set() if result.respawn is None else {int(x) for x in result.respawn.rows}
    where = {int(w): j for j, w in enumerate(np.asarray(events.verdict_rows).tolist())}
    hold, settle, nsub = (np.asarray(a) for a in (seen.hold, seen.settle, seen.nsub))
    task = state.static.task_id
    out = []
    for o in result.outcomes:
        wi = o.world
        p = state.pending[wi]
        if o.success or p is None:
            continue
        v = events.verdicts[where[wi]]
        truth = bool(hold[wi] >= predicates.HOLD_STEPS)
        judged = p.judged(Verdict(v.question, v.answer, bool(v.verdict), bool(v.received)), truth, int(nsub[wi]))
        cause = judged_cause(bool(v.received), bool(v.verdict), truth, bool(settle[wi] >= SETTLE_STEPS))
        kw = dict(task=task, world=int(world_ids[wi]), seed=seed, step=step, respawn=wi in respawned)
        out.append(_row(judged, cause, subtask_check=True, **kw))
        parked = state.fwd_done.get(wi)
        if o.kind == "reverse" and not v.received and parked is not None:
            out.append(_row(parked.pending, "reverse_lost", **kw))
    for wi in np.nonzero(np.asarray(events.blow))[0].tolist():
        kw = dict(task=task, world=int(world_ids[wi]), seed=seed, step=step, respawn=wi in respawned)
        if state.pending[wi] is not None:
            out.append(_row(state.pending[wi], "physics", judged=False, **kw))
        if state.fwd_done.get(wi) is not None:
            out.append(_row(state.fwd_done[wi].pending, "reverse_lost", **kw))
    return out


def refused(p: Pending, cause: str, *, task: str, world: int, seed: int, step: int) -> Failure:
    """A finished recording that storage refused (too_long, gated, quota, empty)."""
    return _row(p, cause, task=task, world=world, seed=seed, step=step)


def in_flight(state, *, world_ids, seed: int) -> list[Failure]:
    """The recordings of one group still running when the run ends (a running forward or reverse:
    in_flight; the forward a running reverse belongs to: reverse_lost)."""
    step = state.routed_chunk * H
    out = []
    for wi, p in enumerate(state.pending):
        kw = dict(task=state.static.task_id, world=int(world_ids[wi]), seed=seed, step=step)
        if p is not None:
            out.append(_row(p, "in_flight", judged=False, **kw))
        if state.fwd_done.get(wi) is not None:
            out.append(_row(state.fwd_done[wi].pending, "reverse_lost", **kw))
    return out


@dataclasses.dataclass
class TaskCounts:
    """One task's counts (summary.json `per_task`). *_started: chains begun; *_judged / *_ok: chains
    judged and judged a success (planner_stats.json's attempts and successes); stored_forward_D /
    stored_forward_E / stored_reverse: episodes stored (the manifest's); failures: {kind: {cause: n}}
    of failures.jsonl."""

    forward_started: int = 0
    forward_judged: int = 0
    forward_ok: int = 0
    reverse_started: int = 0
    reverse_judged: int = 0
    reverse_ok: int = 0
    stored_forward_D: int = 0
    stored_forward_E: int = 0
    stored_reverse: int = 0
    failures: dict = dataclasses.field(default_factory=lambda: {"forward": {}, "reverse": {}})


class Outcomes:
    """The run's per-task counts and its failures.jsonl (opened fresh: a resumed run rewrites it)."""

    def __init__(self, run_dir: str, tasks=()):
        self.tasks: dict[str, TaskCounts] = {t: TaskCounts() for t in tasks}
        self.path = os.path.join(run_dir, FAILURES)
        self._f = open(self.path, "w")

    def _task(self, t: str) -> TaskCounts:
        return self.tasks.setdefault(t, TaskCounts())

    def begun(self, task: str, kind: str) -> None:
        c = self._task(task)
        setattr(c, f"{kind}_started", getattr(c, f"{kind}_started") + 1)

    def judged(self, task: str, kind: str, success: bool) -> None:
        c = self._task(task)
        setattr(c, f"{kind}_judged", getattr(c, f"{kind}_judged") + 1)
        setattr(c, f"{kind}_ok", getattr(c, f"{kind}_ok") + int(success))

    def stored(self, p: Pending, task: str) -> None:
        """Recording p (of `task`, unless it names its own) was stored."""
        c = self._task(p.task_id or task)
        if p.kind == "reverse":
            c.stored_reverse += 1
        elif p.fsm_path and p.fsm_path[-1] == "D":
            c.stored_forward_D += 1
        else:
            c.stored_forward_E += 1

    def failed(self, rows) -> None:
        """Count and append failures (one write and a flush for all of them)."""
        if not rows:
            return
        for r in rows:
            f = self._task(r.task).failures[r.kind]
            f[r.cause] = f.get(r.cause, 0) + 1
        self._f.write("".join(json.dumps(r.to_row()) + "\n" for r in rows))
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            os.fsync(self._f.fileno())
            self._f.close()

    def summary(self) -> dict:
        """summary.json's `per_task`: {task: TaskCounts as a dict}."""
        return {t: dataclasses.asdict(c) for t, c in self.tasks.items()}

    def count(self, cause: str) -> int:
        """Failures of `cause` over every task and kind."""
        return sum(c.failures[k].get(cause, 0) for c in self.tasks.values() for k in ("forward", "reverse"))
