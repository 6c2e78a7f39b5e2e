"""policy/subtasks.py: factory episodes cut into per-subtask demos (in-domain training data)."""

import dataclasses
import os

import numpy as np

from radar_mjx.datasets.episode import read_episode
from radar_mjx.policy import demos, subtasks

DEMOS = os.path.join(os.path.dirname(demos.__file__), "..", "datasets", "library", "demos")


def _factory_like(truth=True, sub_truth=(True, True)):
    """A library demo dressed as a two-subtask factory forward: pick into the container, then back."""
    ep = read_episode(os.path.join(DEMOS, "pick_place-container_block-forward0-s100w0.mcap"))
    T = ep.num_steps
    half = T // 2
    meta = dict(ep.meta, kind="forward", ground_truth=truth, subtask_ground_truth=list(sub_truth),
                predicate_record={"spans": [
                    {"goal_index": 0, "skill": "pick_place", "obj": "red_cube", "dest": "container", "start_step": 0,
                     "num_steps": half - 10},
                    {"goal_index": 1, "skill": "pick_place", "obj": "red_cube", "dest": "initial",
                     "start_step": half, "num_steps": T - half}]})
    meta.pop("subtask", None)
    meta.pop("anchor", None)
    return dataclasses.replace(ep, meta=meta)


def test_split_cuts_each_span_with_its_mask_and_anchor():
    ep = _factory_like()
    a, b = subtasks.split(ep)
    half = ep.num_steps // 2
    assert a.num_steps == half and b.num_steps == ep.num_steps - half    # a span runs to the next one's start
    np.testing.assert_array_equal(a.ee_pose, ep.ee_pose[:half])
    np.testing.assert_array_equal(b.ee_pose, ep.ee_pose[half:])
    assert b.time_s[0] == 0.0 and np.all(np.diff(b.time_s) > 0)
    assert a.meta["subtask"]["dest_id"] == 2 and a.meta["relevant_ids"] == [1, 2] and "anchor" not in a.meta
    assert b.meta["subtask"]["dest_id"] == 0 and b.meta["relevant_ids"] == [1]
    cube = ep.body_names.index("red_cube")
    np.testing.assert_allclose(b.meta["anchor"]["pos"], ep.body_pos[-1, cube])   # where the reverse put it
    assert b.points_step[0] >= 0 and b.points_step[-1] < b.num_steps and len(b.points_step) >= 1


def test_split_refuses_false_successes():
    assert subtasks.split(_factory_like(truth=False)) == []
    assert subtasks.split(_factory_like(sub_truth=(True, False))) == []
    assert subtasks.split(dataclasses.replace(_factory_like(), meta=dict(_factory_like().meta, kind="demo"))) == []


def test_split_demos_convert_with_shared_task_ids(tiny_cfg):
    a, b = subtasks.split(_factory_like())
    c, d = subtasks.split(_factory_like())
    ds = demos.from_episodes([a, b, c, d], tiny_cfg)
    assert ds["task"].tolist() == [0, 1, 0, 1]        # same skill and object kinds: one task id
    assert np.all(ds["length"] > 0) and ds["skipped_long"] == 0
    short = demos.from_episodes([a, b], tiny_cfg, t_max=int(ds["length"].min()) - 1, skip_long=True)
    assert short["skipped_long"] >= 1 and len(short["length"]) == 2 - short["skipped_long"]
