"""Shape descriptor: fixed length, invariant to pose in the table plane, scale-aware, and it ranks shapes."""

import importlib.util
import os

import numpy as np
import pytest
import trimesh

from radar_mjx.envs import objects, shape_descriptor as sd

_EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "objects", "make_examples.py")


def _examples():
    spec = importlib.util.spec_from_file_location("make_examples", _EXAMPLES)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _shapes():
    ex = _examples()
    v, f = objects.cup_mesh()
    return {"cube": trimesh.creation.box((0.05, 0.05, 0.05)), "cup": trimesh.Trimesh(v, f),
            "mug": ex.mug(), "bowl": ex.bowl()}


def _desc(mesh, seed=0, normals=True):
    pts, face = trimesh.sample.sample_surface(mesh, 2048, seed=seed)
    return sd.descriptor(pts, mesh.face_normals[face] if normals else None)


@pytest.fixture(scope="module")
def shapes():
    return _shapes()


def test_descriptor_has_fixed_length_for_any_point_count():
    """Any number of points (>= 8) gives a vector of DIM finite values; the blocks tile it."""
    rng = np.random.default_rng(0)
    for n in (8, 500, 5000):
        d = sd.descriptor(rng.normal(size=(n, 3)) * 0.05)
        assert d.shape == (sd.DIM,) and np.isfinite(d).all()
    assert sum(s.stop - s.start for s in sd.BLOCKS.values()) == sd.DIM


def test_mug_is_nearer_the_cup_than_the_cube(shapes):
    """The retrieval ranking the issue asks for: mug -> cup before cube."""
    d = {k: _desc(m) for k, m in shapes.items()}
    assert sd.distance(d["mug"], d["cup"]) < sd.distance(d["mug"], d["cube"])


def test_cube_cup_and_bowl_are_separated(shapes):
    """Different shapes are far apart compared with the same shape resampled with another seed."""
    names = ("cube", "cup", "bowl")
    d0 = {k: _desc(shapes[k], 0) for k in names}
    d1 = {k: _desc(shapes[k], 1) for k in names}
    same = max(sd.distance(d0[k], d1[k]) for k in names)
    apart = min(sd.distance(d0[a], d1[b]) for a in names for b in names if a != b)
    assert apart > 5 * same, (apart, same)


def test_descriptor_ignores_yaw_and_position_on_the_table(shapes):
    """Turning the mug about z and sliding it in xy changes the descriptor less than resampling does."""
    m = shapes["mug"]
    pts, face = trimesh.sample.sample_surface(m, 2048, seed=0)
    nrm = m.face_normals[face]
    R = trimesh.transformations.rotation_matrix(0.9, [0, 0, 1])[:3, :3]
    moved = sd.descriptor(pts @ R.T + [0.3, -0.2, 0.0], nrm @ R.T)
    assert sd.distance(sd.descriptor(pts, nrm), moved) < 0.5 * sd.distance(_desc(m, 0), _desc(m, 1)) + 0.02


def test_descriptor_is_scale_aware(shapes):
    """A 10 cm cube is not a 5 cm cube: the size block tells them apart."""
    small = _desc(shapes["cube"])
    big = _desc(trimesh.creation.box((0.1, 0.1, 0.1)))
    assert sd.distance(small, big) > 10 * sd.distance(small, _desc(shapes["cube"], 1))
    np.testing.assert_allclose(big[sd.BLOCKS["size"]] - small[sd.BLOCKS["size"]], np.log(2), atol=0.02)


def test_estimated_normals_stay_near_the_true_ones(shapes):
    """Without normals the descriptor of the mug stays closer to its own than to the cup's."""
    m = shapes["mug"]
    est, true = _desc(m, normals=False), _desc(m)
    assert sd.distance(est, true) < 0.5 * sd.distance(true, _desc(shapes["cup"]))


def test_bad_inputs_are_refused():
    """Too few points, wrong shapes, wrong descriptor lengths raise ValueError."""
    with pytest.raises(ValueError, match="8 finite points"):
        sd.descriptor(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="normals"):
        sd.descriptor(np.random.default_rng(0).normal(size=(20, 3)), np.zeros((19, 3)))
    with pytest.raises(ValueError, match="shape"):
        sd.distance(np.zeros(3), np.zeros(sd.DIM))
