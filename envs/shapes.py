"""Shape descriptors of objects, for retrieving library demos by geometry rather than by name.

    descriptor(points [N, 3], normals [N, 3] | None) -> d [D]     one object's surface, body frame (m)
    distance(a, b) -> float                                        0 for the same shape

`object_descriptor(o)` describes a scene object (built-in: its MJCF geoms sampled; imported: the
entry's samples.npy); `body_descriptor(m, body)` describes the object a body heads in a compiled
model, e.g. the demo object in a library demo's scene.xml. Both sample the same visible surfaces,
so an object and a demo recorded on the same object give the same descriptor up to sampling noise
(`SAME_SHAPE` absorbs it).

The descriptor and its distance are envs/shape_descriptor.py's (re-exported here).
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from radar_mjx.envs.shape_descriptor import descriptor, distance  # re-exported

# Descriptors closer than this count as the same shape (ties keep library order; no cross-shape
# imitation). With envs/shape_descriptor.py the library's cup (recorded before the cup got its foot)
# is 0.14 from today's and cube-cup 1.04 apart (tests/policy/test_cross_shape.py and
# tests/planner/test_open_proposal.py check both sides of it).
SAME_SHAPE = 0.25
SAMPLES = 1024




def _subtree(m: mujoco.MjModel, body: int) -> list[str]:
    """Names of `body` and every body below it."""
    out = []
    for b in range(m.nbody):
        a = b
        while a > 0 and a != body:
            a = int(m.body_parentid[a])
        if a == body:
            out.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b))
    return out


def body_surface(m: mujoco.MjModel, body: str, n: int = SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Surface samples (points [n, 3], normals [n, 3]) of the visible geoms of `body` and the bodies
    below it, in `body`'s frame at the model's reference pose."""
    from radar_mjx.envs.observation import CloudSpec

    bid = m.body(body).id
    spec = CloudSpec.from_model(m, {1: _subtree(m, bid)}, samples_per_object=n, seed=0)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    R0, p0 = d.xmat[bid].reshape(3, 3), d.xpos[bid]
    pts, nrm = [], []
    for row, b in enumerate(spec.body_ids):
        sel = spec.body_index == row
        R, p = d.xmat[b].reshape(3, 3), d.xpos[b]
        world = spec.local_points[sel] @ R.T + p
        pts.append((world - p0) @ R0)
        nrm.append(spec.local_normals[sel] @ R.T @ R0)
    return np.concatenate(pts), np.concatenate(nrm)


def body_descriptor(m: mujoco.MjModel, body: str) -> tuple[float, ...]:
    """Descriptor of the object that `body` heads in model `m` (see body_surface)."""
    return tuple(float(x) for x in descriptor(*body_surface(m, body)))


@functools.lru_cache(maxsize=256)
def xml_descriptor(xml: str, body: str) -> tuple[float, ...]:
    """Descriptor of body `body` of an MJCF text (a demo's scene.xml), cached by text."""
    return body_descriptor(mujoco.MjModel.from_xml_string(xml), body)


@functools.lru_cache(maxsize=256)
def object_descriptor(o) -> tuple[float, ...]:
    """Descriptor of a scene object (objects.ObjectSpec): imported entries from their samples.npy,
    built-ins from their MJCF geoms (the same surfaces a demo scene samples)."""
    from radar_mjx.envs import imported, scene

    if o.imported and not o.articulated:
        pts, nrm = imported.cloud_surfaces((o,), SAMPLES)[1]
        return tuple(float(x) for x in descriptor(pts, nrm))
    m, _, _ = scene.build_scene((o,))
    return body_descriptor(m, o.name)
