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
    assert np.all(b["extents"] <= 0.15 + 1e-6) and np.all(b["extents"] > 0.005)
    frac = b["occ"].mean(1)
    assert np.all(frac > 0.02) and np.all(frac < 0.9)
    assert set(b["kind"].tolist()) == set(range(len(meshes.KINDS)))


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
