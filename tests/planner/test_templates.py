"""Prompt templates load from the package and render with their fields."""

import pytest

from radar_mjx.planner.templates import PROMPTS, Prompt, load_prompt

FIELDS = {
    "grounding": dict(width="320", height="240", segments="- o1", feedback=""),
    "propose": dict(candidates="1. push_block: push the red block onto the green target [0/0]", open=""),
    "plan": dict(grounding="{}", proposal="...", demos="- push: push-0", feedback=""),
    "question": dict(command="close the box"),
    "answer": dict(context="The picture shows the scene after the robot acted.", question="Is it?"),
    "decode": dict(command="close the box", question="Is the lid flat?", answer="Yes."),
}


@pytest.mark.parametrize("name", PROMPTS)
def test_every_prompt_renders(name):
    """Each template has a user section and fills every placeholder."""
    system, user = load_prompt(name).render(**FIELDS[name])
    assert user and "${" not in user and "${" not in system
    if name != "propose":
        assert "JSON" in system


def test_plan_prompt_states_the_lifo_rule_and_the_mask():
    """The decomposition prompt asks for the LIFO reverse and the relevant-object mask."""
    _, user = load_prompt("plan").render(**FIELDS["plan"])
    assert "last done first undone" in user and "N-j+1" in user and "never a distractor" in user


def test_missing_field_is_named():
    """Rendering without a field names it."""
    with pytest.raises(ValueError, match="needs field 'command'"):
        load_prompt("question").render()


def test_unknown_prompt_lists_known():
    with pytest.raises(ValueError, match="known: grounding"):
        load_prompt("nope")


def test_question_prompt_is_few_shot_for_our_skills():
    """The command -> question prompt carries one example per skill family."""
    _, user = load_prompt("question").render(command="x")
    for cmd in ("into the large container", "onto the green target", "stack the red block", "back to where",
                "close the box", "open the box"):
        assert cmd in user
    assert isinstance(load_prompt("question"), Prompt)
