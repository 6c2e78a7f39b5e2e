"""Segmented point-cloud observations: surface samples, virtual-camera culling, object masking.

Pipeline for one world (vmapped outside; `observe_batch` does it for a leading world axis W):

    samples  = world_samples(spec, body_pos, body_quat)     # [S, 3] points, [S, 3] normals, world
    keep     = facing_cameras(points, normals, cameras)     # [S] bool, back-face culling
    cloud    = observe(...)                                  # P of the kept samples, Gumbel-top-k
    cloud    = mask_objects(cloud, relevant, key, P')        # selective attention (optional)
    c, n     = object_centroids(cloud, num_objects)          # [K+1, 3] m, [K+1] counts

`CloudSpec` is built once on the host (numpy/trimesh) from an `mujoco.MjModel`: surface samples of
every visible geom of the listed bodies, with outward normals, in the BODY frame. At run time the
samples are moved by the tracked bodies' world poses (MuJoCo `xpos`, `xquat`), so the cloud follows
the objects every control step at the cost of one rigid transform per sample.

Conventions (all functions):
- Frames: world frame z up, robot base at the origin, table top at z = 0; metres.
- Quaternions are MuJoCo's (w, x, y, z), unit norm.
- Object ids are 1..K (`CloudSpec.num_objects` = K); id 0 means "no object".
- A `Cloud` has a fixed number of slots P. The first `n_valid` slots hold distinct samples drawn
  uniformly at random without replacement from the eligible ones (visible samples in `observe`,
  relevant valid points in `mask_objects`), `valid=True`. When fewer than P are eligible, the remaining
  slots repeat the valid ones cyclically (slot i holds valid slot i mod n_valid), with `valid=False`
  and `object_id = 0`; if none is eligible, every slot is zeros, id 0, invalid. So
  `valid == (object_id > 0)` always, and consumers that ignore `valid` still see on-surface points.
- Culling is back-face culling only (a sample is kept when its outward normal faces at least one
  camera); there is no occlusion between objects.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import trimesh

from radar_mjx.envs.math import quat_to_mat

# Virtual depth cameras [C, 3] m, world frame, in the spirit of RLBench's front and left/right
# shoulder cameras for a workspace x 0.3..0.7 m, y -0.35..0.35 m above the table top (z = 0).
DEFAULT_CAMERAS: tuple[tuple[float, float, float], ...] = (
    (1.3, 0.0, 0.9),  # front, facing the robot
    (0.3, 0.9, 0.9),  # left shoulder
    (0.3, -0.9, 0.9),  # right shoulder
)

# Geoms in MuJoCo groups 0..2 are drawn by the default viewer; those are the ones a camera sees.
MAX_VISIBLE_GROUP = 2

_G = mujoco.mjtGeom
_SUPPORTED_GEOMS = {
    int(_G.mjGEOM_BOX): "box",
    int(_G.mjGEOM_SPHERE): "sphere",
    int(_G.mjGEOM_CAPSULE): "capsule",
    int(_G.mjGEOM_CYLINDER): "cylinder",
    int(_G.mjGEOM_ELLIPSOID): "ellipsoid",
    int(_G.mjGEOM_MESH): "mesh",
}


class Cloud(NamedTuple):
    """Segmented point cloud of one world (add a leading W axis for a batch).

    Attributes:
      points:    [P, 3] float32, world frame, m.
      object_id: [P] int32, object id 1..K of each point; 0 for invalid slots.
      valid:     [P] bool, False for padding slots (see the module docstring).
    """

    points: jax.Array
    object_id: jax.Array
    valid: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class CloudSpec:
    """Static surface samples of the scene's objects, in their bodies' frames.

    A pytree: the arrays are leaves (pass the spec straight into `jax.jit` / `jax.vmap` with
    `in_axes=None`), the names, ids, counts and `num_objects` are static metadata.

    Attributes:
      tracked_bodies: (B,) MuJoCo body names; their order is the body axis B of `body_pos`/`body_quat`.
      body_ids:       (B,) MuJoCo body ids of `tracked_bodies` (index `d.xpos`, `d.xquat` with them).
      body_counts:    (B,) samples per tracked body; samples are stored in contiguous blocks in
                      `tracked_bodies` order, so `body_index` is non-decreasing.
      num_objects:    K, the largest object id.
      body_index:     [S] int32, row of `tracked_bodies` each sample is attached to.
      local_points:   [S, 3] float32, sample positions in the body frame, m.
      local_normals:  [S, 3] float32, unit outward surface normals in the body frame.
      object_id:      [S] int32, object id 1..K of each sample.
    """

    tracked_bodies: tuple[str, ...]
    body_ids: tuple[int, ...]
    body_counts: tuple[int, ...]
    num_objects: int
    body_index: np.ndarray
    local_points: np.ndarray
    local_normals: np.ndarray
    object_id: np.ndarray

    @property
    def num_samples(self) -> int:
        """S, the number of surface samples."""
        return int(self.local_points.shape[0])

    @classmethod
    def from_model(
        cls,
        m: mujoco.MjModel,
        objects: dict[int, Sequence[str]],
        *,
        samples_per_object: int = 1024,
        seed: int = 0,
        surfaces: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> "CloudSpec":
        """Sample the surfaces of the visible geoms of each object's bodies (host side, numpy).

        Every geom of the listed bodies with `geom_group <= 2` is sampled (collision flags are
        ignored); an object's `samples_per_object` samples are split across its geoms in proportion
        to surface area (largest remainder), and drawn uniformly over each geom's surface. Samples
        are stored ordered by object id, then body, then geom.

        Args:
          m: compiled MuJoCo model.
          objects: object id (1..K) -> names of the bodies that make up the object (e.g. a box base
            and its lid). A body may belong to one object only.
          samples_per_object: samples per object, so S = len(objects) * samples_per_object.
          seed: seed of the host-side sampler; the same model, objects and seed give the same spec.
          surfaces: object id -> (points [samples_per_object, 3], outward normals [.., 3]) given in the
            frame of the object's first body, used instead of sampling its geoms (imported meshes come
            with their own surface samples); these objects draw nothing from the sampler.

        Raises:
          ValueError: an id < 1, an unknown or repeated body name, or an object with no visible geom.
          NotImplementedError: a visible geom of a type other than box, sphere, capsule, cylinder,
            ellipsoid or mesh (planes, height fields, SDFs), named in the message.
        """
        if not objects:
            raise ValueError("objects is empty: give at least one {object id: [body names]}")
        if samples_per_object < 1:
            raise ValueError(f"samples_per_object must be >= 1, got {samples_per_object}")
        rng = np.random.default_rng(seed)
        tracked: list[str] = []
        body_ids: list[int] = []
        pts, nrm, bidx, oid = [], [], [], []
        for obj in sorted(objects):
            if int(obj) < 1:
                raise ValueError(f"object ids must be >= 1 (0 means 'none'), got {obj}")
            geoms = []  # (row in tracked, geom id)
            given = (surfaces or {}).get(obj)
            for name in objects[obj]:
                bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
                if bid < 0:
                    raise ValueError(f"object {obj}: no body named {name!r} in the model")
                if name in tracked:
                    raise ValueError(f"object {obj}: body {name!r} is listed more than once")
                tracked.append(name)
                body_ids.append(bid)
                row = len(tracked) - 1
                if given is not None:
                    if name == objects[obj][0]:     # given samples ride on the object's first body
                        p, q = (np.asarray(a, np.float64) for a in given)
                        pts.append(p)
                        nrm.append(q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12))
                        bidx.append(np.full(len(p), row))
                        oid.append(np.full(len(p), int(obj)))
                    continue
                for g in np.flatnonzero(m.geom_bodyid == bid):
                    if m.geom_group[g] <= MAX_VISIBLE_GROUP:
                        geoms.append((row, int(g)))
            if given is not None:
                continue
            if not geoms:
                raise ValueError(f"object {obj}: bodies {list(objects[obj])} have no visible geom "
                                 f"(geom_group <= {MAX_VISIBLE_GROUP})")
            areas = np.array([_geom_area(m, g) for _, g in geoms])
            counts = _allocate(areas, samples_per_object)
            for (row, g), n in zip(geoms, counts):
                if n == 0:
                    continue
                p, q = _sample_geom(m, g, int(n), rng)
                rot = np.empty(9)
                mujoco.mju_quat2Mat(rot, m.geom_quat[g])
                rot = rot.reshape(3, 3)
                pts.append(p @ rot.T + m.geom_pos[g])
                nrm.append(q @ rot.T)
                bidx.append(np.full(n, row))
                oid.append(np.full(n, int(obj)))
        body_index = np.concatenate(bidx).astype(np.int32)
        # Bodies are appended object by object and each body's geoms right after it, so the
        # blocks are contiguous; world_samples relies on it.
        assert np.all(np.diff(body_index) >= 0)
        return cls(
            tracked_bodies=tuple(tracked),
            body_ids=tuple(body_ids),
            body_counts=tuple(int(c) for c in np.bincount(body_index, minlength=len(tracked))),
            num_objects=max(int(k) for k in objects),
            body_index=body_index,
            local_points=np.concatenate(pts).astype(np.float32),
            local_normals=np.concatenate(nrm).astype(np.float32),
            object_id=np.concatenate(oid).astype(np.int32),
        )


jax.tree_util.register_dataclass(
    CloudSpec,
    data_fields=["body_index", "local_points", "local_normals", "object_id"],
    meta_fields=["tracked_bodies", "body_ids", "body_counts", "num_objects"],
)


# ----------------------------------------------------------------------------------------------
# Host-side sampling (numpy). Each sampler returns points [n, 3] and unit outward normals [n, 3]
# in the GEOM frame; MuJoCo sizes: box half-sizes, sphere radius, capsule/cylinder (radius,
# half-length along z), ellipsoid semi-axes.
# ----------------------------------------------------------------------------------------------


def _geom_area(m: mujoco.MjModel, g: int) -> float:
    """Surface area of geom g, m^2."""
    kind = _geom_kind(m, g)
    s = m.geom_size[g]
    if kind == "box":
        a, b, c = 2 * s
        return float(2 * (a * b + b * c + a * c))
    if kind == "sphere":
        return float(4 * np.pi * s[0] ** 2)
    if kind == "capsule":
        return float(4 * np.pi * s[0] ** 2 + 4 * np.pi * s[0] * s[1])
    if kind == "cylinder":
        return float(2 * np.pi * s[0] ** 2 + 4 * np.pi * s[0] * s[1])
    if kind == "ellipsoid":  # Knud Thomsen's approximation, < 1.1 % error
        p = 1.6075
        a, b, c = s ** p
        return float(4 * np.pi * ((a * b + a * c + b * c) / 3) ** (1 / p))
    return float(_geom_mesh(m, g).area)


def _geom_kind(m: mujoco.MjModel, g: int) -> str:
    kind = _SUPPORTED_GEOMS.get(int(m.geom_type[g]))
    if kind is None:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
        raise NotImplementedError(
            f"geom {name!r} of body {body!r}: type {mujoco.mjtGeom(m.geom_type[g]).name} has no "
            f"surface sampler (supported: {sorted(_SUPPORTED_GEOMS.values())}); put it in a geom "
            f"group > {MAX_VISIBLE_GROUP} to leave it out of the cloud")
    return kind


def _geom_mesh(m: mujoco.MjModel, g: int) -> trimesh.Trimesh:
    """Mesh of a mesh geom in its mesh (= geom) frame, faces wound outward."""
    k = int(m.geom_dataid[g])
    v0, nv = int(m.mesh_vertadr[k]), int(m.mesh_vertnum[k])
    f0, nf = int(m.mesh_faceadr[k]), int(m.mesh_facenum[k])
    mesh = trimesh.Trimesh(m.mesh_vert[v0:v0 + nv].astype(np.float64),
                           m.mesh_face[f0:f0 + nf].astype(np.int64), process=False)
    mesh.fix_normals()  # consistent winding; outward (positive volume) when watertight
    return mesh


def _allocate(weights: np.ndarray, total: int) -> np.ndarray:
    """Split `total` into integer counts proportional to `weights` (largest remainder)."""
    w = np.maximum(np.asarray(weights, np.float64), 0.0)
    w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / len(w))
    raw = w * total
    counts = np.floor(raw).astype(np.int64)
    counts[np.argsort(-(raw - counts), kind="stable")[: total - counts.sum()]] += 1
    return counts


def _unit_sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _disk(n: int, r: float, rng: np.random.Generator) -> np.ndarray:
    """Uniform points [n, 2] in a disk of radius r."""
    rad = r * np.sqrt(rng.uniform(size=n))
    th = rng.uniform(0, 2 * np.pi, size=n)
    return np.stack([rad * np.cos(th), rad * np.sin(th)], axis=1)


def _sample_geom(m: mujoco.MjModel, g: int, n: int, rng: np.random.Generator):
    """n uniform surface samples of geom g: points [n, 3] m and outward unit normals [n, 3]."""
    kind = _geom_kind(m, g)
    s = m.geom_size[g].astype(np.float64)
    if kind == "box":
        # Faces 0..5: axis = i // 2, sign = +1 for even i; face area is the product of the others.
        face_area = np.repeat([s[1] * s[2], s[0] * s[2], s[0] * s[1]], 2)
        face = rng.choice(6, size=n, p=face_area / face_area.sum())
        axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
        p = rng.uniform(-1, 1, size=(n, 3)) * s
        p[np.arange(n), axis] = sign * s[axis]
        q = np.zeros((n, 3))
        q[np.arange(n), axis] = sign
        return p, q
    if kind == "sphere":
        q = _unit_sphere(n, rng)
        return s[0] * q, q
    if kind in ("capsule", "cylinder"):
        r, h = s[0], s[1]
        side_area = 4 * np.pi * r * h
        end_area = 4 * np.pi * r ** 2 if kind == "capsule" else 2 * np.pi * r ** 2
        on_side = rng.uniform(size=n) < side_area / (side_area + end_area)
        p, q = np.empty((n, 3)), np.empty((n, 3))
        ns = int(on_side.sum())
        th = rng.uniform(0, 2 * np.pi, size=ns)
        q[on_side] = np.stack([np.cos(th), np.sin(th), np.zeros(ns)], axis=1)
        p[on_side] = r * q[on_side]
        p[on_side, 2] = rng.uniform(-h, h, size=ns)
        ne = n - ns
        if kind == "capsule":  # a sphere split at its equator, halves shifted to z = +-h
            u = _unit_sphere(ne, rng)
            q[~on_side] = u
            p[~on_side] = r * u + np.sign(u[:, 2:3] + 1e-300) * np.array([0.0, 0.0, h])
        else:  # two flat caps at z = +-h
            sign = np.where(rng.uniform(size=ne) < 0.5, 1.0, -1.0)
            p[~on_side] = np.concatenate([_disk(ne, r, rng), sign[:, None] * h], axis=1)
            q[~on_side] = np.stack([np.zeros(ne), np.zeros(ne), sign], axis=1)
        return p, q
    if kind == "ellipsoid":
        # Map the unit sphere by diag(s); keep u with probability dA(u) / max dA, where the area
        # element is |s| * |diag(1/s) u| (cofactor form: sqrt((bc ux)^2 + (ac uy)^2 + (ab uz)^2)).
        cof = np.array([s[1] * s[2], s[0] * s[2], s[0] * s[1]])
        out = []
        while sum(len(o) for o in out) < n:
            u = _unit_sphere(4 * n, rng)
            da = np.linalg.norm(u * cof, axis=1)
            out.append(u[rng.uniform(size=len(u)) * cof.max() < da])
        u = np.concatenate(out)[:n]
        q = u / s
        return u * s, q / np.linalg.norm(q, axis=1, keepdims=True)
    mesh = _geom_mesh(m, g)
    p, face = trimesh.sample.sample_surface(mesh, n, seed=rng)
    return np.asarray(p), np.asarray(mesh.face_normals[face])


# ----------------------------------------------------------------------------------------------
# Device side (jnp), one world.
# ----------------------------------------------------------------------------------------------


def gather_poses(spec: CloudSpec, xpos: jax.Array, xquat: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Tracked-body poses from full MuJoCo arrays: xpos [..., nbody, 3] m, xquat [..., nbody, 4]
    (w, x, y, z), world frame -> body_pos [..., B, 3], body_quat [..., B, 4]."""
    idx = np.asarray(spec.body_ids, np.int32)
    return xpos[..., idx, :], xquat[..., idx, :]


def world_samples(spec: CloudSpec, body_pos: jax.Array, body_quat: jax.Array
                  ) -> tuple[jax.Array, jax.Array]:
    """All surface samples in the world frame: points [S, 3] m and unit normals [S, 3].

    body_pos [B, 3] m and body_quat [B, 4] (w, x, y, z) are the world poses of
    `spec.tracked_bodies`, in that order.
    """
    rot = quat_to_mat(jnp.asarray(body_quat), normalize=False)  # [B, 3, 3], body -> world
    pos = jnp.asarray(body_pos)
    lp, ln = jnp.asarray(spec.local_points), jnp.asarray(spec.local_normals)
    ps, ns, start = [], [], 0
    for b, count in enumerate(spec.body_counts):  # samples are contiguous per body: static slices
        ps.append(lp[start:start + count] @ rot[b].T + pos[b])
        ns.append(ln[start:start + count] @ rot[b].T)
        start += count
    return jnp.concatenate(ps), jnp.concatenate(ns)


def facing_cameras(points: jax.Array, normals: jax.Array, cameras=DEFAULT_CAMERAS) -> jax.Array:
    """Back-face culling: [S] bool, True where dot(n, cam - p) > 0 for at least one camera.

    points, normals [S, 3] and cameras [C, 3] are in the world frame (m); no occlusion test.
    """
    cams = jnp.asarray(cameras, points.dtype).reshape(-1, 3)
    to_cam = cams[None, :, :] - points[:, None, :]  # [S, C, 3]; fastest form measured on CPU
    return jnp.any(jnp.einsum("sd,scd->sc", normals, to_cam) > 0, axis=1)


def _select(eligible: jax.Array, key: jax.Array, num_points: int) -> tuple[jax.Array, jax.Array]:
    """Draw num_points of the eligible entries [N] bool uniformly without replacement.

    Gumbel-top-k: the k largest of (Gumbel noise, -inf where not eligible) are a uniform sample
    without replacement of the eligible entries, in random order, with static shapes. Returns
    source indices [num_points] int32 and valid [num_points] bool, per the module's padding rule
    (slots past the eligible count repeat the valid slots cyclically and are invalid).
    """
    n = eligible.shape[0]
    scores = jnp.where(eligible, jax.random.gumbel(key, (n,)), -jnp.inf)
    _, order = jax.lax.top_k(scores, min(num_points, n))
    n_valid = jnp.minimum(jnp.sum(eligible), num_points)
    slot = jnp.arange(num_points)
    index = order[slot % jnp.maximum(n_valid, 1)]
    return index.astype(jnp.int32), slot < n_valid


def _gather(points: jax.Array, ids: jax.Array, index: jax.Array, valid: jax.Array) -> Cloud:
    any_valid = jnp.any(valid)
    return Cloud(
        points=jnp.where(any_valid, points[index], 0.0),
        object_id=jnp.where(valid, ids[index], 0).astype(jnp.int32),
        valid=valid,
    )


def observe(spec: CloudSpec, body_pos: jax.Array, body_quat: jax.Array, key: jax.Array, *,
            num_points: int = 512, cameras=DEFAULT_CAMERAS) -> Cloud:
    """Depth-camera-like segmented cloud of one world: points [P, 3] m (world), ids [P], valid [P].

    Moves the spec's samples by the tracked bodies' world poses (body_pos [B, 3] m, body_quat [B, 4]
    (w, x, y, z)), keeps those facing at least one of `cameras` ([C, 3] m, world), and draws
    `num_points` of them uniformly without replacement with `key`. The same inputs and key give the
    same cloud. num_points is static (one compile per value).
    """
    p, n = world_samples(spec, body_pos, body_quat)
    index, valid = _select(facing_cameras(p, n, cameras), key, num_points)
    return _gather(p, jnp.asarray(spec.object_id), index, valid)


def observe_batch(spec: CloudSpec, body_pos: jax.Array, body_quat: jax.Array, key: jax.Array, *,
                  num_points: int = 512, cameras=DEFAULT_CAMERAS) -> Cloud:
    """`observe` vmapped over worlds: body_pos [W, B, 3], body_quat [W, B, 4], key [W] (one key per
    world) -> Cloud with points [W, P, 3], object_id [W, P], valid [W, P]. Cameras are shared."""
    fn = lambda p, q, k: observe(spec, p, q, k, num_points=num_points, cameras=cameras)  # noqa: E731
    return jax.vmap(fn)(body_pos, body_quat, key)


def mask_objects(cloud: Cloud, relevant: jax.Array, key: jax.Array, num_points: int) -> Cloud:
    """Selective attention: keep only valid points whose id is in `relevant`, resampled to num_points.

    relevant [R] int32 object ids, padded with 0 (unused). Points are drawn uniformly without
    replacement from the kept ones (Gumbel-top-k with `key`), padded per the module's rule; if no
    point is relevant, every slot is invalid. Masking off = pass every id 1..K (`all_object_ids`).
    Output: points [num_points, 3] m (world), object_id [num_points] int32, valid [num_points] bool.
    """
    rel = jnp.asarray(relevant, jnp.int32)
    hit = jnp.any((cloud.object_id[:, None] == rel[None, :]) & (rel[None, :] > 0), axis=1)
    index, valid = _select(cloud.valid & hit, key, num_points)
    return _gather(cloud.points, cloud.object_id, index, valid)


def all_object_ids(num_objects: int) -> jax.Array:
    """[K] int32 ids 1..K: the `relevant` argument that turns masking off."""
    return jnp.arange(1, num_objects + 1, dtype=jnp.int32)


def object_centroids(cloud: Cloud, num_objects: int) -> tuple[jax.Array, jax.Array]:
    """Mean of the valid points of each id: centroids [K+1, 3] m (world) and counts [K+1] int32.

    Row k is object id k; row 0 (no object) and objects with no valid point have count 0 and
    centroid (0, 0, 0). Works on one world; vmap for W.
    """
    w = cloud.valid.astype(cloud.points.dtype)
    ids = jnp.where(cloud.valid, cloud.object_id, 0)
    sums = jax.ops.segment_sum(cloud.points * w[:, None], ids, num_segments=num_objects + 1)
    counts = jax.ops.segment_sum(w, ids, num_segments=num_objects + 1)
    cent = sums / jnp.maximum(counts, 1.0)[:, None]
    return cent, counts.astype(jnp.int32)
