"""Contract tests for envs/observation.py: surface samples, culling, sampling, masking, centroids."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from radar_mjx.envs import observation as obs

# float32 world coordinates of ~1 m carry ~1e-7 m of rounding; 1e-4 m leaves room for the rotation.
_TOLERANCE = 1e-4
_SAMPLES = 256  # per object, keeps the tests fast
_P = 128  # points per cloud

# Hexagonal prism, 12 vertices (MuJoCo builds the convex hull), radius 3 cm, height 4 cm.
_HEX = " ".join(f"{0.03 * np.cos(a):.6f} {0.03 * np.sin(a):.6f} {z}"
                for z in (-0.02, 0.02) for a in np.arange(6) * np.pi / 3)

_XML = f"""
<mujoco>
  <asset><mesh name="hex" vertex="{_HEX}"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="box" pos="0.5 0 0.025">
      <freejoint/>
      <geom name="box" type="box" size="0.025 0.025 0.025"/>
      <geom name="box_hidden" type="sphere" size="0.2" pos="1 0 0" group="3"/>
    </body>
    <body name="ball" pos="0.4 0.2 0.03">
      <freejoint/>
      <geom name="ball" type="sphere" size="0.03" contype="0" conaffinity="0" group="1"/>
    </body>
    <body name="prism" pos="0.6 -0.2 0.02">
      <freejoint/>
      <geom name="prism" type="mesh" mesh="hex"/>
    </body>
    <body name="bin" pos="0.4 -0.1 0.01">
      <freejoint/>
      <geom name="bin_base" type="box" size="0.06 0.04 0.01"/>
      <body name="lid" pos="0 0.04 0.02">
        <joint name="lid_hinge" type="hinge" axis="1 0 0"/>
        <geom name="lid" type="box" size="0.06 0.04 0.005" pos="0 -0.04 0" quat="0.9 0.3 0.1 0.2"/>
      </body>
    </body>
    <body name="tool" pos="0.6 0.2 0.05">
      <freejoint/>
      <geom name="tool_capsule" type="capsule" size="0.01 0.04" pos="0 0 0.02"/>
      <geom name="tool_cylinder" type="cylinder" size="0.02 0.01" pos="0.05 0 0" euler="0 90 0"/>
      <geom name="tool_ellipsoid" type="ellipsoid" size="0.03 0.02 0.01" pos="-0.05 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""

_OBJECTS = {1: ["box"], 2: ["ball"], 3: ["prism"], 4: ["bin", "lid"], 5: ["tool"]}


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(_XML)


@pytest.fixture(scope="module")
def spec(model):
    return obs.CloudSpec.from_model(model, _OBJECTS, samples_per_object=_SAMPLES, seed=0)


def _poses(model, spec, seed, *, upright=False):
    """Tracked-body world poses after random free-joint rotations (identity if upright)."""
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(model)
    for j in range(model.njnt):
        a = model.jnt_qposadr[j]
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            d.qpos[a:a + 3] += rng.uniform(-0.05, 0.05, 3)
            q = np.array([1.0, 0, 0, 0]) if upright else rng.normal(size=4)
            d.qpos[a + 3:a + 7] = q / np.linalg.norm(q)
        else:
            d.qpos[a] = 0.0 if upright else rng.uniform(-1, 1)
    mujoco.mj_kinematics(model, d)
    pos, quat = obs.gather_poses(spec, d.xpos, d.xquat)
    return jnp.asarray(pos, jnp.float32), jnp.asarray(quat, jnp.float32)


def _to_body(p, pos, quat):
    """World points [N, 3] -> frame of the body with pose (pos [3], quat [4] w,x,y,z)."""
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, np.float64))
    return (np.asarray(p, np.float64) - np.asarray(pos, np.float64)) @ rot.reshape(3, 3)


def _geom_residual(model, g, x_body):
    """|distance-like| of body-frame points [N, 3] to the surface of geom g ([N], m)."""
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[g])
    x = (x_body - model.geom_pos[g]) @ rot.reshape(3, 3)
    s = model.geom_size[g]
    t = model.geom_type[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_BOX:  # on the surface: no coordinate beyond its half size, one at it
        return np.abs(np.max(np.abs(x) - s, axis=1))
    if t == G.mjGEOM_SPHERE:
        return np.abs(np.linalg.norm(x, axis=1) - s[0])
    if t == G.mjGEOM_CAPSULE:
        seg = np.stack([np.zeros(len(x)), np.zeros(len(x)), np.clip(x[:, 2], -s[1], s[1])], 1)
        return np.abs(np.linalg.norm(x - seg, axis=1) - s[0])
    if t == G.mjGEOM_CYLINDER:
        return np.abs(np.maximum(np.linalg.norm(x[:, :2], axis=1) - s[0], np.abs(x[:, 2]) - s[1]))
    if t == G.mjGEOM_ELLIPSOID:
        return np.abs(np.linalg.norm(x / s, axis=1) - 1.0) * s.min()
    assert t == G.mjGEOM_MESH
    k = model.geom_dataid[g]
    v = model.mesh_vert[model.mesh_vertadr[k]:model.mesh_vertadr[k] + model.mesh_vertnum[k]]
    f = model.mesh_face[model.mesh_faceadr[k]:model.mesh_faceadr[k] + model.mesh_facenum[k]]
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n *= np.sign(np.sum(n * (v[f[:, 0]] - v.mean(0)), axis=1))[:, None]  # convex: orient outward
    # A point on a convex hull: inside every face plane, on one of them.
    return np.abs(np.max(np.einsum("nfd,fd->nf", x[:, None, :] - v[f[:, 0]][None], n), axis=1))


def _visible_geoms(model, body):
    bid = model.body(body).id
    return [g for g in np.flatnonzero(model.geom_bodyid == bid) if model.geom_group[g] <= 2]


def _surface_residual(model, spec, pos, quat, points, ids):
    """For each world point [N, 3] of object ids [N], the smallest residual over that object's
    visible geoms, each tested in its own body's frame ([N], m)."""
    res = np.full(len(points), np.inf)
    for row, body in enumerate(spec.tracked_bodies):
        obj = next(k for k, names in _OBJECTS.items() if body in names)
        sel = np.asarray(ids) == obj
        if not sel.any():
            continue
        xb = _to_body(np.asarray(points)[sel], pos[row], quat[row])
        r = np.min([_geom_residual(model, g, xb) for g in _visible_geoms(model, body)], axis=0)
        res[sel] = np.minimum(res[sel], r)
    return res


_jit_observe = jax.jit(obs.observe, static_argnames=("num_points", "cameras"))
_jit_mask = jax.jit(obs.mask_objects, static_argnames="num_points")


def test_spec_shapes_and_ids(spec):
    """The spec holds K * samples_per_object samples with unit normals and only the given ids."""
    s = len(_OBJECTS) * _SAMPLES
    assert spec.num_samples == s and spec.num_objects == 5
    assert spec.tracked_bodies == ("box", "ball", "prism", "bin", "lid", "tool")
    assert spec.local_points.shape == (s, 3) and spec.local_points.dtype == np.float32
    assert spec.local_normals.shape == (s, 3) and spec.local_normals.dtype == np.float32
    assert spec.body_index.dtype == np.int32 and spec.object_id.dtype == np.int32
    np.testing.assert_allclose(np.linalg.norm(spec.local_normals, axis=1), 1.0, atol=1e-5)
    assert set(np.unique(spec.object_id)) == set(_OBJECTS)
    np.testing.assert_array_equal(np.bincount(spec.object_id)[1:], _SAMPLES)


def test_spec_samples_lie_on_visible_geoms_with_outward_normals(model, spec):
    """Every body-frame sample is on a visible geom of its body; its normal points outward."""
    for row, body in enumerate(spec.tracked_bodies):
        sel = spec.body_index == row
        p, n = spec.local_points[sel].astype(np.float64), spec.local_normals[sel]
        geoms = _visible_geoms(model, body)
        res = np.stack([_geom_residual(model, g, p) for g in geoms])
        assert res.min(0).max() < _TOLERANCE, body
        centre = model.geom_pos[np.asarray(geoms)[res.argmin(0)]]  # all geoms here are convex
        assert np.all(np.sum(n * (p - centre), axis=1) > 0), body


def test_spec_excludes_hidden_geoms_and_splits_by_area(model, spec):
    """Group-3 geoms get no samples; a two-body object's samples follow its geoms' areas."""
    box = spec.local_points[spec.object_id == 1]
    assert np.abs(box).max() <= 0.025 + 1e-6  # the hidden sphere sits 1 m away
    lid_rows = spec.body_index[spec.object_id == 4] == spec.tracked_bodies.index("lid")
    # base 0.12 x 0.08 x 0.02 m: area 2 (96 + 24 + 16) cm^2 = 272 cm^2; lid 0.12 x 0.08 x 0.01 m:
    # 2 (96 + 12 + 8) = 232 cm^2, so the lid gets 232 / 504 of 256 = 117.8 -> 118 samples.
    assert lid_rows.sum() == 118


def test_spec_is_deterministic_and_refuses_bad_input(model, spec):
    """The same seed gives the same spec; unknown bodies, id 0 and planes are refused by name."""
    again = obs.CloudSpec.from_model(model, _OBJECTS, samples_per_object=_SAMPLES, seed=0)
    np.testing.assert_array_equal(again.local_points, spec.local_points)
    with pytest.raises(ValueError, match="nobody"):
        obs.CloudSpec.from_model(model, {1: ["nobody"]})
    with pytest.raises(ValueError, match=">= 1"):
        obs.CloudSpec.from_model(model, {0: ["box"]})
    with pytest.raises(NotImplementedError, match="floor"):
        obs.CloudSpec.from_model(model, {1: ["world"]})


def test_observe_shapes_dtypes_and_ids(model, spec):
    """observe returns P float32 points, int32 ids from the given objects, bool valid."""
    pos, quat = _poses(model, spec, 1)
    c = _jit_observe(spec, pos, quat, jax.random.key(0), num_points=_P)
    assert c.points.shape == (_P, 3) and c.points.dtype == jnp.float32
    assert c.object_id.shape == (_P,) and c.object_id.dtype == jnp.int32
    assert c.valid.shape == (_P,) and c.valid.dtype == jnp.bool_
    assert bool(c.valid.all())  # plenty of visible samples for 128 points
    assert set(np.unique(c.object_id)) <= set(_OBJECTS)


def test_observed_points_lie_on_moved_geoms(model, spec):
    """Each cloud point is on the surface of a geom of its object after moving the bodies."""
    for seed in range(3):
        pos, quat = _poses(model, spec, seed)
        c = _jit_observe(spec, pos, quat, jax.random.key(seed), num_points=_P)
        res = _surface_residual(model, spec, np.asarray(pos), np.asarray(quat), c.points, c.object_id)
        assert res.max() < _TOLERANCE


def test_world_samples_move_with_the_body(model, spec):
    """Box samples in the world frame map back to the box surface: one axis at the half size."""
    pos, quat = _poses(model, spec, 7)
    p, n = obs.world_samples(spec, pos, quat)
    box = np.asarray(spec.object_id) == 1
    x = _to_body(np.asarray(p)[box], pos[0], quat[0])
    np.testing.assert_allclose(np.abs(x).max(axis=1), 0.025, atol=_TOLERANCE)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(n), axis=1), 1.0, atol=1e-5)


def test_culling_drops_faces_turned_from_every_camera(model, spec):
    """With one camera above an upright box, no bottom-face point survives, top-face points do."""
    pos, quat = _poses(model, spec, 0, upright=True)
    cam = ((0.5, 0.0, 2.0),)
    p, n = obs.world_samples(spec, pos, quat)
    keep = obs.facing_cameras(p, n, cam)
    assert bool(jnp.all(jnp.sum(n * (jnp.asarray(cam) - p), -1)[keep] > 0))
    c = _jit_observe(spec, pos, quat, jax.random.key(0), num_points=_P, cameras=cam)
    z = _to_body(np.asarray(c.points), pos[0], quat[0])[np.asarray(c.valid & (c.object_id == 1)), 2]
    assert z.size > 0 and np.all(z > -0.025 + _TOLERANCE)
    assert np.any(np.abs(z - 0.025) < _TOLERANCE)


def test_same_key_same_cloud_other_key_other_sample(model, spec):
    """The same key gives identical output; another key draws another sample."""
    pos, quat = _poses(model, spec, 2)
    a = _jit_observe(spec, pos, quat, jax.random.key(3), num_points=_P)
    b = _jit_observe(spec, pos, quat, jax.random.key(3), num_points=_P)
    o = _jit_observe(spec, pos, quat, jax.random.key(4), num_points=_P)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.points, o.points)


def test_points_are_drawn_without_replacement_and_padded(model, spec):
    """Valid slots are distinct samples; past the visible count slots repeat them, invalid, id 0."""
    pos, quat = _poses(model, spec, 5)
    p, n = obs.world_samples(spec, pos, quat)
    n_visible = int(obs.facing_cameras(p, n).sum())
    num = spec.num_samples + 64  # more slots than samples
    c = _jit_observe(spec, pos, quat, jax.random.key(1), num_points=num)
    assert int(c.valid.sum()) == n_visible
    assert np.all(np.asarray(c.valid)[:n_visible]) and not np.any(np.asarray(c.valid)[n_visible:])
    assert len(np.unique(np.asarray(c.points)[:n_visible], axis=0)) == n_visible
    np.testing.assert_array_equal(np.asarray(c.valid), np.asarray(c.object_id) > 0)
    slot = np.arange(n_visible, num)
    np.testing.assert_array_equal(c.points[n_visible:], c.points[slot % n_visible])


def test_mask_objects_keeps_only_relevant_ids(model, spec):
    """mask_objects keeps only the listed ids (0 = padding), all invalid when none is present."""
    pos, quat = _poses(model, spec, 3)
    c = _jit_observe(spec, pos, quat, jax.random.key(0), num_points=_P)
    mask = _jit_mask
    m = mask(c, jnp.array([1, 4, 0, 0], jnp.int32), jax.random.key(1), num_points=64)
    assert m.points.shape == (64, 3)
    ids = np.asarray(m.object_id)[np.asarray(m.valid)]
    assert set(np.unique(ids)) <= {1, 4}
    assert int(m.valid.sum()) == min(64, int(np.isin(np.asarray(c.object_id), [1, 4]).sum()))
    none = mask(c, jnp.array([9, 0], jnp.int32), jax.random.key(1), num_points=64)
    assert not bool(none.valid.any()) and not bool(none.object_id.any())
    # Masking off (every id, same count) is a reshuffle of the same points.
    off = mask(c, obs.all_object_ids(spec.num_objects), jax.random.key(2), num_points=_P)
    key = lambda cl: np.sort(np.asarray(cl.points).view([("", np.float32)] * 3).ravel())  # noqa: E731
    np.testing.assert_array_equal(key(off), key(c))


def test_object_centroids_are_masked_means(model, spec):
    """Centroid k is the mean of the valid points with id k; empty ids get 0 and count 0."""
    pos, quat = _poses(model, spec, 4)
    c = _jit_observe(spec, pos, quat, jax.random.key(0), num_points=_P)
    c = _jit_mask(c, jnp.array([2, 3], jnp.int32), jax.random.key(1), num_points=_P)
    cent, count = obs.object_centroids(c, spec.num_objects)
    assert cent.shape == (6, 3) and count.shape == (6,)
    ids, pts = np.asarray(c.object_id), np.asarray(c.points)
    for k in range(6):
        sel = np.asarray(c.valid) & (ids == k)
        assert count[k] == sel.sum()
        want = pts[sel].mean(0) if sel.any() else np.zeros(3)
        np.testing.assert_allclose(cent[k], want, atol=1e-6)
    assert count[0] == 0 and count[2] > 0 and count[3] > 0 and count[1] == 0


def test_observe_batch_equals_per_world_calls(model, spec):
    """observe_batch over 8 worlds equals 8 separate observe calls."""
    poses = [_poses(model, spec, s) for s in range(8)]
    pos = jnp.stack([p for p, _ in poses])
    quat = jnp.stack([q for _, q in poses])
    keys = jax.random.split(jax.random.key(0), 8)
    batch = jax.jit(obs.observe_batch, static_argnames="num_points")(spec, pos, quat, keys,
                                                                      num_points=_P)
    assert batch.points.shape == (8, _P, 3) and batch.object_id.shape == (8, _P)
    for w in range(8):
        one = _jit_observe(spec, pos[w], quat[w], keys[w], num_points=_P)
        np.testing.assert_allclose(batch.points[w], one.points, atol=1e-6)
        np.testing.assert_array_equal(batch.object_id[w], one.object_id)
        np.testing.assert_array_equal(batch.valid[w], one.valid)
