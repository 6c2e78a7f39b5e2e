"""The per-task table of `radar-mjx inspect`: attempts, success, storage, false successes, failure causes.

    rows = task_rows(read_run(run))          # one TaskRow per task of the run (report.task_order)
    print(format_table(rows))                # fixed-width text; long task ids end in "…"

Sources: summary.json `per_task` (forwards begun; outcomes.TaskCounts), planner_stats.json (chains
judged and judged a success: the planner's own statistics, equal to per_task's), manifest.jsonl
(stored episodes), failures.jsonl (outcomes.Failure rows: causes, dropped recordings). A run made
before failures.jsonl existed shows "-" where a source is missing.
"""

from __future__ import annotations

import collections
import dataclasses

from radar_mjx.report import RunFiles, task_order

DROPS = ("quota", "in_flight")   # recordings dropped by the run's bound, not failed attempts
TASK_WIDTH = 24


@dataclasses.dataclass(frozen=True)
class TaskRow:
    """One task. attempts: forwards begun (None: not recorded); forward_ok / forward_judged and
    reverse_ok / reverse_judged: chains judged a success / judged (VQA); stored_D / stored_E: stored
    forward episodes of dual / single storage; stored_reverse; false_successes: recordings the VQA
    judged a success whose goal did not hold (stored or dropped); dropped: recordings of quota and
    in_flight rows; causes: (cause, count) of the other failures.jsonl rows, most frequent first."""

    task: str
    attempts: int | None
    forward_ok: int | None
    forward_judged: int | None
    reverse_ok: int | None
    reverse_judged: int | None
    stored_D: int
    stored_E: int
    stored_reverse: int
    false_successes: int
    dropped: int | None
    causes: tuple[tuple[str, int], ...]

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["causes"] = dict(self.causes)
        return d


def _false(r: dict) -> bool:
    return bool(r.get("verdict")) and r.get("ground_truth") is False


def task_rows(data: RunFiles) -> list[TaskRow]:
    """A TaskRow per task of the run, in the run's order (report.task_order, plus failures' tasks)."""
    per = data.summary.get("per_task", {})
    stats = data.planner_stats.get("tasks", {})
    has_stats = "tasks" in data.planner_stats
    have_failures = data.failures is not None
    fails = data.failures or []
    order = task_order(data) + sorted({r["task"] for r in fails} - set(task_order(data)))
    out = []
    for t in order:
        rs = [r for r in data.manifest if r["task"] == t]
        fw = [r for r in rs if r["kind"] == "forward"]
        fr = [r for r in fails if r["task"] == t]
        judged = {k: stats[t][k] if t in stats else ([0, 0] if has_stats else None) for k in ("forward", "reverse")}
        causes = collections.Counter(r["cause"] for r in fr if r["cause"] not in DROPS)
        out.append(TaskRow(
            task=t, attempts=per[t]["forward_started"] if t in per else (0 if per else None),
            forward_ok=None if judged["forward"] is None else judged["forward"][0],
            forward_judged=None if judged["forward"] is None else judged["forward"][1],
            reverse_ok=None if judged["reverse"] is None else judged["reverse"][0],
            reverse_judged=None if judged["reverse"] is None else judged["reverse"][1],
            stored_D=sum(r["fsm_path"][-1] == "D" for r in fw), stored_E=sum(r["fsm_path"][-1] != "D" for r in fw),
            stored_reverse=len(rs) - len(fw), false_successes=sum(map(_false, rs)) + sum(map(_false, fr)),
            dropped=sum(r["cause"] in DROPS for r in fr) if have_failures else None,
            causes=tuple(sorted(causes.items(), key=lambda kv: (-kv[1], kv[0])))))
    return out


def fit(text: str, width: int) -> str:
    """text cut to `width` characters, the last one "…" where it was longer."""
    return text if len(text) <= width else text[:width - 1] + "…"


def _rate(k: int | None, n: int | None) -> str:
    if k is None or n is None:
        return "-"
    return f"{k}/{n} {k / n:.2f}" if n else "0/0"


def _n(v) -> str:
    return "-" if v is None else str(v)


COLUMNS = (("attempts", 8), ("forward ok", 13), ("reverse ok", 13), ("D", 4), ("E", 4), ("rev", 4),
           ("false", 5), ("drop", 5))


def format_table(rows: list[TaskRow], top: int = 3) -> str:
    """The table as text: a header and a line per task; the task id fits TASK_WIDTH characters and
    the causes (the `top` most frequent, "cause n") come last, so no column moves."""
    head = f"{'task':<{TASK_WIDTH}} " + " ".join(f"{c:>{w}}" for c, w in COLUMNS) + "  top failure causes"
    lines = [head]
    for r in rows:
        cells = (_n(r.attempts), _rate(r.forward_ok, r.forward_judged), _rate(r.reverse_ok, r.reverse_judged),
                 str(r.stored_D), str(r.stored_E), str(r.stored_reverse), str(r.false_successes), _n(r.dropped))
        causes = ", ".join(f"{c} {n}" for c, n in r.causes[:top]) or "-"
        lines.append(f"{fit(r.task, TASK_WIDTH):<{TASK_WIDTH}} "
                     + " ".join(f"{v:>{w}}" for v, (_, w) in zip(cells, COLUMNS)) + f"  {causes}")
    return "\n".join(lines)
