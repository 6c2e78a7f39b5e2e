"""Task composition from affordances: afforded steps, consistent chains, derived goals, LIFO reverses."""

import pytest

from radar_mjx.envs import compose, tasks
from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.tasks import INITIAL, Subtask

OBJS = (ObjectSpec("red_cube", "cube", "red"), ObjectSpec("blue_cube", "cube", "blue"),
        ObjectSpec("red_cup", "cup", "red"), ObjectSpec("tray", "tray", "white"), ObjectSpec("box", "box", "brown"),
        ObjectSpec("green_cube", "cube", "green", distractor=True))


def test_afforded_steps_follow_the_tags_and_skip_distractors():
    got = set(compose.afforded(OBJS))
    assert Subtask("pick_place", "red_cup", "tray") in got and Subtask("stack", "red_cup", "red_cube") in got
    assert Subtask("open_lid", "box") in got and Subtask("close_lid", "box") in got
    assert Subtask("stack", "red_cube", "red_cup") not in got          # a cup has no flat top
    assert Subtask("pick_place", "tray", "red_cube") not in got        # a tray is not graspable
    assert not any("green_cube" in (s.obj, s.dest) for s in got)


@pytest.mark.parametrize("chain,words", [
    ((Subtask("pick_place", "red_cube", "tray"), Subtask("stack", "red_cup", "red_cube")), "was itself put into"),
    ((Subtask("stack", "red_cup", "red_cube"), Subtask("pick_place", "red_cube", "tray")), "red_cup rests on red_cube"),
    ((Subtask("pick_place", "red_cube", "tray"), Subtask("pick_place", "red_cup", "tray")), "second slot is taken"),
    ((Subtask("open_lid", "box"), Subtask("open_lid", "box")), "already open"),
    ((Subtask("pick_place", "red_cube", "tray"), Subtask("pick_place", "red_cube", "tray")), "already placed"),
    ((Subtask("push", "red_cup", "tray"),), "needs a pushable object"),
])
def test_inconsistent_chains_are_refused_naming_the_step(chain, words):
    assert words in compose.chain_problem(OBJS, chain)


def test_consistent_chains_pass():
    for chain in [(Subtask("stack", "red_cube", "blue_cube"), Subtask("pick_place", "red_cup", "tray")),
                  (Subtask("close_lid", "box"), Subtask("open_lid", "box"))]:
        assert compose.chain_problem(OBJS, chain) is None


def test_chain_task_is_runnable_with_lifo_reverse_and_text():
    base = compose.scene_base("s", OBJS, ())
    t = compose.chain_task(base, (Subtask("stack", "red_cube", "blue_cube"), Subtask("pick_place", "red_cup", "tray")))
    assert t.id == "stack.red_cube.blue_cube+pick_place.red_cup.tray" and t.proposed
    assert t.reverse == (Subtask("pick_place", "red_cup", INITIAL), Subtask("pick_place", "red_cube", INITIAL))
    assert t.instruction == "stack the red block on the blue block, then put the red cup into the tray"
    assert [tasks.relation(OBJS, s) for s in t.forward + t.reverse] == ["on", "in", "initial", "initial"]


def test_compose_enumerates_shortest_first_and_the_goal_table_covers_every_goal():
    base = compose.scene_base("s", OBJS, ())
    ts = compose.compose(base, 2)
    n1 = sum(len(t.forward) == 1 for t in ts)
    assert n1 == len(compose.afforded(OBJS)) and all(len(t.forward) == 1 for t in ts[:n1])
    table = set(compose.goal_table(OBJS))
    assert all(s in table for t in ts for s in t.forward + t.reverse)
    assert all(compose.chain_problem(OBJS, t.forward) is None for t in ts)


def test_relation_names_the_goal_of_every_skill():
    rel = lambda s: tasks.relation(OBJS, s)  # noqa: E731
    assert rel(Subtask("pick_place", "red_cup", "tray")) == "in"
    assert rel(Subtask("stack", "red_cup", "red_cube")) == "on"
    assert rel(Subtask("open_lid", "box")) == "open" and rel(Subtask("close_lid", "box")) == "closed"
    assert rel(Subtask("push", "red_cube", INITIAL)) == "initial"


def test_an_object_that_does_not_fit_a_container_is_not_proposed():
    """examples/scenes/mug_bowl_block.toml: the mug is a container (3 cm inside), the 5 cm block is not
    proposed into it, but into the 14 cm bowl, and so is the mug (9 x 7 cm; its narrow side fits the bowl's
    8 cm centre region, its long side the bowl); the refusal names both sizes."""
    from radar_mjx.envs import scene_file

    sc = scene_file.load("examples/scenes/mug_bowl_block.toml")
    objs = sc.base.objects
    got = set(compose.afforded(objs))
    assert Subtask("pick_place", "red_cube", "bowl") in got and Subtask("pick_place", "mug", "bowl") in got
    assert Subtask("pick_place", "red_cube", "mug") not in got
    why = compose.step_problem(objs, Subtask("pick_place", "red_cube", "mug"))
    assert "does not fit into mug" in why and "5.0 x 5.0 cm" in why
