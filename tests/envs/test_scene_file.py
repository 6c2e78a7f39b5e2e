"""Scene files: the ten registry tasks as TOML, and one-line errors that name the file, line and field."""

import dataclasses

import pytest

from radar_mjx.envs import scene_file, tasks
from radar_mjx.envs.scene_file import SceneError

from legacy_tasks import legacy_tasks


@pytest.mark.parametrize("tid", tasks.REGISTRY_ORDER)
def test_toml_tasks_equal_the_python_ones_field_by_field(tid):
    """Each envs/scenes/<id>.toml builds exactly the TaskSpec envs/tasks.py used to write in Python."""
    old, new = legacy_tasks()[tid], tasks.TASKS[tid]
    for f in dataclasses.fields(tasks.TaskSpec):
        assert getattr(new, f.name) == getattr(old, f.name), (tid, f.name)
    assert new == old and hash(new) == hash(old)


def test_registry_order_is_unchanged():
    """`--task all` splits worlds in the registry's order, which the scene files keep."""
    assert tasks.TASK_IDS == tuple(legacy_tasks())
    assert sorted(scene_file.builtin_ids()) == sorted(tasks.TASK_IDS)


GOOD = """
[scene]
id = "demo"

[[object]]
name = "red_cup"
kind = "cup"

[[object]]
name = "bin"
kind = "container"
y_m = [0.1, 0.28]
"""


def test_a_scene_without_tasks_proposes_them():
    """No [[task]] table: the scene's tasks are composed from the objects' affordances."""
    s = scene_file.parse(GOOD, "demo.toml")
    assert not s.tasks and s.propose_steps == 2
    assert [t.id for t in s.proposals] == ["pick_place.red_cup.bin"]


@pytest.mark.parametrize("edit,where", [
    (('kind = "cup"', 'kind = "mug"'), r"demo.toml:7: object\[0\].kind: unknown kind 'mug'"),
    (('y_m = [0.1, 0.28]', 'y_m = [0.3, 0.1]'), r"demo.toml:12: object\[1\].y_m: low 0.3 is above high 0.1"),
    (('y_m = [0.1, 0.28]', 'y_m = [0.1, 0.9]'), r"demo.toml:12: object\[1\].y_m: .* the arm's reach"),
    (('name = "bin"', 'name = "red_cup"'), r"demo.toml:10: object\[1\].name: 'red_cup' is used by another"),
    (('kind = "container"', 'kind = "container"\nlid = 3'), r"demo.toml:12: object\[1\].lid: unknown field"),
    (('id = "demo"', 'id = "Demo!"'), r"demo.toml:3: scene.id: 'Demo!' is not a lower-case identifier"),
    (('id = "demo"', 'id = "demo'), r"demo.toml:3: not valid TOML"),
    (('kind = "cup"', 'kind = "cup"\nstate = "open"'), r"object\[0\].state: only articulated objects"),
])
def test_bad_fields_are_named_with_file_and_line(edit, where):
    with pytest.raises(SceneError, match=where) as e:
        scene_file.parse(GOOD.replace(*edit, 1), "demo.toml")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("step,words", [
    ('"pick_place(bin, red_cup)"', "pick_place needs a graspable object; bin is a container"),
    ('"stack(red_cup, bin)"', "stack needs a movable object with a flat top"),
    ('"pour(red_cup, bin)"', "unknown skill 'pour'"),
    ('"pick_place(red_cup)"', "pick_place needs a destination"),
    ('"pick_place(red_cup, bin)", "pick_place(red_cup, bin)"', "red_cup was already placed"),
])
def test_bad_tasks_are_refused_structurally(step, words):
    text = GOOD + f'\n[[task]]\nforward = [{step}]\n'
    with pytest.raises(SceneError, match=r"demo.toml:\d+: task\[0\].forward: .*" + words.replace("(", r"\(")):
        scene_file.parse(text, "demo.toml")


def test_fixed_task_gets_a_derived_instruction_and_the_scene_id():
    s = scene_file.parse(GOOD + '\n[[task]]\nforward = ["pick_place(red_cup, bin)"]\n', "demo.toml")
    (t,) = s.tasks
    assert t.id == "demo" and t.instruction == "put the red cup into the large container"
    assert t.reverse == (tasks.Subtask("pick_place", "red_cup", tasks.INITIAL),)


def test_readme_example_is_the_shipped_example_scene():
    """README "Make a scene" annotates examples/scenes/tray_and_blocks.toml field for field."""
    import os
    import re

    root = os.path.join(os.path.dirname(__file__), "..", "..")
    text = open(os.path.join(root, "README.md")).read().split("## Make a scene")[1]
    readme = scene_file.parse(re.search(r"```toml\n(.*?)```", text, re.S).group(1), "README.md")
    example = scene_file.load(os.path.join(root, "examples", "scenes", "tray_and_blocks.toml"))
    assert readme.base == example.base and readme.propose_steps == example.propose_steps == 2
    assert [t.id for t in readme.proposals] == [t.id for t in example.proposals]
