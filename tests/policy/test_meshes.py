"""Contract tests for policy/meshes.py: bank layout, object frame, exact convex occupancy."""

import numpy as np
import trimesh

from radar_mjx.policy import meshes


def test_bank_layout_and_object_frame(tiny_bank_np):
    """Surface samples with unit normals, bottom at z = 0, xy-centred; some queries inside."""
    b = tiny_bank_np
    assert b["points"].shape == (12, 128, 3) and b["normals"].shape == (12, 128, 3)
    assert b["queries"].shape == (12, 128, 3) and b["occ"].dtype == bool
    np.testing.assert_allclose(np.linalg.norm(b["normals"], axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(b["points"][..., 2].min(1), 0.0, atol=2e-3)
    assert np.all(b["extents"] > 0.005)
    for k, e in zip(b["kind"], b["extents"]):   # small parts <= 15 cm; the scenes' fixtures at their sizes
        lo, hi = meshes.SIZES.get(meshes.KINDS[k], (0.0, 0.15))
        assert lo - 1e-6 <= e.max() <= hi + 1e-6, (meshes.KINDS[k], e)
    frac = b["occ"].mean(1)
    assert np.all(frac > 0.02) and np.all(frac < 0.9)
    assert set(b["kind"].tolist()) == set(range(min(len(b["kind"]), len(meshes.KINDS))))


def test_hollow_fixtures_are_open_topped_at_scene_sizes():
    """Containers, trays and hinge boxes are hollow (the centre just above the floor is outside)
    and sized like the scenes' 24 cm container, 35 cm tray and 20 cm box."""
    b = meshes.build(n_meshes=len(meshes.KINDS), n_surface=256, n_queries=64, seed=3)
    for name in ("container", "tray", "hingebox"):
        i = meshes.KINDS.index(name)
        e = b["extents"][i]
        lo, hi = meshes.SIZES[name]
        assert lo <= e.max() <= hi
        parts = meshes._normalise(meshes._parts(np.random.default_rng(0), name), max_size=e.max(), exact=True)
        inner = np.array([[0.0, 0.0, 0.6 * e[2]]])
        assert not meshes._inside(parts, inner)[0], name       # the middle of the cavity is empty
        assert meshes._inside(parts, np.array([[0.0, 0.0, 0.002]]))[0], name   # the floor is solid


def test_convex_inside_test_matches_a_box():
    """_inside on a 4 x 6 x 8 cm box agrees with the analytic test."""
    box = trimesh.creation.box(extents=[0.04, 0.06, 0.08])
    x = np.random.default_rng(0).uniform(-0.06, 0.06, (2000, 3))
    truth = np.all(np.abs(x) <= np.array([0.02, 0.03, 0.04]), axis=1)
    np.testing.assert_array_equal(meshes._inside([box], x), truth)


def test_save_load_round_trip(tmp_path, tiny_bank_np):
    """save() writes float16 geometry; load() returns float32 within half precision."""
    meshes.save(tmp_path / "b.npz", tiny_bank_np)
    back = meshes.load(tmp_path / "b.npz")
    assert back["points"].dtype == np.float32
    np.testing.assert_allclose(back["points"], tiny_bank_np["points"], atol=1e-4)
    np.testing.assert_array_equal(back["occ"], tiny_bank_np["occ"])
