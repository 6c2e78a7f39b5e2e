"""The factory's book of quotas and outcomes: what `--episodes N` admits, and what became of every attempt.

`RunBook` joins quotas.Quotas (exactly N stored episodes, spread over the run's tasks) and
outcomes.Outcomes (per-task counts, failures.jsonl) to the factory's round, through a few calls
that read routing's typed records and never change them:

    held = book.held(g, s, phase)            # [W] bool: worlds of full tasks ask for no verdict / plan
    tasks = book.open_tasks(g)               # the tasks a group's worlds may still be given
    rows = book.routed(g, s, events, r)      # before the RouteResult is applied: the round's failures
    book.applied(g, s, r, rows)              # after: chains begun and judged, failures written
    book.store(g, s, r.stores, storage, writer)   # admission against the quotas, then storage
    book.finish(groups, state)               # the recordings in flight when the run ends
"""

from __future__ import annotations

import dataclasses

import numpy as np

from radar_mjx import outcomes as outcomes_lib
from radar_mjx import quotas as quotas_lib
from radar_mjx.chunk import H


def run_tasks(groups) -> tuple[str, ...]:
    """The run's task ids in order: each group's task, or a scene group's proposals."""
    return tuple(dict.fromkeys(t for g in groups for t in g.registry))


class RunBook:
    """Quotas and outcomes of one run (see the module docstring). seed: recorded in failure rows."""

    def __init__(self, run_dir: str, groups, stages, balance: bool, seed: int):
        tasks = run_tasks(groups)
        self.quotas = quotas_lib.Quotas(tasks, stages, balance=balance)
        self.outcomes = outcomes_lib.Outcomes(run_dir, tasks)
        self.seed = seed
        self.in_flight_dropped = 0

    # what the round asks of whom ---------------------------------------------------------------
    def open_tasks(self, g) -> tuple[str, ...]:
        """Group g's tasks that may still store (all of them while their quotas have room)."""
        return self.quotas.open_tasks(tuple(g.registry))

    def held(self, g, s, phase: np.ndarray) -> np.ndarray | None:
        """[W] bool: worlds to hold (no verdict, no plan): a world in A of a group with no open task,
        a world in B or C whose plan's task is full (its recording could not be stored); None: none."""
        open_ = set(self.open_tasks(g))
        if len(open_) == len(g.registry):
            return None
        if not open_:
            return np.ones(g.w, bool)
        held = np.zeros(g.w, bool)
        for wi in np.nonzero(phase > 0)[0]:   # only a scene's proposals get here: some tasks full, some open
            plan = s.plans[wi]
            held[wi] = plan is not None and plan.task_id not in open_
        return held

    # routing's records -------------------------------------------------------------------------
    def routed(self, g, s, events, r) -> list:
        """The round's failures (outcomes.round_failures), read before `r` is applied to `s`."""
        return outcomes_lib.round_failures(events, s, r, world_ids=g.world_ids, seed=self.seed)

    def applied(self, g, s, r, rows) -> None:
        """After `r` was applied to `s`: the chains judged and begun, and the round's failures."""
        out = self.outcomes
        for o in r.outcomes:
            out.judged(o.task_id, o.kind, o.success)
        for b in r.begins:
            p = s.pending[b.world]
            if p is not None and len(p.spans) == 1:   # a chain's first subtask: a new recording
                out.begun(p.task_id or g.task.id, b.kind)
        out.failed(rows)

    def store(self, g, s, stores, storage, writer) -> None:
        """Admit routing's Store records against the quotas (quotas.admission, a storage event at a
        time) and store those admitted (storage.EpisodeStore); count and log the rest."""
        rows = []
        step = s.routed_chunk * H
        for event in quotas_lib.storage_events(stores):
            task = event[0].pending.task_id or g.task.id
            acts = quotas_lib.admission([rec.pending.kind for rec in event], self.quotas.slots(task))
            for rec, act in zip(event, acts):
                kw = dict(task=task, world=int(g.world_ids[rec.world]), seed=self.seed, step=step)
                if act == quotas_lib.QUOTA:
                    writer.discard("quota")
                    rows.append(outcomes_lib.refused(rec.pending, "quota", **kw))
                    continue
                if act == quotas_lib.SINGLE:
                    rec = dataclasses.replace(rec, pending=quotas_lib.as_single(rec.pending))
                res = storage.store(g, s, rec)
                if res == "stored":
                    self.quotas.record(task)
                    self.outcomes.stored(rec.pending, task)
                else:
                    rows.append(outcomes_lib.refused(rec.pending, res, **kw))
        self.outcomes.failed(rows)

    # the end -----------------------------------------------------------------------------------
    def finish(self, groups, state) -> None:
        """Log the recordings still in flight (dropped: the run ended) and close failures.jsonl."""
        rows = [r for g, s in zip(groups, state) for r in outcomes_lib.in_flight(s, world_ids=g.world_ids,
                                                                                 seed=self.seed)]
        self.in_flight_dropped = len(rows)
        self.outcomes.failed(rows)
        self.outcomes.close()

    def summary(self) -> dict:
        """summary.json's entries: quotas, per_task, in_flight_dropped, quota_dropped."""
        return {"in_flight_dropped": self.in_flight_dropped, "quota_dropped": self.outcomes.count("quota"),
                "quotas": self.quotas.summary(), "per_task": self.outcomes.summary()}
