"""TaskGroup.begin_subtasks: the one way a subtask begins, in the factory's routing and in evaluation."""

import numpy as np
import pytest

from radar_mjx import evaluate
from radar_mjx.datasets.library import Library
from radar_mjx.envs import scene as scene_lib, tasks
from radar_mjx.task_group import SUBTASK_SLACK_S, SubtaskStart, TaskGroup


@pytest.fixture(scope="module")
def lib():
    return Library.load()


def group(worlds: int, **kw):
    """A container_block group (cpu) and its initial carry (no physics needed: begin only writes rows)."""
    g = TaskGroup(tasks.get_task("container_block"), np.arange(worlds), "cpu", seed=0, **kw)
    return g, g.initial_carry(np.zeros((worlds, g.m.nsensordata)))


def test_begin_sets_the_started_rows_and_leaves_the_others(lib):
    """Forward (block into container) on world 2, reverse (block back to initial) on world 0: ids,
    goal index, mask, timeout and fresh counters land in those rows only."""
    g, c0 = group(3)
    t = g.task
    fwd, rev = t.forward[0], t.reverse[0]
    demo_f, demo_r = evaluate.pick_demo(lib, t, fwd), evaluate.pick_demo(lib, t, rev)
    c, begun = g.begin_subtasks(c0, np.array([2, 0]), [SubtaskStart(fwd, (demo_f,), extra_steps=80),
                                                       SubtaskStart(rev, (demo_r,), max_steps=40)], lib)
    names = [o.name for o in t.objects]
    assert begun.obj_id.tolist() == [names.index(fwd.obj) + 1, names.index(rev.obj) + 1]
    assert begun.dest_id.tolist() == [names.index(fwd.dest) + 1, 0]          # reverse: back to initial
    assert begun.goal.tolist() == [0, len(t.forward)]                         # index into forward + reverse
    timeout = int((lib.duration_s(demo_f) + SUBTASK_SLACK_S) / scene_lib.CTRL_DT_S)
    assert np.asarray(c.max_steps)[[2, 0]].tolist() == [timeout + 80, 40]
    assert begun.masks == [[begun.obj_id[0], begun.dest_id[0]], [begun.obj_id[1]]]
    active, begin, goal = (np.asarray(getattr(c, f)) for f in ("active", "begin", "goal"))
    assert active.tolist() == [True, False, True] and begin.tolist() == [True, False, True]
    assert goal.tolist() == [len(t.forward), 0, 0]
    rel = np.asarray(c.relevant)
    assert rel[2].tolist()[:2] == [begun.obj_id[0], begun.dest_id[0]] and rel[0].tolist()[0] == begun.obj_id[1]
    assert not rel[1].any() and not rel[0, 1:].any()
    assert np.asarray(c.max_steps).tolist()[1] == np.asarray(c0.max_steps).tolist()[1]   # untouched world


def test_the_masking_ablation_masks_to_every_object(lib):
    """mask_objects=False (evaluation's ablation): every object id is relevant, whatever the plan says."""
    g, c0 = group(1, mask_objects=False)
    sub = g.task.forward[0]
    c, begun = g.begin_subtasks(c0, np.array([0]), [SubtaskStart(sub, (evaluate.pick_demo(lib, g.task, sub),),
                                                                 mask=(1,))], lib)
    assert begun.masks == [list(range(1, g.k + 1))]
    assert np.asarray(c.relevant)[0].tolist() == list(range(1, g.k + 1))
