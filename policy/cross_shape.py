"""Cross-shape settings of a subtask: one `retarget.Adapt` row from a library demo and the scene's objects.

A demo retrieved for an object of another shape (the nearest by envs.shapes) is imitated from the
geometry (policy/retarget.py, "Cross-shape imitation"). Its side comes from the demo episode itself:

    grasp_h    TCP height above the moved object's origin when the gripper closes (m)
    axis       the hand's closing axis (hand y) at that moment, world yaw (rad)
    support_h  the moved object's origin above the destination's origin at rest after the release (m)
    obj_shape / dest_shape   shape descriptors of the two objects, from the demo's own scene.xml
    half       half the moved object's narrowest horizontal width (m; the push contact offset)

The scene's side comes from the ObjectSpecs (grasp_height, region floor / flat top, push_half).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from radar_mjx.datasets.episode import Episode
from radar_mjx.datasets.library import scene_attachment
from radar_mjx.envs import shapes
from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.tasks import INITIAL, LID_SKILLS, Subtask, TaskSpec


@dataclasses.dataclass(frozen=True)
class DemoGeometry:
    """What a demo's motion assumed about its objects (see the module docstring)."""

    grasp_h: float
    axis: float
    support_h: float
    obj_shape: tuple[float, ...]
    dest_shape: tuple[float, ...]
    half: float


def demo_geometry(ep: Episode, path: str) -> DemoGeometry:
    """The DemoGeometry of a library demo episode (file `path`, for its scene.xml)."""
    import mujoco

    sub = ep.meta["subtask"]
    names = list(ep.body_names)
    closed = np.asarray(ep.grip_cmd) < 0.5
    g = int(np.argmax(closed)) if closed.any() else 0
    b = names.index(sub["obj"]) if sub["obj"] in names else None
    grasp_h = float(ep.ee_pose[g, 2, 3] - ep.body_pos[g, b, 2]) if b is not None else 0.0
    axis = float(np.arctan2(ep.ee_pose[g, 1, 1], ep.ee_pose[g, 0, 1]))
    support_h = 0.0   # at rest, after the release (the last recorded step)
    if sub["dest_id"] and sub["dest"] in names and b is not None:
        support_h = float(ep.body_pos[-1, b, 2] - ep.body_pos[-1, names.index(sub["dest"]), 2])
    xml = scene_attachment(path)
    obj_shape = dest_shape = ()
    half = 0.0
    if xml:
        obj_shape = shapes.xml_descriptor(xml, sub["obj"])
        if sub["dest_id"]:
            dest_shape = shapes.xml_descriptor(xml, sub["dest"])
        pts, _ = shapes.body_surface(mujoco.MjModel.from_xml_string(xml), sub["obj"])
        half = float(0.5 * min(np.ptp(pts[:, 0]), np.ptp(pts[:, 1])))
    return DemoGeometry(grasp_h, axis, support_h, obj_shape, dest_shape, half)


def support_height(d: ObjectSpec) -> float:
    """Height (m) of what rests in / on `d` above its origin: a container's floor, a flat top."""
    if d.region() is not None:
        return float(d.region()[1])
    return float(d.top()[1]) if d.top() is not None else 0.0


def adapt_row(task: TaskSpec, sub: Subtask, geo: DemoGeometry) -> dict[str, float]:
    """The Adapt fields of one world that runs `sub` of `task` by imitating a demo with geometry `geo`."""
    none = {"cross_obj": False, "cross_dest": False, "obj_dz": 0.0, "dest_dz": 0.0, "demo_axis": 0.0,
            "anchor": sub.dest == INITIAL, "push_dhalf": 0.0}
    if sub.skill in LID_SKILLS:
        return none
    o = task.object(sub.obj)
    cross_obj = bool(geo.obj_shape) and shapes.distance(shapes.object_descriptor(o), geo.obj_shape) >= shapes.SAME_SHAPE
    cross_dest, dest_dz = False, 0.0
    if sub.dest not in (INITIAL, ""):
        d = task.object(sub.dest)
        cross_dest = bool(geo.dest_shape) and (
            shapes.distance(shapes.object_descriptor(d), geo.dest_shape) >= shapes.SAME_SHAPE)
        dest_dz = support_height(d) - geo.support_h
    grasps = sub.skill in ("pick_place", "stack")
    return dict(none, cross_obj=cross_obj, cross_dest=cross_dest,
                obj_dz=o.grasp_height - geo.grasp_h if cross_obj and grasps else 0.0,
                dest_dz=dest_dz if (cross_obj or cross_dest) else 0.0, demo_axis=geo.axis,
                push_dhalf=o.push_half - geo.half if cross_obj else 0.0)
