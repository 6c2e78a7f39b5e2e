"""The planner: batched request rounds over every world that needs the VLM at a tick.

    planner = Planner("scene-oracle")                     # or Planner(make_backend("openai", ...))
    plans = planner.plan_round(world_states)              # ground -> propose -> plan -> validate
    verdicts = planner.vqa_round(vqa_checks)              # question -> answer -> decode
    planner.record_forward(task_id, ok, skills=[...])     # run statistics steer the next proposals

A plan round sends ONE `ground` round and ONE `plan` round per attempt for all worlds still
without an accepted plan; a world whose grounding or plan is refused (schema, unknown object,
not LIFO, transport error, ...) tries again in the next attempt with the reason as feedback,
up to `max_plan_attempts`; after that its outcome is ok=False with every reason. A VQA round
is three rounds (question, answer, decode). Nothing a model returns raises.

The blocking methods run on the planner's own event loop in a background thread;
`submit_plan_round` / `submit_vqa_round` return a concurrent.futures.Future instead, so the
caller can keep stepping other worlds while the VLM answers (poll `.done()`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import threading
import time
from collections.abc import Sequence

import numpy as np

from radar_mjx.envs import compose
from radar_mjx.envs.scene import SceneInfo
from radar_mjx.envs.tasks import INITIAL, TASKS, Subtask
from radar_mjx.planner import schema
from radar_mjx.planner.backend import Candidate, GroundRequest, PlanRequest, VlmBackend, call_stage, make_backend
from radar_mjx.planner.propose import ProposalConfig, explore, propose, rank, scene_tasks
from radar_mjx.planner.schema import Grounding, Plan, segment_id, segment_index
from radar_mjx.planner.stats import RoundLog, RoundStats, SuccessStats
from radar_mjx.planner.validate import DemoCatalog, as_catalog, validate_grounding, validate_plan
from radar_mjx.planner.vqa import VqaOutcome, run_vqa
from radar_mjx.planner.worlds import VqaCheck, WorldState

MODES = ("atomic", "atomic_clutter", "long_horizon")


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """max_plan_attempts: ground/plan attempts per world per plan round. seed: of the
    proposal's epsilon draws. proposal: UCB settings. cache_questions: reuse the VQA
    question of a command seen before (questions do not depend on the image)."""

    max_plan_attempts: int = 3
    seed: int = 0
    proposal: ProposalConfig = ProposalConfig()
    cache_questions: bool = True

    def __post_init__(self):
        if self.max_plan_attempts < 1:
            raise ValueError(f"max_plan_attempts must be >= 1, got {self.max_plan_attempts}")


@dataclasses.dataclass(frozen=True)
class ResolvedStep:
    """A validated step in scene terms: `subtask` over scene object names (dest: a name,
    'initial' or ''), `demo_ids` best first, `mask` = point_object ids (1-based scene object
    index) of the relevant objects, `text` = the step's instruction."""

    subtask: Subtask
    demo_ids: tuple[str, ...]
    mask: tuple[int, ...]
    text: str


@dataclasses.dataclass(frozen=True)
class ResolvedPlan:
    """A validated plan for one world. mode: atomic (one step, nothing else in the scene),
    atomic_clutter (one step, other objects masked out), long_horizon (several steps)."""

    task_id: str
    instruction: str
    mode: str
    forward: tuple[ResolvedStep, ...]
    reverse: tuple[ResolvedStep, ...]
    raw: Plan

    @property
    def forward_subtasks(self) -> tuple[Subtask, ...]:
        return tuple(s.subtask for s in self.forward)

    @property
    def reverse_subtasks(self) -> tuple[Subtask, ...]:
        return tuple(s.subtask for s in self.reverse)


@dataclasses.dataclass(frozen=True)
class PlanOutcome:
    """One world's result of a plan round. ok: a plan was accepted. attempts: ground/plan
    attempts used. reasons: every refusal or error on the way ('stage: code: detail')."""

    world: int
    ok: bool
    plan: ResolvedPlan | None
    grounding: Grounding | None
    candidates: tuple[Candidate, ...]
    attempts: int
    reasons: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class PlanRound:
    """outcomes: one per WorldState, in order. rounds: the request rounds it took. latency_s."""

    outcomes: tuple[PlanOutcome, ...]
    rounds: tuple[RoundStats, ...]
    latency_s: float


@dataclasses.dataclass(frozen=True)
class VqaRound:
    """outcomes: one per VqaCheck, in order. rounds: the three request rounds. latency_s."""

    outcomes: tuple[VqaOutcome, ...]
    rounds: tuple[RoundStats, ...]
    latency_s: float


class _PlanWork:
    """Per-world progress of one plan round (n worlds): grounding, candidates, accepted plan,
    refusal reasons, feedback for the next attempt, attempts used."""

    def __init__(self, n: int):
        self.grounding: list[Grounding | None] = [None] * n
        self.cands: list[tuple[Candidate, ...] | None] = [None] * n
        self.plans: list[ResolvedPlan | None] = [None] * n
        self.reasons: list[list[str]] = [[] for _ in range(n)]
        self.feedback = [""] * n
        self.used = [0] * n


class _Tee:
    """RoundLog sink that also keeps this call's rounds."""

    def __init__(self, log: RoundLog):
        self.log, self.rounds = log, []

    def add(self, r: RoundStats) -> None:
        self.rounds.append(r)
        self.log.add(r)


def resolve(plan: Plan, grounding: Grounding, info: SceneInfo, open_tasks: bool = False) -> ResolvedPlan:
    """Segment ids -> scene names and point_object mask ids, plus the planning mode. With open_tasks
    the task id is the forward chain's canonical id (envs.compose.chain_id), whatever the model named."""
    def name(sid: str) -> str:
        return info.objects[segment_index(sid)].name

    def step(s) -> ResolvedStep:
        dest = s.dest if s.dest in ("", INITIAL) else name(s.dest)
        return ResolvedStep(Subtask(s.skill, name(s.obj), dest), s.demo_ids,
                            tuple(segment_index(r) + 1 for r in s.relevant), s.text)

    fwd = tuple(step(s) for s in plan.forward)
    masked = {r for s in plan.forward for r in s.relevant}
    mode = "long_horizon" if len(fwd) > 1 else ("atomic_clutter" if set(grounding.ids) - masked else "atomic")
    tid = compose.chain_id(tuple(s.subtask for s in fwd)) if open_tasks else plan.task.task_id
    return ResolvedPlan(tid, plan.task.instruction, mode, fwd, tuple(step(s) for s in plan.reverse), plan)


def _count(d: dict, key: str) -> None:
    d[key] = d.get(key, 0) + 1


def _errors(replies) -> dict:
    out: dict = {}
    for r in replies:
        if r.text is None:
            _count(out, r.error or "no_reply")
    return out


class Planner:
    """Batched planning and success checks over a VLM backend (see module docstring).

    backend: a VlmBackend or a registered name ('scene-oracle', 'openai'); backend_kwargs go
    to make_backend. library: {skill: demo ids} (or a DemoCatalog); None skips demo checks.
    stats: the run's SuccessStats (new if None; load one to resume a run).
    """

    def __init__(self, backend: VlmBackend | str = "scene-oracle", *, library=None,
                 stats: SuccessStats | None = None, config: PlannerConfig = PlannerConfig(), **backend_kwargs):
        if backend_kwargs and not isinstance(backend, str):
            raise ValueError("backend keyword arguments need a backend name, not an instance")
        self.backend = make_backend(backend, **backend_kwargs) if isinstance(backend, str) else backend
        self.library: DemoCatalog | None = as_catalog(library)
        self.stats = stats if stats is not None else SuccessStats()
        self.config = config
        self.log = RoundLog()
        self.rng = np.random.default_rng(config.seed)
        self._questions: dict[str, str] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    @property
    def needs_images(self) -> bool:
        """Whether WorldState.image / VqaCheck.image must be filled for this backend."""
        return bool(getattr(self.backend, "needs_images", False))

    # --- event loop ------------------------------------------------------------------------

    def _ensure_loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            self._loop = asyncio.new_event_loop()
            self._thread = threading.Thread(target=self._loop.run_forever, name="radar-planner", daemon=True)
            self._thread.start()
        return self._loop

    def submit_plan_round(self, states: Sequence[WorldState]) -> concurrent.futures.Future:
        """Start a plan round; the Future's result is a PlanRound."""
        return asyncio.run_coroutine_threadsafe(self.aplan_round(list(states)), self._ensure_loop())

    def submit_vqa_round(self, checks: Sequence[VqaCheck]) -> concurrent.futures.Future:
        """Start a VQA round; the Future's result is a VqaRound."""
        return asyncio.run_coroutine_threadsafe(self.avqa_round(list(checks)), self._ensure_loop())

    def plan_round(self, states: Sequence[WorldState]) -> PlanRound:
        """Blocking plan round over `states` (one PlanOutcome each, in order)."""
        return self.submit_plan_round(states).result()

    def vqa_round(self, checks: Sequence[VqaCheck]) -> VqaRound:
        """Blocking VQA round over `checks` (one VqaOutcome each, in order)."""
        return self.submit_vqa_round(checks).result()

    def close(self) -> None:
        """Close the backend and stop the loop thread (idempotent)."""
        if self._loop is not None:
            try:
                asyncio.run_coroutine_threadsafe(self.backend.aclose(), self._loop).result(timeout=30)
            finally:
                self._loop.call_soon_threadsafe(self._loop.stop)
                self._thread.join()
                self._loop.close()
                self._loop = self._thread = None

    async def aclose(self) -> None:
        """Close the backend from the caller's own event loop (when only a*_round were used)."""
        await self.backend.aclose()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- rounds ----------------------------------------------------------------------------

    async def aplan_round(self, states: Sequence[WorldState]) -> PlanRound:
        """Async plan round (for callers running their own event loop)."""
        t0 = time.perf_counter()
        sink = _Tee(self.log)
        r = _PlanWork(len(states))
        pending = list(range(len(states)))
        for attempt in range(1, self.config.max_plan_attempts + 1):
            if not pending:
                break
            for i in pending:
                r.used[i] = attempt
            await self._ground_stage(states, r, pending, attempt, sink)
            done = await self._plan_stage(states, r, pending, attempt, sink)
            no_cands = {i for i in pending if r.cands[i] is not None and not r.cands[i]}
            pending = [i for i in pending if i not in done and i not in no_cands]
        outcomes = tuple(PlanOutcome(s.world, r.plans[i] is not None, r.plans[i], r.grounding[i], r.cands[i] or (),
                                     r.used[i], tuple(r.reasons[i])) for i, s in enumerate(states))
        return PlanRound(outcomes, tuple(sink.rounds), time.perf_counter() - t0)

    async def _ground_stage(self, states, r: "_PlanWork", pending: list[int], attempt: int, sink) -> None:
        """Ground the worlds without an accepted grounding: one round; identical replies are parsed
        and validated once."""
        g_idx = [i for i in pending if r.grounding[i] is None]
        reqs = [GroundRequest(states[i], tuple(segment_id(k) for k in range(len(states[i].info.objects))),
                              attempt, r.feedback[i]) for i in g_idx]
        replies, dt = await call_stage(self.backend.ground, reqs)
        rej: dict = {}
        parsed: dict[tuple, schema.Result] = {}
        for i, rep in zip(g_idx, replies):
            if rep.text is None:
                r.reasons[i].append(f"ground: {rep.error}")
                continue
            key = (rep.text, len(states[i].info.objects))
            if key not in parsed:
                p = schema.parse_grounding(rep.text)
                parsed[key] = validate_grounding(p.value, len(states[i].info.objects)) if p.ok else p
            p = parsed[key]
            if not p.ok:
                _count(rej, p.rejection.code)
                r.reasons[i].append(f"ground: {p.rejection}")
                r.feedback[i] = str(p.rejection)
                continue
            r.grounding[i] = p.value
            r.feedback[i] = ""
        if reqs:
            sink.add(RoundStats("ground", attempt, len(reqs), dt, _errors(replies), rej,
                                sum(x.retries for x in replies)))

    def _candidates(self, st: WorldState, grounding: Grounding, ranked: dict) -> tuple[Candidate, ...]:
        """The ranked candidate tasks of one grounded world (propose): the scene's tasks and their
        ranking are computed once per distinct (scene, grounding, registry); each world draws its
        own exploration (and tie order, for open proposals) from the planner's rng."""
        registry = st.registry or TASKS
        key = (id(st.info), grounding.ids, id(st.registry), st.tasks)
        if key not in ranked:
            present = [st.info.objects[segment_index(s)] for s in grounding.ids]
            ids = scene_tasks(present, registry=registry, allowed=st.tasks)
            ranked[key] = (ids, rank(ids, self.stats, self.config.proposal, registry=registry))
        ids, order = ranked[key]
        if st.open_tasks and len(ids) > 1:
            return propose(ids, self.stats, self.rng, self.config.proposal, registry=registry, shuffle_ties=True)
        return explore(order, self.rng, self.config.proposal)

    async def _plan_stage(self, states, r: "_PlanWork", pending: list[int], attempt: int, sink) -> set[int]:
        """Propose (once per world) and plan every grounded pending world: one round; identical
        replies to identical requests are parsed, validated and resolved once. Returns the worlds done."""
        p_idx, ranked = [], {}
        for i in pending:
            if r.grounding[i] is None:
                continue
            if r.cands[i] is None:
                r.cands[i] = self._candidates(states[i], r.grounding[i], ranked)
            if not r.cands[i]:
                r.reasons[i].append("plan: no_candidates: no task of the scene fits the grounded objects")
                continue
            p_idx.append(i)
        reqs = [PlanRequest(states[i], r.grounding[i], r.cands[i], self.library, attempt, r.feedback[i]) for i in p_idx]
        replies, dt = await call_stage(self.backend.plan, reqs)
        rej: dict = {}
        done: set[int] = set()
        checked: dict[tuple, tuple] = {}
        for i, rep in zip(p_idx, replies):
            if rep.text is None:
                r.reasons[i].append(f"plan: {rep.error}")
                continue
            st, cand_ids = states[i], tuple(c.task_id for c in r.cands[i])
            key = (rep.text, id(r.grounding[i]), cand_ids, id(st.info), st.open_tasks)
            if key not in checked:
                p = schema.parse_plan(rep.text)
                if p.ok:
                    p = validate_plan(p.value, r.grounding[i], st.info.objects, list(cand_ids), self.library,
                                      open_tasks=st.open_tasks)
                checked[key] = (p, resolve(p.value, r.grounding[i], st.info, open_tasks=st.open_tasks) if p.ok else None)
            p, plan = checked[key]
            if not p.ok:
                _count(rej, p.rejection.code)
                r.reasons[i].append(f"plan: {p.rejection}")
                r.feedback[i] = str(p.rejection)
                if p.rejection.code == "no_feasible_task":
                    done.add(i)          # asking again will not make a task feasible
                continue
            r.plans[i] = plan
            done.add(i)
        if reqs:
            sink.add(RoundStats("plan", attempt, len(reqs), dt, _errors(replies), rej,
                                sum(x.retries for x in replies)))
        return done

    async def avqa_round(self, checks: Sequence[VqaCheck]) -> VqaRound:
        """Async VQA round (for callers running their own event loop)."""
        t0 = time.perf_counter()
        sink = _Tee(self.log)
        out = await run_vqa(self.backend, checks, sink, self._questions if self.config.cache_questions else None)
        return VqaRound(tuple(out), tuple(sink.rounds), time.perf_counter() - t0)

    # --- statistics ------------------------------------------------------------------------

    def record_forward(self, task_id: str, success: bool, skills: Sequence[tuple[str, bool]] = ()) -> None:
        """Count a forward attempt of a task (and its executed subtasks by skill)."""
        self.stats.record_task(task_id, success, "forward")
        self.stats.record_skills(skills)

    def record_reverse(self, task_id: str, success: bool, skills: Sequence[tuple[str, bool]] = ()) -> None:
        """Count a reverse attempt of a task (and its executed subtasks by skill)."""
        self.stats.record_task(task_id, success, "reverse")
        self.stats.record_skills(skills)

    def save_stats(self, path: str) -> None:
        """Persist the run's success statistics (JSON, atomic)."""
        self.stats.save(path)

    def summary(self) -> dict:
        """Round statistics per stage plus the success statistics."""
        return {"backend": self.backend.name, "rounds": self.log.summary(), "success": self.stats.to_dict()}
