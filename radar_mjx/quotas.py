"""Episode quotas of `--episodes N`: exactly N stored episodes, spread over the run's tasks.

`--balance on` (the default): each of the run's T tasks (a registry task's group, a scene's fixed
task, or a scene's proposals) gets q = N // T episodes, and the r = N % T slots left over go, one
each, to the first tasks that reach q (first come, so a slow task never holds the run for an extra
it was given in advance). Every task gets q or q + 1; with N >= T every task is represented. A task
with no slot left stores nothing more: its worlds hold (a group of one task asks for no verdict and
no plan) or plan only the tasks still open (a scene's proposals). The run ends when all N are stored
(stop_reason "episodes") or at its duration / step bound, with the tasks that fell short named in
summary.json (`quotas.short`).

`--balance off`: one pool of N, first come (the order of earlier versions; until N is reached
nothing differs from them).

A D pair (forward + reverse) takes two slots. Where its task has one slot left, the forward is
stored alone as single storage (fsm path ... C E, like a forward whose reverse failed: E is the
storage action "forward only") and the reverse is dropped (failures.jsonl: cause `quota`). Dropping
the whole pair instead could starve a task whose reverses all succeed.

Stages: `generate --resume RUN --episodes M` extends a run made with N < M. A resume re-derives the
run from its start, so the quotas are stages (N, M): N's quotas hold until N episodes are stored,
exactly as in the original run, then M's (config.json `episode_stages`). 0 as the last stage: no
limit after the ones before.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from radar_mjx import fsm as fsm_lib
from radar_mjx.records import Pending

STORE, SINGLE, QUOTA = "store", "single", "quota"   # admission of one recording (see `admission`)


def admission(kinds: Sequence[str], slots: int | None) -> tuple[str, ...]:
    """How the recordings of one storage event (kinds: ("forward",) for E, ("forward", "reverse")
    for a D pair) are admitted when their task has `slots` left (None: no limit): STORE, SINGLE (a
    D pair's forward stored alone, as E) or QUOTA (dropped)."""
    n = len(kinds)
    if slots is None or slots >= n:
        return (STORE,) * n
    if slots <= 0:
        return (QUOTA,) * n
    if tuple(kinds) == ("forward", "reverse"):   # one slot for a pair: the forward alone
        return (SINGLE, QUOTA)
    return (STORE,) * slots + (QUOTA,) * (n - slots)


def as_single(p: Pending) -> Pending:
    """A D pair's forward recording relabelled as single storage (fsm path ... C D -> ... C E)."""
    dual, single = tuple(fsm_lib.path_end("forward", dual=True)), tuple(fsm_lib.path_end("forward", dual=False))
    if p.kind != "forward" or p.fsm_path[-len(dual):] != dual:
        raise ValueError(f"as_single: not a dual-storage forward (kind {p.kind}, path {p.fsm_path})")
    return dataclasses.replace(p, fsm_path=p.fsm_path[:-len(dual)] + single)


def storage_events(stores: Sequence) -> list[tuple]:
    """routing.Store records grouped into storage events: consecutive records of one world (a D
    pair: its forward, then its reverse), in order."""
    out: list[list] = []
    for rec in stores:
        if out and out[-1][-1].world == rec.world:
            out[-1].append(rec)
        else:
            out.append([rec])
    return [tuple(e) for e in out]


class Quotas:
    """The quota book of one run. tasks: the run's task ids, in order; stages: increasing episode
    totals (the last may be 0: no limit; an empty tuple: no limit at all); balance: per-task quotas
    (True) or one first-come pool (False). `stored` counts every stored episode by task."""

    def __init__(self, tasks: Sequence[str], stages: Sequence[int], balance: bool = True):
        self.tasks = tuple(dict.fromkeys(tasks))
        if not self.tasks:
            raise ValueError("Quotas: a run has at least one task")
        st = tuple(int(n) for n in stages)
        if any(n < 0 for n in st) or any(b <= a for a, b in zip(st, st[1:]) if b):
            raise ValueError(f"Quotas: stages must be increasing positive totals (a last 0: no limit), got {st}")
        if 0 in st[:-1]:
            raise ValueError(f"Quotas: only the last stage may be 0 (no limit), got {st}")
        self.stages = st
        self.balance = balance
        self.stage = 0
        self.stored = dict.fromkeys(self.tasks, 0)
        self._advance()

    @property
    def total(self) -> int:
        """The current stage's episode total (0: no limit)."""
        return self.stages[self.stage] if self.stages else 0

    @property
    def stored_total(self) -> int:
        return sum(self.stored.values())

    def share(self) -> tuple[int, int]:
        """(q, r) of the current stage: every task's base quota and the first-come extra slots."""
        return divmod(self.total, len(self.tasks))

    def slots(self, task: str) -> int | None:
        """Episodes `task` may still store now (None: no limit)."""
        if task not in self.stored:
            raise KeyError(f"Quotas: {task!r} is not a task of this run ({', '.join(self.tasks)})")
        n = self.total
        if not n:
            return None
        if not self.balance:
            return max(0, n - self.stored_total)
        q, r = self.share()
        s = self.stored[task]
        extras_left = r - sum(max(0, v - q) for v in self.stored.values())
        return max(0, q - s) + (1 if extras_left > 0 and s <= q else 0)

    def is_open(self, task: str) -> bool:
        return self.slots(task) != 0

    def open_tasks(self, tasks: Sequence[str]) -> tuple[str, ...]:
        """Those of `tasks` that may still store."""
        return tuple(t for t in tasks if self.is_open(t))

    def record(self, task: str) -> None:
        """One episode of `task` was stored."""
        self.stored[task] += 1
        self._advance()

    def _advance(self) -> None:
        while self.stages and self.stage < len(self.stages) - 1 and self.stored_total >= self.stages[self.stage]:
            self.stage += 1

    @property
    def met(self) -> bool:
        """The last stage's total is stored (never with no limit)."""
        return bool(self.total) and self.stage == len(self.stages) - 1 and self.stored_total >= self.total

    def short(self) -> dict[str, int]:
        """Tasks below their base quota q of the current stage and how many they miss (balance on;
        with balance off, {"all": missing} when the pool is not full)."""
        if not self.total:
            return {}
        if not self.balance:
            miss = self.total - self.stored_total
            return {"all": miss} if miss > 0 else {}
        q, _ = self.share()
        return {t: q - s for t, s in self.stored.items() if s < q}

    def summary(self) -> dict:
        """summary.json's `quotas` entry."""
        q, r = self.share() if self.total else (None, None)
        return {"balance": "on" if self.balance else "off", "stages": list(self.stages), "episodes": self.total,
                "per_task_base": q if self.balance else None, "first_come_extras": r if self.balance else None,
                "stored": dict(self.stored), "short": self.short(), "met": self.met}
