"""Typed host records of the factory: what a recording collects while it runs, and the run's counters.

A world's recording in progress is a `Pending` (frozen: routing returns new ones, the factory keeps
them in its `GroupState`); each subtask adds a `Span` (its goal and control-step range, for replay)
when it begins and a `Verdict` (the VQA outcome) plus the held predicate when it is judged. A
finished forward waits for its reverse as a `Parked`. `RunCounters` are the run's event counts,
summed from routing's per-round deltas and the storage decisions.
"""

from __future__ import annotations

import dataclasses

from radar_mjx.fsm import RESPAWN_CAUSES


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One subtask's success check: the VQA question and answer, the strict boolean, and whether
    every stage replied (a verdict that was not received never stores anything)."""

    question: str
    answer: str
    verdict: bool
    received: bool

    def to_meta(self) -> dict:
        """The episode metadata's form (`subtask_vqa` entries)."""
        return {"question": self.question, "answer": self.answer, "verdict": self.verdict, "received": self.received}


@dataclasses.dataclass(frozen=True)
class Span:
    """One subtask of a recording, for `radar-mjx replay`: its goal (index into the group's plan
    steps: task.forward + task.reverse, or the composed goal table) and the control steps
    [start_step, start_step + num_steps) its hold counter ran over, from the recording's start.
    num_steps is None while the subtask runs (it is set when the subtask is judged)."""

    goal_index: int
    skill: str
    obj: str
    dest: str
    start_step: int
    num_steps: int | None = None

    def to_meta(self) -> dict:
        """The episode metadata's form (`predicate_record.spans` entries; closed spans only)."""
        return {"goal_index": self.goal_index, "skill": self.skill, "obj": self.obj, "dest": self.dest,
                "start_step": self.start_step, "num_steps": self.num_steps}


@dataclasses.dataclass(frozen=True)
class Pending:
    """A recording in progress for one world (host): chunk range, subtask verdicts, replay spans.

    Its records and replay states are not copied per tick: they stay in the group's episode buffer
    (GroupState.buf) and are gathered once, when the recording is stored. kind: forward | reverse;
    start_chunk: the tick it began at; verdicts / truths: per judged subtask, the Verdict and the
    held predicate; texts / skills: per begun subtask; relevant: object ids of the cloud masks;
    fsm_path: FSM letters so far; loop: B->C->B loop index; spans: per begun subtask (Span);
    plan_ref: [K][3] object positions at plan start (m); task_id: the plan's task (a composed
    chain's id in an open-proposal scene)."""

    kind: str
    start_chunk: int
    verdicts: tuple[Verdict, ...] = ()
    truths: tuple[bool, ...] = ()
    texts: tuple[str, ...] = ()
    skills: tuple[str, ...] = ()
    relevant: frozenset = frozenset()
    fsm_path: tuple[str, ...] = ()
    loop: int = 0
    spans: tuple[Span, ...] = ()
    plan_ref: tuple = ()
    task_id: str = ""

    def judged(self, verdict: Verdict, truth: bool, num_steps: int) -> "Pending":
        """With the last subtask's verdict and held predicate; its open span closes at num_steps."""
        spans = self.spans
        if spans and spans[-1].num_steps is None:
            spans = spans[:-1] + (dataclasses.replace(spans[-1], num_steps=int(num_steps)),)
        return dataclasses.replace(self, verdicts=self.verdicts + (verdict,), truths=self.truths + (bool(truth),),
                                   spans=spans)

    def begun(self, span: Span, text: str, skill: str, mask) -> "Pending":
        """With one more subtask begun: its span, instruction, skill and cloud-mask ids."""
        return dataclasses.replace(self, spans=self.spans + (span,), texts=self.texts + (text,),
                                   skills=self.skills + (skill,), relevant=self.relevant | {int(x) for x in mask})

    def ended(self, letters) -> "Pending":
        """With the FSM letters its storage adds (fsm.path_end)."""
        return dataclasses.replace(self, fsm_path=self.fsm_path + tuple(letters))

    @property
    def verdict(self) -> bool:
        """Every subtask judged a success (False with none)."""
        return all(v.verdict for v in self.verdicts) if self.verdicts else False

    @property
    def ground_truth(self) -> bool:
        """Every subtask's goal held (False with none)."""
        return all(self.truths) if self.truths else False


@dataclasses.dataclass(frozen=True)
class Parked:
    """A finished forward waiting for its reverse to decide dual (D) or single (E) storage:
    the recording and the chunk it ended before."""

    pending: Pending
    end_chunk: int


@dataclasses.dataclass
class RunCounters:
    """The run's event counts (summary.json, progress.jsonl). D / E: dual / single storage events;
    discarded_forward: forwards dropped (failed, no verdict, blow-up); stored: episodes queued
    with the writer; gated: refused by --gate ground-truth; too_long: outgrew the episode buffer;
    vqa_checks / plan_requests: worlds sent to the planner; respawns: scenes respawned, by cause
    in respawn_causes (fsm.RESPAWN_CAUSES)."""

    D: int = 0
    E: int = 0
    discarded_forward: int = 0
    stored: int = 0
    gated: int = 0
    too_long: int = 0
    vqa_checks: int = 0
    plan_requests: int = 0
    respawns: int = 0
    respawn_causes: dict = dataclasses.field(default_factory=lambda: {k: 0 for k in RESPAWN_CAUSES})

    def add(self, other: "RunCounters") -> None:
        """Add another set of counts (a round's delta) to these, in place."""
        for f in dataclasses.fields(self):
            if f.name == "respawn_causes":
                for k, v in other.respawn_causes.items():
                    self.respawn_causes[k] = self.respawn_causes.get(k, 0) + v
            else:
                setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
