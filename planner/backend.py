"""The VLM backend contract: five async batch stages over lists of worlds, and a name registry.

A backend turns stage requests into raw text replies (JSON for every stage); the planner
parses and validates every reply the same way whatever produced it, so the embedded
`scene-oracle` and an HTTP model are judged by one set of rules. A backend never raises for
one world's failure: it returns `Reply(text=None, error=<reason>)` for that world.

    ground       (image, segment ids)                     -> Grounding JSON
    plan         (grounding, ranked candidate tasks, demos) -> Plan JSON (task, forward, reverse)
    vqa_question (command)                                -> {"question": ...}
    vqa_answer   (question, final image)                  -> {"answer": ...}
    decode       (command, question, answer)              -> {"verdict": "true"|"false"}

Backends register by name (`@register_backend("scene-oracle")`); `make_backend(name, **kw)`
builds one, the default being `scene-oracle`.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

from radar_mjx.planner.schema import Grounding
from radar_mjx.planner.validate import DemoCatalog
from radar_mjx.planner.worlds import VqaCheck, WorldState

DEFAULT_BACKEND = "scene-oracle"
_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A task offered to the plan stage: registry id, instruction, UCB score, and the run's
    success statistics behind it (forward successes / attempts)."""

    task_id: str
    instruction: str
    score: float = 0.0
    successes: int = 0
    attempts: int = 0


@dataclasses.dataclass(frozen=True, eq=False)
class GroundRequest:
    """Ground one world: name and describe segments `segments` (o1..oK) seen in its image."""

    world: WorldState
    segments: tuple[str, ...]
    attempt: int = 1
    feedback: str = ""


@dataclasses.dataclass(frozen=True, eq=False)
class PlanRequest:
    """Plan one world: choose the highest-ranked feasible candidate and decompose it.

    feedback: why the previous attempt was refused ('' on the first attempt).
    """

    world: WorldState
    grounding: Grounding
    candidates: tuple[Candidate, ...]
    library: DemoCatalog | None
    attempt: int = 1
    feedback: str = ""


@dataclasses.dataclass(frozen=True, eq=False)
class QuestionRequest:
    """Turn `check.command` into one yes/no question about the final state."""

    check: VqaCheck


@dataclasses.dataclass(frozen=True, eq=False)
class AnswerRequest:
    """Answer `question` on `check.image`."""

    check: VqaCheck
    question: str


@dataclasses.dataclass(frozen=True, eq=False)
class DecodeRequest:
    """Decide from (command, question, answer) whether the command was carried out."""

    check: VqaCheck
    question: str
    answer: str


@dataclasses.dataclass(frozen=True)
class Reply:
    """One world's reply to one stage: `text` (None on failure), `error` (a counted reason:
    timeout, connection, http_<status>, budget, empty_reply, ...), request `latency_s`, and
    the transport `retries` it took."""

    text: str | None
    error: str = ""
    latency_s: float = 0.0
    retries: int = 0


@runtime_checkable
class VlmBackend(Protocol):
    """Async batch stages; each returns one Reply per request, in order."""

    name: str
    needs_images: bool

    async def ground(self, reqs: Sequence[GroundRequest]) -> list[Reply]: ...

    async def plan(self, reqs: Sequence[PlanRequest]) -> list[Reply]: ...

    async def vqa_question(self, reqs: Sequence[QuestionRequest]) -> list[Reply]: ...

    async def vqa_answer(self, reqs: Sequence[AnswerRequest]) -> list[Reply]: ...

    async def decode(self, reqs: Sequence[DecodeRequest]) -> list[Reply]: ...

    async def aclose(self) -> None: ...


async def call_stage(stage_fn, reqs: list) -> tuple[list[Reply], float]:
    """Run one batched round of a stage: (one Reply per request, wall-clock latency in s).

    A backend that raises, or returns the wrong number of replies, fails every request of
    the round with reason `backend_error` / `reply_count` (logged), so the run goes on.
    """
    t0 = time.perf_counter()
    try:
        replies = list(await stage_fn(reqs)) if reqs else []
    except Exception:   # noqa: BLE001 -- a backend bug must not stop the factory; it is logged and counted
        _log.exception("VLM backend stage %s failed for %d requests", getattr(stage_fn, "__name__", "?"), len(reqs))
        replies = [Reply(None, "backend_error")] * len(reqs)
    if len(replies) != len(reqs):
        _log.error("VLM backend stage %s returned %d replies for %d requests",
                   getattr(stage_fn, "__name__", "?"), len(replies), len(reqs))
        replies = [Reply(None, "reply_count")] * len(reqs)
    return replies, time.perf_counter() - t0


BACKENDS: dict[str, Callable[..., VlmBackend]] = {}


def register_backend(name: str):
    """Class/factory decorator: make `name` buildable with make_backend."""
    def deco(factory):
        BACKENDS[name] = factory
        return factory
    return deco


def make_backend(name: str = DEFAULT_BACKEND, **kwargs) -> VlmBackend:
    """Build a registered backend by name; the error lists the known names."""
    # Importing the implementations registers them.
    from radar_mjx.planner import openai_backend, oracle  # noqa: F401

    try:
        factory = BACKENDS[name]
    except KeyError:
        raise ValueError(f"unknown VLM backend {name!r}; known: {', '.join(sorted(BACKENDS))}") from None
    return factory(**kwargs)
