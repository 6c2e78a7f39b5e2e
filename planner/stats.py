"""Run statistics of the planner: request rounds (`RoundLog`) and task/skill success
(`SuccessStats`, persisted with the run as JSON and read by task proposal).

A *round* is one batched call of one stage for every world that needed it at that moment;
`RoundStats` records how many requests it carried, its wall-clock latency and why replies
failed (transport errors) or were refused (parse/validation rejections), by code.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import threading
from collections.abc import Iterable

STAGES = ("ground", "plan", "vqa_question", "vqa_answer", "decode")


@dataclasses.dataclass(frozen=True)
class RoundStats:
    """One request round: `stage`, plan `attempt` (1 for VQA stages), `requests` sent,
    `latency_s` wall clock of the whole round (s), `errors` {reason: count} of replies that
    never arrived, `rejections` {code: count} of replies refused, transport `retries`."""

    stage: str
    attempt: int
    requests: int
    latency_s: float
    errors: dict = dataclasses.field(default_factory=dict)
    rejections: dict = dataclasses.field(default_factory=dict)
    retries: int = 0


TRANSPORT_ERRORS = ("connection", "timeout", "budget")
"""Reply errors that mean the server was not reached or did not answer (besides http_5xx)."""


def is_transport_error(reason: str) -> bool:
    """True for a reply error that says nothing about the model, only that the server failed."""
    return reason in TRANSPORT_ERRORS or (reason.startswith("http_5") and len(reason) == 8)


class RoundLog:
    """Every round of a run (the last `keep` kept in full) plus per-stage totals.

    `unreachable_streak` counts the rounds in a row in which every request failed with a transport
    error (server down or silent, after the client's retries); any round with an answer resets it.
    `last_transport_error` is the reason of the last such failure.
    """

    def __init__(self, keep: int = 10000):
        self.unreachable_streak = 0
        self.last_transport_error = ""
        self.rounds: collections.deque[RoundStats] = collections.deque(maxlen=keep)
        self._tot = {s: {"rounds": 0, "requests": 0, "latency_s": 0.0, "max_latency_s": 0.0, "retries": 0,
                         "errors": collections.Counter(), "rejections": collections.Counter()} for s in STAGES}
        self._lock = threading.Lock()

    def add(self, r: RoundStats) -> None:
        with self._lock:
            self.rounds.append(r)
            t = self._tot[r.stage]
            t["rounds"] += 1
            t["requests"] += r.requests
            t["latency_s"] += r.latency_s
            t["max_latency_s"] = max(t["max_latency_s"], r.latency_s)
            t["retries"] += r.retries
            t["errors"].update(r.errors)
            t["rejections"].update(r.rejections)
            transport = {k: n for k, n in r.errors.items() if is_transport_error(k)}
            if r.requests and sum(transport.values()) == r.requests:
                self.unreachable_streak += 1
                self.last_transport_error = max(transport, key=transport.get)
            elif r.requests:
                self.unreachable_streak = 0

    def summary(self) -> dict:
        """Per stage: rounds, requests, requests_per_round, mean/max round latency (s),
        retries, errors and rejections by reason."""
        with self._lock:
            out = {}
            for s, t in self._tot.items():
                n = t["rounds"]
                out[s] = {"rounds": n, "requests": t["requests"],
                          "requests_per_round": round(t["requests"] / n, 2) if n else 0.0,
                          "mean_latency_s": round(t["latency_s"] / n, 6) if n else 0.0,
                          "max_latency_s": round(t["max_latency_s"], 6), "retries": t["retries"],
                          "errors": dict(t["errors"]), "rejections": dict(t["rejections"])}
            return out


def _counts() -> list[int]:
    return [0, 0]   # [successes, attempts]


class SuccessStats:
    """Success counts per task (forward and reverse) and per skill, for one run.

    Thread-safe. JSON layout: {"tasks": {id: {"forward": [succ, att], "reverse": [succ, att]}},
    "skills": {skill: [succ, att]}}.
    """

    def __init__(self):
        self.tasks: dict[str, dict[str, list[int]]] = {}
        self.skills: dict[str, list[int]] = {}
        self._lock = threading.Lock()

    def record_task(self, task_id: str, success: bool, phase: str = "forward") -> None:
        """Count one forward or reverse attempt of a task."""
        if phase not in ("forward", "reverse"):
            raise ValueError(f"phase must be 'forward' or 'reverse', got {phase!r}")
        with self._lock:
            c = self.tasks.setdefault(task_id, {"forward": _counts(), "reverse": _counts()})[phase]
            c[0] += bool(success)
            c[1] += 1

    def record_skill(self, skill: str, success: bool) -> None:
        """Count one executed subtask of a skill."""
        with self._lock:
            c = self.skills.setdefault(skill, _counts())
            c[0] += bool(success)
            c[1] += 1

    def record_skills(self, outcomes: Iterable[tuple[str, bool]]) -> None:
        for skill, ok in outcomes:
            self.record_skill(skill, ok)

    def attempts(self, task_id: str, phase: str = "forward") -> int:
        with self._lock:
            return self.tasks.get(task_id, {}).get(phase, _counts())[1]

    def successes(self, task_id: str, phase: str = "forward") -> int:
        with self._lock:
            return self.tasks.get(task_id, {}).get(phase, _counts())[0]

    def rate(self, task_id: str, phase: str = "forward") -> float:
        """Success rate of a task phase (0 before any attempt)."""
        with self._lock:
            s, n = self.tasks.get(task_id, {}).get(phase, _counts())
        return s / n if n else 0.0

    def skill_rate(self, skill: str) -> float:
        with self._lock:
            s, n = self.skills.get(skill, _counts())
        return s / n if n else 0.0

    def total_attempts(self, phase: str = "forward") -> int:
        with self._lock:
            return sum(t[phase][1] for t in self.tasks.values())

    def to_dict(self) -> dict:
        with self._lock:
            return {"tasks": {k: {p: list(c) for p, c in v.items()} for k, v in self.tasks.items()},
                    "skills": {k: list(v) for k, v in self.skills.items()}}

    @staticmethod
    def from_dict(d: dict) -> "SuccessStats":
        s = SuccessStats()
        for k, v in d.get("tasks", {}).items():
            s.tasks[k] = {p: [int(v.get(p, [0, 0])[0]), int(v.get(p, [0, 0])[1])] for p in ("forward", "reverse")}
        for k, v in d.get("skills", {}).items():
            s.skills[k] = [int(v[0]), int(v[1])]
        return s

    def save(self, path: str) -> None:
        """Write JSON atomically (temporary name, then rename)."""
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = f"{path}.tmp"
        with open(tmp, "w") as f:
            json.dump(self.to_dict(), f, indent=1, sort_keys=True)
        os.replace(tmp, path)

    @staticmethod
    def load(path: str) -> "SuccessStats":
        """Read a file written by save; a missing file gives empty statistics."""
        if not os.path.exists(path):
            return SuccessStats()
        with open(path) as f:
            try:
                d = json.load(f)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: not a success-statistics JSON file ({e})") from None
        return SuccessStats.from_dict(d)
