"""Factory episodes -> per-subtask demos: in-domain training data for the policy.

A stored factory episode (a forward or a LIFO reverse, validated by VQA and by the held ground
truth) holds one or more subtasks; its metadata's `predicate_record.spans` gives each subtask's
skill, object, destination and control-step range. The policy is trained and queried per subtask
(the context is a library demo of one skill), so each span becomes one demo episode shaped like an
affordance-library demo: `meta["subtask"]` (skill, obj, obj_id, dest, dest_id), `relevant_ids`
(object and destination: the point-cloud mask the factory applies), and for a back-to-initial
destination `meta["anchor"]`, the pose the object was returned to (the factory shows the policy
the object's plan-start cloud there; a validated reverse ends within the predicate's tolerance of
it, and the demo's own end pose is the goal its actions reach).

    eps = [read_episode(f) for f in files]
    demos = [d for ep in eps for d in split(ep)]          # then policy.demos.from_episodes(demos, cfg)

Episodes whose ground truth or per-subtask ground truth is not True are skipped (`usable`): a VQA
false success must not become a training demo.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from radar_mjx.datasets.episode import Episode

INITIAL = "initial"        # the destination name of a back-to-initial subtask (envs.tasks.INITIAL)
MIN_STEPS = 8              # a span shorter than this (control steps) holds no motion worth learning


def usable(ep: Episode) -> bool:
    """True for a factory episode whose whole-episode and per-subtask ground truths all hold."""
    m = ep.meta
    if m.get("kind") not in ("forward", "reverse") or m.get("ground_truth") is not True:
        return False
    sub_truth = m.get("subtask_ground_truth") or []
    return all(t is True for t in sub_truth)


def spans(ep: Episode) -> list[dict]:
    """The episode's subtask spans (predicate_record.spans), each {skill, obj, dest, start_step,
    num_steps, goal_index}; [] for an episode without a predicate record."""
    rec = ep.meta.get("predicate_record") or {}
    return [dict(s) for s in rec.get("spans") or [] if "num_steps" in s and "start_step" in s]


def _slice(ep: Episode, a: int, b: int, meta: dict) -> Episode:
    """Steps [a, b) of ep as a new Episode (times from 0, clouds inside the range, no replay)."""
    keep = (ep.points_step >= a) & (ep.points_step < b)
    if not keep.any():   # no cloud inside the span: the nearest one before it still shows the objects
        keep = np.zeros(len(ep.points_step), bool)
        keep[int(np.searchsorted(ep.points_step, a, side="right")) - 1] = True
    step = np.maximum(ep.points_step[keep] - a, 0)
    step, first = np.unique(step, return_index=True)
    return dataclasses.replace(
        ep, meta=meta, time_s=ep.time_s[a:b] - ep.time_s[a], ee_pose=ep.ee_pose[a:b], gripper=ep.gripper[a:b],
        grip_cmd=ep.grip_cmd[a:b], joint_pos=ep.joint_pos[a:b], body_pos=ep.body_pos[a:b],
        body_quat=ep.body_quat[a:b], points=ep.points[keep][first], point_ids=ep.point_ids[keep][first],
        points_step=step, action_ee=ep.action_ee[a:b], action_grip=ep.action_grip[a:b], replay=None)


def split(ep: Episode, *, min_steps: int = MIN_STEPS) -> list[Episode]:
    """One demo Episode per subtask span of a usable factory episode ([] when not usable).

    A span runs from its start step to the next span's start (or the episode's end), so the
    settle after the executor's last move, where the demo shows staying still, is kept."""
    if not usable(ep):
        return []
    ids = {o["name"]: int(o["id"]) for o in ep.meta["objects"]}
    sp = spans(ep)
    out = []
    for i, s in enumerate(sp):
        a = int(s["start_step"])
        b = int(sp[i + 1]["start_step"]) if i + 1 < len(sp) else ep.num_steps
        b = min(b, ep.num_steps)
        obj = s.get("obj", "")
        if b - a < min_steps or obj not in ids:
            continue
        dest = s.get("dest", "")
        dest_id = ids.get(dest, 0) if dest not in (INITIAL, "") else 0
        meta = {k: v for k, v in ep.meta.items() if k not in ("predicate_record", "subtask_vqa", "subtask_ground_truth")}
        meta.update({
            "kind": "demo", "skills": [s["skill"]], "subtask_index": i, "source_kind": ep.meta["kind"],
            "relevant_ids": sorted({ids[obj]} | ({dest_id} if dest_id else set())),
            "subtask": {"skill": s["skill"], "obj": obj, "obj_id": ids[obj], "dest": dest, "dest_id": dest_id},
        })
        demo = _slice(ep, a, b, meta)
        if dest_id == 0 and s["skill"] in ("pick_place", "push"):
            meta["anchor"] = _end_pose(demo, obj)
            demo = dataclasses.replace(demo, meta=meta)
        out.append(demo)
    return out


def _end_pose(ep: Episode, obj: str) -> dict:
    """{pos, quat} of body `obj` at the episode's last step (world; quat w, x, y, z)."""
    b = ep.body_names.index(obj)
    return {"pos": [float(v) for v in ep.body_pos[-1, b]], "quat": [float(v) for v in ep.body_quat[-1, b]]}
