"""Shape descriptors of objects, for retrieving library demos by geometry rather than by name.

    descriptor(points [N, 3], normals [N, 3] | None) -> d [D]     one object's surface, body frame (m)
    distance(a, b) -> float                                        0 for the same shape

`object_descriptor(o)` describes a scene object (built-in: its MJCF geoms sampled; imported: the
entry's samples.npy); `body_descriptor(m, body)` describes the object a body heads in a compiled
model, e.g. the demo object in a library demo's scene.xml. Both sample the same visible surfaces,
so an object and a demo recorded on the same object give the same descriptor up to sampling noise
(`SAME_SHAPE` absorbs it).

The descriptor itself belongs to envs/shape_descriptor.py (written in parallel, same signatures).
Until that module is on main, `descriptor` and `distance` below are a PRIVATE FALLBACK, marked as
such: switch the two names to envs.shape_descriptor at merge and keep the rest.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np
import trimesh

# Descriptors closer than this count as the same shape (ties keep library order; no cross-shape
# imitation). Tuned to the fallback below: the library's cup (recorded before the cup got its foot)
# is 0.018 from today's, cube-cup 0.74. With envs/shape_descriptor.py the same pair is 0.14 apart
# and cube-cup 1.04, so raise this to about 0.25 at the switch (tests/policy/test_cross_shape.py and
# tests/planner/test_open_proposal.py check both sides of it).
SAME_SHAPE = 0.05
SAMPLES = 1024


# --- PRIVATE FALLBACK: replace with envs.shape_descriptor.descriptor / .distance at merge -----------
def descriptor(points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Fallback shape descriptor [4] of a surface sample (points [N, 3], body frame, m): the log of the
    horizontal extents (long, short) and of the height of the bounding box, and the convex hull's
    volume over the box's (1 for a box, pi/4 for a cylinder). Normals are not used."""
    p = np.asarray(points, np.float64)
    ext = np.maximum(p.max(0) - p.min(0), 1e-4)
    try:
        hull = trimesh.convex.convex_hull(p).volume
    except Exception:   # noqa: BLE001 -- a flat or degenerate sample has no 3D hull
        hull = 0.0
    ratio = float(np.clip(hull / np.prod(ext), 0.0, 1.0))
    return np.array([np.log(max(ext[0], ext[1])), np.log(min(ext[0], ext[1])), np.log(ext[2]), ratio])


def distance(a, b) -> float:
    """Fallback distance of two descriptors: Euclidean (log sizes, so 0.1 is about a 10 % size change)."""
    return float(np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64)))
# --- end of the PRIVATE FALLBACK --------------------------------------------------------------------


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
