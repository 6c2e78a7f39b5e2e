"""Three-stage success check (after SOAR): command -> state question -> answer on the final
image -> strict boolean.

    question = vqa_question(command)                  one yes/no question about the final state
    answer   = vqa_answer(question, final image)      free text
    verdict  = decode(command, question, answer)      'true' | 'false', parsed by
               schema.parse_decision: ^\\s*(true|false)\\s*$, anything else is False

`run_vqa` runs the three stages as three batched rounds over every check. The phrase tables
below are the scene-oracle's wording: `question_for` is what the few-shot prompt teaches a
model to ask, `answer_for` what a truthful VLM would reply, `read_answer` the oracle's reading
of such a reply (a leading yes/no); all of it goes through the same decoder as a model's.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence

from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.scene import SceneInfo
from radar_mjx.envs.tasks import INITIAL, Subtask
from radar_mjx.planner import schema
from radar_mjx.planner.backend import AnswerRequest, DecodeRequest, QuestionRequest, Reply, VlmBackend, call_stage
from radar_mjx.planner.stats import RoundLog, RoundStats
from radar_mjx.planner.worlds import VqaCheck


QUESTION_CACHE_MAX = 4096     # distinct commands remembered (tasks x objects is far fewer)


def _label(info: SceneInfo, name: str) -> str:
    return info.objects[info.object_index(name)].label


def _prep(o: ObjectSpec) -> str:
    return "inside" if o.kind in ("container", "tray") else "on"


def question_for(info: SceneInfo, goal: Sequence[Subtask]) -> str:
    """The state question for a goal (one clause per subtask, joined)."""
    qs = []
    for s in goal:
        o = _label(info, s.obj)
        if s.skill == "open_lid":
            qs.append(f"Is the lid of the {o} raised wide open, or is it flat or only partly open?")
        elif s.skill == "close_lid":
            qs.append(f"Is the lid of the {o} lying flat and closed, or is it raised?")
        elif s.dest == INITIAL:
            qs.append(f"Is the {o} back at the spot where it started, or somewhere else?")
        else:
            d = info.objects[info.object_index(s.dest)]
            if s.skill == "stack":
                qs.append(f"Is the {o} resting on top of the {d.label}, or somewhere else?")
            elif s.skill == "push":
                qs.append(f"Is the {o} sitting on the {d.label}, or off it?")
            else:
                qs.append(f"Is the {o} {_prep(d)} the {d.label}, or outside it?")
    return qs[0] if len(qs) == 1 else " And: ".join(qs)


def _clause(info: SceneInfo, s: Subtask, holds: bool) -> str:
    o = _label(info, s.obj)
    neg = "" if holds else "not "
    if s.skill == "open_lid":
        state = "raised wide open" if holds else "not open wide; it is flat or only partly raised"
        return f"the lid of the {o} is {state}"
    if s.skill == "close_lid":
        return f"the lid of the {o} is {'lying flat, the box is closed' if holds else 'raised, the box is not closed'}"
    if s.dest == INITIAL:
        return f"the {o} is {neg}back where it started"
    d = info.objects[info.object_index(s.dest)]
    if s.skill == "stack":
        return f"the {o} is {neg}resting on top of the {d.label}"
    if s.skill == "push":
        return f"the {o} is {neg}sitting on the {d.label}"
    return f"the {o} is {neg}{_prep(d)} the {d.label}"


def answer_for(info: SceneInfo, goal: Sequence[Subtask], holds: Sequence[bool], claim: bool) -> str:
    """A VLM-style answer. holds: the truth of each goal subtask; claim: the overall verdict
    the answer asserts (equal to all(holds) for a truthful answer; the opposite for an error)."""
    if claim:
        return "Yes. " + _sentence("; ".join(_clause(info, s, True) for s in goal))
    bad = [i for i, h in enumerate(holds) if not h] or [len(goal) - 1]
    return "No. " + _sentence(_clause(info, goal[bad[0]], False))


def _sentence(s: str) -> str:
    return s[:1].upper() + s[1:] + "."


_YES = re.compile(r"^\W*(yes|yep|correct|affirmative)\b", re.IGNORECASE)
_NO = re.compile(r"^\W*(no|nope|incorrect|negative)\b", re.IGNORECASE)


def read_answer(answer: str) -> str:
    """The oracle decoder's reply to an answer: 'true' for a leading yes, 'false' for a
    leading no, 'unclear' (which the strict parser turns into False) otherwise."""
    if _YES.match(answer):
        return "true"
    if _NO.match(answer):
        return "false"
    return "unclear"


@dataclasses.dataclass(frozen=True)
class VqaOutcome:
    """Verdict of one check. verdict: the strict boolean. received: every stage replied (a
    world without a received verdict must not store an episode). question/answer/raw: the
    stage texts. reason: '' or why the verdict is False by default (transport error, refused
    reply, unparseable decision)."""

    world: int
    verdict: bool
    received: bool
    question: str = ""
    answer: str = ""
    raw: str = ""
    reason: str = ""


def _log(log: RoundLog | None, stage: str, replies: list[Reply], latency_s: float, rejections: dict) -> None:
    if log is None or not replies:
        return
    errors: dict[str, int] = {}
    for r in replies:
        if r.text is None:
            key = r.error or "no_reply"
            errors[key] = errors.get(key, 0) + 1
    log.add(RoundStats(stage, 1, len(replies), latency_s, errors, rejections, sum(r.retries for r in replies)))


def _parsed(idx: Sequence[int], replies: Sequence[Reply], stage: str, parse, fail: list[str]):
    """(i, parse(reply text)) for each check i whose stage reply came back (a transport error goes to
    fail[i]); identical replies are parsed once."""
    seen: dict[str, object] = {}
    for i, r in zip(idx, replies):
        if r.text is None:
            fail[i] = f"{stage}: {r.error}"
            continue
        if r.text not in seen:
            seen[r.text] = parse(r.text)
        yield i, seen[r.text]


async def run_vqa(backend: VlmBackend, checks: Sequence[VqaCheck], log: RoundLog | None = None,
                  question_cache: dict[str, str] | None = None) -> list[VqaOutcome]:
    """Three batched rounds (question, answer, decode) over `checks`; one outcome per check.

    question_cache: command -> question, reused across rounds; identical commands within a
    round are asked once (questions do not depend on the image).
    """
    n = len(checks)
    question: list[str | None] = [None] * n
    fail: list[str] = [""] * n
    cache = {} if question_cache is None else question_cache
    if len(cache) > QUESTION_CACHE_MAX:
        cache.clear()
    todo: dict[str, list[int]] = {}
    for i, c in enumerate(checks):
        if c.command in cache:
            question[i] = cache[c.command]
        else:
            todo.setdefault(c.command, []).append(i)
    firsts = [idx[0] for idx in todo.values()]
    replies, dt = await call_stage(backend.vqa_question, [QuestionRequest(checks[i]) for i in firsts])
    rej: dict[str, int] = {}
    for i, r in zip(firsts, replies):
        members = todo[checks[i].command]
        if r.text is None:
            for j in members:
                fail[j] = f"vqa_question: {r.error}"
            continue
        p = schema.parse_question(r.text)
        if not p.ok:
            rej[p.rejection.code] = rej.get(p.rejection.code, 0) + 1
            for j in members:
                fail[j] = f"vqa_question: {p.rejection}"
            continue
        cache[checks[i].command] = p.value.question
        for j in members:
            question[j] = p.value.question
    _log(log, "vqa_question", replies, dt, rej)

    idx = [i for i in range(n) if question[i] is not None]
    replies, dt = await call_stage(backend.vqa_answer, [AnswerRequest(checks[i], question[i]) for i in idx])
    answer: list[str | None] = [None] * n
    rej = {}
    for i, p in _parsed(idx, replies, "vqa_answer", schema.parse_answer, fail):
        if not p.ok:
            rej[p.rejection.code] = rej.get(p.rejection.code, 0) + 1
            fail[i] = f"vqa_answer: {p.rejection}"
            continue
        answer[i] = p.value.answer
    _log(log, "vqa_answer", replies, dt, rej)

    idx = [i for i in range(n) if answer[i] is not None]
    replies, dt = await call_stage(backend.decode, [DecodeRequest(checks[i], question[i], answer[i]) for i in idx])
    out: list[VqaOutcome | None] = [None] * n
    rej = {}
    for i, d in _parsed(idx, replies, "decode", schema.parse_decision, fail):
        if not d.parsed:
            rej["unparsed_decision"] = rej.get("unparsed_decision", 0) + 1
        out[i] = VqaOutcome(checks[i].world, d.value, True, question[i], answer[i], d.raw,
                            "" if d.parsed else f"decode: reply {d.raw[:80]!r} is not exactly true/false")
    _log(log, "decode", replies, dt, rej)
    return [o if o is not None else VqaOutcome(c.world, False, False, question[i] or "", answer[i] or "", "", fail[i])
            for i, (o, c) in enumerate(zip(out, checks))]
