"""The ten registry tasks as envs/tasks.py wrote them in Python before they became scene files
(envs/scenes/*.toml): the reference that tests/envs/test_scene_file.py compares the TOML-built
TaskSpecs with, field by field. Moved here verbatim from envs/tasks.py (commit 13e1e3e)."""

import math

from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.tasks import Placement, Subtask, TaskSpec

_LEFT = (0.10, 0.28)


def _container_task(tid: str, title: str, item: ObjectSpec) -> TaskSpec:
    distractors = (ObjectSpec("blue_cup", "cup", "blue", True), ObjectSpec("green_cube", "cube", "green", True))
    return TaskSpec(
        id=tid, title=title, instruction=f"put the {item.label} into the large container",
        objects=(item, ObjectSpec("container", "container", "red")) + distractors,
        placements=(
            Placement("container", x=(0.46, 0.56), y=_LEFT, yaw=(-math.pi / 4, math.pi / 4)),
            Placement(item.name, x=(0.38, 0.60), y=(-0.26, -0.02)),
            Placement("blue_cup", x=(0.36, 0.62), y=(-0.26, 0.02)),
            Placement("green_cube", x=(0.36, 0.62), y=(-0.26, 0.02)),
        ),
        forward=(Subtask("pick_place", item.name, "container"),),
    )


def _box_task(tid: str, title: str, instruction: str, forward, lid_init: float) -> TaskSpec:
    return TaskSpec(
        id=tid, title=title, instruction=instruction,
        objects=(ObjectSpec("box", "box", "brown"),),
        placements=(Placement("box", x=(0.42, 0.52), y=(0.0, 0.14), yaw=(-math.pi / 8, math.pi / 8)),),
        forward=forward, lid_init=lid_init,
    )


def legacy_tasks() -> dict[str, TaskSpec]:
    red_cube = ObjectSpec("red_cube", "cube", "red")
    tasks = [
        _container_task("container_cup", "Large Container (Cup)", ObjectSpec("red_cup", "cup", "red")),
        _container_task("container_block", "Large Container (Block)", red_cube),
        _container_task("container_laptop", "Large Container (Laptop)", ObjectSpec("laptop", "laptop", "grey")),
        TaskSpec(
            id="push_block", title="Push Block", instruction="push the red block onto the green target",
            objects=(red_cube, ObjectSpec("target", "target_pad", "green"),
                     ObjectSpec("blue_cube", "cube", "blue", True), ObjectSpec("yellow_cup", "cup", "yellow", True)),
            placements=(
                Placement("red_cube", x=(0.42, 0.56), y=(-0.12, 0.12), yaw=(-math.pi / 4, math.pi / 4)),
                Placement("target", relative_to="red_cube", distance=0.175, direction=(-math.pi, math.pi),
                          yaw=(0.0, 0.0)),
                Placement("blue_cube"), Placement("yellow_cup"),
            ),
            forward=(Subtask("push", "red_cube", "target"),),
            clear_paths=(("red_cube", "target"),),
        ),
        TaskSpec(
            id="stack_block", title="Stack Block", instruction="stack the red block on the blue block",
            objects=(red_cube, ObjectSpec("blue_cube", "cube", "blue"), ObjectSpec("green_cube", "cube", "green", True)),
            placements=(Placement("red_cube", y=(-0.25, 0.0)), Placement("blue_cube", y=(0.0, 0.25)),
                        Placement("green_cube")),
            forward=(Subtask("stack", "red_cube", "blue_cube"),),
        ),
        _box_task("close_box", "Close Box", "close the box", (Subtask("close_lid", "box"),), 2.0),
        _box_task("open_box", "Open Box", "open the box", (Subtask("open_lid", "box"),), 0.0),
        TaskSpec(
            id="laptop_cup_tray", title="Put Laptop & Cup into Tray", instruction="put the laptop and the cup into the tray",
            objects=(ObjectSpec("laptop", "laptop", "grey"), ObjectSpec("red_cup", "cup", "red"),
                     ObjectSpec("tray", "tray", "white")),
            placements=(Placement("tray", x=(0.46, 0.54), y=(0.08, 0.16), yaw=(-math.pi / 10, math.pi / 10)),
                        Placement("laptop", x=(0.38, 0.58), y=(-0.28, -0.12)),
                        Placement("red_cup", x=(0.38, 0.60), y=(-0.28, -0.08))),
            forward=(Subtask("pick_place", "laptop", "tray"), Subtask("pick_place", "red_cup", "tray")),
        ),
        TaskSpec(
            id="push_stack_blocks", title="Push & Stack Blocks",
            instruction="push the red block onto the green target, then stack the blue block on it",
            objects=(red_cube, ObjectSpec("target", "target_pad", "green"), ObjectSpec("blue_cube", "cube", "blue")),
            placements=(
                Placement("red_cube", x=(0.42, 0.56), y=(-0.12, 0.12), yaw=(-math.pi / 4, math.pi / 4)),
                Placement("target", relative_to="red_cube", distance=0.175, direction=(-math.pi, math.pi),
                          yaw=(0.0, 0.0)),
                Placement("blue_cube"),
            ),
            forward=(Subtask("push", "red_cube", "target"), Subtask("stack", "blue_cube", "red_cube")),
            clear_paths=(("red_cube", "target"),),
        ),
        _box_task("close_open_box", "Close then Open Box", "close the box, then open it again",
                  (Subtask("close_lid", "box"), Subtask("open_lid", "box")), 2.0),
    ]
    return {t.id: t for t in tasks}


