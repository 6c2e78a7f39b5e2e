"""Planner messages: JSON round trips, strict-mode schemas, and refusals with reasons."""

import json

import pytest

from radar_mjx.planner import schema
from radar_mjx.planner.schema import (Grounding, GroundedObject, Plan, Step, TaskProposal, VqaAnswer, VqaQuestion,
                                      parse_decision)

PLAN = Plan(TaskProposal("push_block", "push the red block onto the green target", "not there yet"),
            (Step("push", "o1", "o2", ("push-0", "push-1"), ("o1", "o2"), "push the red block onto the green target"),),
            (Step("push", "o1", "initial", ("push-1",), ("o1",), "push the red block back to where it started"),))
GROUNDING = Grounding((GroundedObject("o1", "red block", "cuboid"), GroundedObject("o2", "green target", "flat square"),
                       GroundedObject("o3", "box", "box", "hinged_lid", "open", "table")))


def _walk(s, path="$"):
    yield path, s
    for k, sub in s.get("properties", {}).items():
        yield from _walk(sub, f"{path}.{k}")
    if "items" in s:
        yield from _walk(s["items"], f"{path}[]")


@pytest.mark.parametrize("name", sorted(schema.SCHEMAS))
def test_schemas_are_openai_strict_mode(name):
    """Every object lists all its properties as required and forbids others (strict mode)."""
    fmt = schema.response_format(name)
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    for path, s in _walk(fmt["json_schema"]["schema"]):
        if s["type"] == "object":
            assert s["additionalProperties"] is False, path
            assert sorted(s["required"]) == sorted(s["properties"]), path
    json.dumps(fmt)


def test_plan_and_grounding_round_trip():
    """to_json then parse_* gives back equal dataclasses."""
    assert schema.parse_plan(schema.to_json(PLAN)).value == PLAN
    assert schema.parse_grounding(schema.to_json(GROUNDING)).value == GROUNDING
    tp = TaskProposal("open_box", "open the box", "lid closed")
    assert schema.parse_task_proposal(schema.to_json(tp)).value == tp
    assert schema.parse_question(json.dumps({"question": " Is it? "})).value == VqaQuestion("Is it?")
    assert schema.parse_answer(json.dumps({"answer": "Yes."})).value == VqaAnswer("Yes.")


def test_code_fences_are_tolerated():
    """A reply wrapped in ```json fences parses like the bare JSON."""
    text = "```json\n" + schema.to_json(PLAN) + "\n```"
    assert schema.parse_plan(text).value == PLAN


@pytest.mark.parametrize("text,code,needle", [
    (None, "empty_reply", "no text"),
    ("   ", "empty_reply", "no text"),
    ('{"task": {"task_id": "push_block", "instruction": "push', "truncated_json", "ends early"),
    ('{"objects": [}', "malformed_json", "char"),
    ('{"objects": [{"id": 3, "name": "x", "shape": "s", "articulation": "none", "state": "n/a", "on": "table"}]}',
     "schema", "$.objects[0].id: expected string, got integer"),
    ('{"objects": [{"id": "o1", "name": "x"}]}', "schema", "missing field"),
    ('{"objects": [], "extra": 1}', "schema", "unexpected field(s) ['extra']"),
    ('{"objects": [{"id": "o1", "name": "x", "shape": "s", "articulation": "spring", "state": "n/a", "on": "t"}]}',
     "schema", "'spring' is not one of"),
    ('[1, 2]', "schema", "expected object, got array"),
])
def test_grounding_refusals_name_the_problem(text, code, needle):
    """Bad grounding text is refused with a code and a message that points at the field."""
    r = schema.parse_grounding(text)
    assert not r.ok and r.rejection.code == code and needle in r.rejection.detail, r.rejection


def test_plan_with_wrong_types_is_refused():
    """demo_ids must be a list of strings; skill must be a known skill name."""
    d = PLAN.to_dict()
    d["forward"][0]["demo_ids"] = "push-0"
    r = schema.parse_plan(json.dumps(d))
    assert r.rejection.code == "schema" and "$.forward[0].demo_ids: expected array" in r.rejection.detail
    d = PLAN.to_dict()
    d["reverse"][0]["skill"] = "pour"
    r = schema.parse_plan(json.dumps(d))
    assert r.rejection.code == "schema" and "$.reverse[0].skill: 'pour'" in r.rejection.detail


@pytest.mark.parametrize("text,value,parsed", [
    ("true", True, True), (" FALSE \n", False, True), ("True", True, True),
    ('{"verdict": "true"}', True, True), ('{"verdict": "false"}', False, True),
    ("true.", False, False), ("yes", False, False), ("true false", False, False), ("probably true", False, False),
    ('{"verdict": "maybe"}', False, False), ('{"verdict": true}', False, False), ("", False, False),
    (None, False, False),
])
def test_decision_is_strict(text, value, parsed):
    """Only a reply that is exactly true/false (bare or as the verdict field) decides; anything
    else is False and marked unparsed."""
    d = parse_decision(text)
    assert (d.value, d.parsed) == (value, parsed)


def test_segment_ids_match_point_cloud_ids():
    """Segment o{k+1} is scene object k, the point cloud's object id k+1."""
    assert schema.segment_id(0) == "o1" and schema.segment_index("o1") == 0
    assert schema.segment_index("o0") == -1 and schema.segment_index("red_cube") == -1
