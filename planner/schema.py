"""Typed planner messages and their JSON Schemas (OpenAI structured output, strict mode).

Every message a VLM stage returns has three forms: a frozen dataclass (what the rest of the
planner uses), a JSON Schema (sent as `response_format`, see `response_format`), and JSON text
(what a backend returns). `parse_*` turns text into the dataclass or a `Rejection` with a
reason; nothing here raises on bad model output.

Object ids are segment ids `o1 .. oK`: segment k+1 is scene object k, the same number as the
point cloud's `point_object` id (0 = robot / none). A plan names objects only by these ids.

    Grounding    {"objects": [{"id", "name", "shape", "articulation", "state", "on"}]}
    TaskProposal {"task_id", "instruction", "reason"}
    Plan         {"task": TaskProposal, "forward": [Step], "reverse": [Step]}
    Step         {"skill", "obj", "dest", "demo_ids": [str, best first], "relevant": [ids], "text"}
    VqaQuestion  {"question"}      VqaAnswer {"answer"}      Decision {"verdict": "true"|"false"}

Rejection codes (counted by the planner's round statistics):
`empty_reply`, `truncated_json`, `malformed_json`, `schema` (wrong type / missing or extra
field), and the semantic codes of `validate.py`.
"""

from __future__ import annotations

import dataclasses
import json
import re
from typing import Any, Generic, TypeVar

from radar_mjx.envs.tasks import INITIAL, SKILLS

T = TypeVar("T")

ARTICULATIONS = ("none", "hinged_lid", "drawer")
STATES = ("open", "ajar", "closed", "n/a")
VERDICTS = ("true", "false")
DECISION_RE = re.compile(r"^\s*(true|false)\s*$", re.IGNORECASE)


def segment_id(k: int) -> str:
    """Segment id of scene object index k (0-based): 'o{k+1}'."""
    return f"o{k + 1}"


def segment_index(sid: str) -> int:
    """Scene object index (0-based) of a segment id 'oN', or -1 if it is not one."""
    m = re.fullmatch(r"o([1-9][0-9]*)", sid)
    return int(m.group(1)) - 1 if m else -1


# --- results ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Rejection:
    """Why a model output was refused: a short `code` (counted) and a human `detail`."""

    code: str
    detail: str

    def __str__(self) -> str:
        return f"{self.code}: {self.detail}"


@dataclasses.dataclass(frozen=True)
class Result(Generic[T]):
    """Either a value or a rejection (never both)."""

    value: T | None = None
    rejection: Rejection | None = None

    @property
    def ok(self) -> bool:
        return self.rejection is None

    @staticmethod
    def fail(code: str, detail: str) -> "Result":
        return Result(None, Rejection(code, detail))


# --- JSON Schemas -----------------------------------------------------------------------------


def _obj(props: dict[str, Any]) -> dict[str, Any]:
    """Strict-mode object: every property required, nothing else allowed."""
    return {"type": "object", "properties": props, "required": list(props), "additionalProperties": False}


_STR = {"type": "string"}
_STRS = {"type": "array", "items": {"type": "string"}}

GROUNDED_OBJECT_SCHEMA = _obj({
    "id": {"type": "string", "description": "segment id from the list given, e.g. o2"},
    "name": {"type": "string", "description": "colour + noun, at most 3 words"},
    "shape": {"type": "string", "description": "cuboid, cylinder, slab, container, tray, flat square, box, ..."},
    "articulation": {"type": "string", "enum": list(ARTICULATIONS)},
    "state": {"type": "string", "enum": list(STATES)},
    "on": {"type": "string", "description": "table, gripper, or the id of what it rests on or in"},
})
GROUNDING_SCHEMA = _obj({"objects": {"type": "array", "items": GROUNDED_OBJECT_SCHEMA}})

TASK_PROPOSAL_SCHEMA = _obj({
    "task_id": {"type": "string", "description": "id of one candidate task, or '' if none is feasible"},
    "instruction": _STR,
    "reason": _STR,
})

STEP_SCHEMA = _obj({
    "skill": {"type": "string", "enum": list(SKILLS)},
    "obj": {"type": "string", "description": "segment id of the object acted on"},
    "dest": {"type": "string", "description": f"segment id, '{INITIAL}' (start pose), or '' for lid skills"},
    "demo_ids": {"type": "array", "items": {"type": "string"}, "description": "library demos, best first"},
    "relevant": {"type": "array", "items": {"type": "string"}, "description": "segment ids kept in the point cloud"},
    "text": {"type": "string", "description": "the step as a short imperative"},
})
PLAN_SCHEMA = _obj({
    "task": TASK_PROPOSAL_SCHEMA,
    "forward": {"type": "array", "items": STEP_SCHEMA},
    "reverse": {"type": "array", "items": STEP_SCHEMA},
})
QUESTION_SCHEMA = _obj({"question": _STR})
ANSWER_SCHEMA = _obj({"answer": _STR})
DECISION_SCHEMA = _obj({"verdict": {"type": "string", "enum": list(VERDICTS)}})

SCHEMAS: dict[str, dict[str, Any]] = {
    "grounding": GROUNDING_SCHEMA, "task_proposal": TASK_PROPOSAL_SCHEMA, "plan": PLAN_SCHEMA,
    "vqa_question": QUESTION_SCHEMA, "vqa_answer": ANSWER_SCHEMA, "decision": DECISION_SCHEMA,
}


def response_format(name: str) -> dict[str, Any]:
    """OpenAI `response_format` asking for JSON that matches schema `name` (strict)."""
    return {"type": "json_schema", "json_schema": {"name": name, "strict": True, "schema": SCHEMAS[name]}}


_PY_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def check(value: Any, schema: dict[str, Any], path: str = "$") -> str | None:
    """First violation of `schema` (the subset used above) by `value`, as 'path: problem', or None."""
    t = schema["type"]
    if not isinstance(value, _PY_TYPES[t]):
        return f"{path}: expected {t}, got {_json_type(value)}"
    if t == "string" and "enum" in schema and value not in schema["enum"]:
        return f"{path}: {value!r} is not one of {schema['enum']}"
    if t == "array":
        for i, v in enumerate(value):
            err = check(v, schema["items"], f"{path}[{i}]")
            if err:
                return err
    if t == "object":
        missing = [k for k in schema["required"] if k not in value]
        if missing:
            return f"{path}: missing field(s) {missing}"
        extra = [k for k in value if k not in schema["properties"]]
        if extra and schema.get("additionalProperties") is False:
            return f"{path}: unexpected field(s) {extra}"
        for k, sub in schema["properties"].items():
            err = check(value[k], sub, f"{path}.{k}")
            if err:
                return err
    return None


def _json_type(v: Any) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", int: "integer",
            float: "number", type(None): "null"}.get(type(v), type(v).__name__)


_FENCE = re.compile(r"^\s*```(?:json)?\s*\n?(.*?)\n?\s*```\s*$", re.DOTALL)


def load_json(text: str | None, schema: dict[str, Any]) -> Result[dict]:
    """Decode model text to a dict that satisfies `schema`, or a rejection saying why.

    Markdown code fences around the JSON are tolerated (some servers add them without a
    schema); anything else that is not exactly one JSON object is refused.
    """
    if text is None or not text.strip():
        return Result.fail("empty_reply", "the model returned no text")
    m = _FENCE.match(text)
    body = m.group(1) if m else text.strip()
    try:
        value = json.loads(body)
    except json.JSONDecodeError as e:
        if e.pos >= len(body.rstrip()) or "Unterminated" in e.msg:
            return Result.fail("truncated_json", f"JSON ends early ({e.msg} at char {e.pos} of {len(body)})")
        return Result.fail("malformed_json", f"{e.msg} at char {e.pos}: ...{body[max(0, e.pos - 20):e.pos + 20]!r}")
    err = check(value, schema)
    if err:
        return Result.fail("schema", err)
    return Result(value)


# --- dataclasses ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GroundedObject:
    """One object the VLM sees: segment `id`, `name` (colour + noun), `shape`, `articulation`
    (none | hinged_lid | drawer), `state` (open | ajar | closed | n/a) and support `on` (table, gripper,
    or an id)."""

    id: str
    name: str
    shape: str
    articulation: str = "none"
    state: str = "n/a"
    on: str = "table"


@dataclasses.dataclass(frozen=True)
class Grounding:
    """The scene as grounded: objects in the order given."""

    objects: tuple[GroundedObject, ...]

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.objects)

    def get(self, sid: str) -> GroundedObject | None:
        for o in self.objects:
            if o.id == sid:
                return o
        return None

    def to_dict(self) -> dict:
        return {"objects": [{"id": o.id, "name": o.name, "shape": o.shape, "articulation": o.articulation,
                             "state": o.state, "on": o.on} for o in self.objects]}

    @staticmethod
    def from_dict(d: dict) -> "Grounding":
        return Grounding(tuple(GroundedObject(**o) for o in d["objects"]))


@dataclasses.dataclass(frozen=True)
class TaskProposal:
    """The task chosen for a world: registry `task_id` ('' = none feasible), its `instruction`,
    and the model's `reason`."""

    task_id: str
    instruction: str
    reason: str = ""

    def to_dict(self) -> dict:
        return {"task_id": self.task_id, "instruction": self.instruction, "reason": self.reason}

    @staticmethod
    def from_dict(d: dict) -> "TaskProposal":
        return TaskProposal(d["task_id"], d["instruction"], d["reason"])


@dataclasses.dataclass(frozen=True)
class Step:
    """One plan step over segment ids: `skill`(`obj`, `dest`), `demo_ids` ranked best first,
    `relevant` = ids kept in the masked point cloud, `text` = the step as an instruction."""

    skill: str
    obj: str
    dest: str = ""
    demo_ids: tuple[str, ...] = ()
    relevant: tuple[str, ...] = ()
    text: str = ""

    def to_dict(self) -> dict:
        return {"skill": self.skill, "obj": self.obj, "dest": self.dest, "demo_ids": list(self.demo_ids),
                "relevant": list(self.relevant), "text": self.text}

    @staticmethod
    def from_dict(d: dict) -> "Step":
        return Step(d["skill"], d["obj"], d["dest"], tuple(d["demo_ids"]), tuple(d["relevant"]), d["text"])

    def signature(self) -> str:
        """'skill(obj, dest)' for messages."""
        return f"{self.skill}({self.obj}{', ' + self.dest if self.dest else ''})"


@dataclasses.dataclass(frozen=True)
class Plan:
    """A proposed task with its forward steps and the LIFO reverse that undoes them."""

    task: TaskProposal
    forward: tuple[Step, ...]
    reverse: tuple[Step, ...]

    def to_dict(self) -> dict:
        return {"task": self.task.to_dict(), "forward": [s.to_dict() for s in self.forward],
                "reverse": [s.to_dict() for s in self.reverse]}

    @staticmethod
    def from_dict(d: dict) -> "Plan":
        return Plan(TaskProposal.from_dict(d["task"]), tuple(Step.from_dict(s) for s in d["forward"]),
                    tuple(Step.from_dict(s) for s in d["reverse"]))


@dataclasses.dataclass(frozen=True)
class VqaQuestion:
    """Stage 1 of the success check: one question about the final state."""

    question: str


@dataclasses.dataclass(frozen=True)
class VqaAnswer:
    """Stage 2: the VLM's free-text answer to the question on the final image."""

    answer: str


@dataclasses.dataclass(frozen=True)
class Decision:
    """Stage 3: strict boolean. `value` is True only if the decoder's reply matched
    `^\\s*(true|false)\\s*$` with 'true'; `parsed` says whether it matched at all; `raw` is the
    decoder's reply as received."""

    value: bool
    parsed: bool
    raw: str


def to_json(msg: Any) -> str:
    """Compact JSON text of a message dataclass (what a backend returns)."""
    d = msg.to_dict() if hasattr(msg, "to_dict") else dataclasses.asdict(msg)
    return json.dumps(d, separators=(",", ":"))


def parse_grounding(text: str | None) -> Result[Grounding]:
    r = load_json(text, GROUNDING_SCHEMA)
    return Result(Grounding.from_dict(r.value)) if r.ok else r


def parse_task_proposal(text: str | None) -> Result[TaskProposal]:
    r = load_json(text, TASK_PROPOSAL_SCHEMA)
    return Result(TaskProposal.from_dict(r.value)) if r.ok else r


def parse_plan(text: str | None) -> Result[Plan]:
    r = load_json(text, PLAN_SCHEMA)
    return Result(Plan.from_dict(r.value)) if r.ok else r


def parse_question(text: str | None) -> Result[VqaQuestion]:
    r = load_json(text, QUESTION_SCHEMA)
    if not r.ok:
        return r
    q = r.value["question"].strip()
    return Result(VqaQuestion(q)) if q else Result.fail("schema", "$.question: empty")


def parse_answer(text: str | None) -> Result[VqaAnswer]:
    r = load_json(text, ANSWER_SCHEMA)
    if not r.ok:
        return r
    a = r.value["answer"].strip()
    return Result(VqaAnswer(a)) if a else Result.fail("schema", "$.answer: empty")


def parse_decision(text: str | None) -> Decision:
    """Strict boolean from the decoder's reply: {"verdict": "true"|"false"} or the bare word.

    The verdict word (from the JSON field, or the whole reply when it is not JSON) must match
    `^\\s*(true|false)\\s*$` (case-insensitive); anything else, hedged or unparseable, is False
    with parsed=False.
    """
    raw = "" if text is None else text
    word = raw
    fence = _FENCE.match(raw)
    if (fence.group(1) if fence else raw).lstrip().startswith("{"):
        r = load_json(raw, DECISION_SCHEMA)
        if not r.ok:
            return Decision(False, False, raw)
        word = r.value["verdict"]
    m = DECISION_RE.match(word)
    if not m:
        return Decision(False, False, raw)
    return Decision(m.group(1).lower() == "true", True, raw)
