"""Routing's new subtasks applied to a task group's carry: the device half of `BeginSubtask`.

For the worlds that begin a subtask at the next tick (routing.BeginSubtask, in world order):
demo retrieval (the plan's ranking, else the library's by skill, motion and object shape), the
executor context, mask, goal and timeout (TaskGroup.begin_subtasks), the homing motion's lift
target, the plan-start read-out of a new forward, and the anchor cloud of a back-to-initial step
(the object's cloud at plan start, selected from the episode buffer on the device). Every write
scatters only those worlds' rows into the carry of the tick after (carry.scatter_fields /
copy_rows); nothing of the carry travels to the host and back.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from radar_mjx import episode_buffer
from radar_mjx.carry import PD, Carry, GroupState, copy_rows, scatter_fields, where_worlds
from radar_mjx.datasets.library import Library
from radar_mjx.envs import shapes
from radar_mjx.envs.tasks import dest_kind
from radar_mjx.chunk import HOME_LIFT_M, HOME_STEPS, ee_pose
from radar_mjx.task_group import SubtaskStart, TaskGroup


def ranked_demos(library: Library, task, step) -> tuple[str, ...]:
    """A plan step's demos, best first: the plan's own ranking, else the library's nearest of the
    step's skill by motion (envs.tasks.dest_kind) and the moved object's shape (envs.shapes)."""
    st = step.subtask
    return tuple(step.demo_ids) or tuple(d.id for d in library.nearest(
        st.skill, dest_kind(task.objects, st), shapes.object_descriptor(task.object(st.obj)), k=8))


def start_subtasks(g: TaskGroup, s: GroupState, c: Carry, begins: Sequence, library: Library) -> Carry:
    """Carry c with the worlds of `begins` (routing.BeginSubtask records) set to begin their subtasks."""
    rows = np.array([b.world for b in begins], np.int64)
    todo = [SubtaskStart(subtask=b.step.subtask, demo_ids=ranked_demos(library, g.task, b.step), mask=tuple(b.step.mask),
                         extra_steps=HOME_STEPS if b.homing else 0) for b in begins]
    c, begun = g.begin_subtasks(c, rows, todo, library)
    ro = s.seen.ro   # the tick routing is about: the worlds that start now were idle since
    homing = rows[[b.homing for b in begins]]
    if len(homing):
        lift = ee_pose(ro).at[:, 2, 3].add(HOME_LIFT_M)   # every world's, on the device (fixed shapes); homing's are used
        c = copy_rows(scatter_fields(c, homing, homing=np.full(len(homing), HOME_STEPS)), homing, home_lift=lift)
    new_forward = rows[[b.new_forward for b in begins]]
    if len(new_forward):
        # Plan start: goals 'back to initial' refer to this state; anchors are the object clouds now.
        nfw = np.zeros(g.w, bool)
        nfw[new_forward] = True
        c = c.replace(init_ro=where_worlds(jnp.asarray(nfw), ro, c.init_ro))
    back = [j for j in np.nonzero(begun.dest_id == 0)[0] if s.forward_start_held(int(rows[j]))]
    if back:
        rows_ = rows[np.asarray(back)]
        chunks, obj = np.zeros(g.w, np.int64), np.zeros(g.w, np.int64)
        chunks[rows_], obj[rows_] = s.fwd_start_chunk[rows_], begun.obj_id[np.asarray(back)]
        pts, ok = episode_buffer.object_points(s.buf, chunks, obj, PD)
        c = copy_rows(c, rows_, anchor_pts=pts, anchor_ok=ok)
    return c
