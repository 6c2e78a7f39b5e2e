"""Contract tests for policy/demos.py: re-spacing and sampling real demos into training records."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from radar_mjx.policy import demo_sources, demos


def _line_demo_set(tiny_cfg, D=3, Tn=40):
    """D straight 1 cm/step demos of one task, grip closing half-way, a fixed 'object' cloud."""
    P = tiny_cfg.n_points
    rng = np.random.default_rng(0)
    poses = np.tile(np.eye(4, dtype=np.float32), (D, Tn, 1, 1))
    poses[:, :, 0, 3] = 0.3 + 0.01 * np.arange(Tn)
    poses[:, :, 2, 3] = 0.2
    grips = np.where(np.arange(Tn) < Tn // 2, 1.0, -1.0).astype(np.float32)[None].repeat(D, 0)
    pts = rng.uniform(0.4, 0.5, (D, 1, P, 3)).astype(np.float32).repeat(Tn, 1)
    return {"points": pts, "valid": np.ones((D, Tn, P), bool), "poses": poses, "grips": grips,
            "length": np.array([Tn, Tn - 5, Tn], np.int32), "task": np.zeros(D, np.int32)}


def test_respace_keeps_steps_within_one_spacing():
    """A 2 mm/step recording is thinned to <= 1 cm steps, keeping the grip change and the end."""
    n = 101
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = 0.002 * np.arange(n)
    grips = np.where(np.arange(n) < 50, 1.0, -1.0)
    idx = demos.respace_indices(poses, grips)
    steps = np.diff(poses[idx, 0, 3])
    assert idx[0] == 0 and idx[-1] == n - 1 and {49, 50} <= set(idx.tolist())
    assert np.all(steps <= 0.01 + 1e-9) and np.median(steps) > 0.009


@pytest.mark.slow
def test_sample_batch_layout_and_targets(tiny_cfg):
    """Real-demo records have the pseudo layout; targets are T_t^-1 T_t+j clipped at the demo end."""
    real = demos.to_device(_line_demo_set(tiny_cfg))
    b = jax.jit(lambda k: demos.sample_batch(k, real, 2, tiny_cfg, samples_per_task=2, p_recover=0.0,
                                             p_flip=0.0))(jax.random.PRNGKey(0))
    N, L, P, T = tiny_cfg.n_demos, tiny_cfg.n_waypoints, tiny_cfg.n_points, tiny_cfg.horizon
    assert b["demo"]["points"].shape == (2, N, L, P, 3) and b["cur"]["points"].shape == (2, 2, P, 3)
    assert b["T_gt"].shape == (2, 2, T, 4, 4) and bool(jnp.all(b["demo"]["mask"]))
    dx = np.asarray(b["T_gt"][..., 0, 3])  # straight line along x: j cm until the end of the demo
    assert np.all(dx >= -1e-6) and np.all(dx <= 0.01 * np.arange(1, T + 1) + 1e-6)
    assert np.all(np.diff(dx, axis=-1) >= -1e-6)
    np.testing.assert_allclose(b["T_gt"][..., :3, :3], np.broadcast_to(np.eye(3), b["T_gt"].shape[:-2] + (3, 3)),
                               atol=1e-6)


def test_library_episodes_become_a_demo_set_training_can_sample(tiny_cfg, tmp_path):
    """The shipped library -> demo set: re-spaced steps, only the relevant objects' points, demos
    grouped by skill and object kinds; saved and loaded back identically; sampled with the same
    layout as pseudo-demos; a t_max too short for a demo is refused, not cut."""
    from radar_mjx.datasets.library import Library
    from radar_mjx.policy import context

    lib = Library.load()
    infos = lib.list()[:3]
    eps = [lib.episode(d.id) for d in infos]
    with pytest.raises(ValueError, match="t_max"):       # never cut mid-motion
        demos.from_episodes(eps, tiny_cfg, t_max=40)
    ds = demos.from_episodes(eps, tiny_cfg, t_max=256)
    D, P = len(eps), tiny_cfg.n_points
    assert ds["points"].shape == (D, 256, P, 3) and ds["valid"].shape == (D, 256, P)
    assert np.all(ds["length"] > 40) and np.all(ds["length"] <= 256)
    for d, ep in enumerate(eps):
        n = int(ds["length"][d])
        np.testing.assert_allclose(ds["poses"][d, 0], ep.ee_pose[0], atol=1e-6)
        assert ds["valid"][d, :n].any(1).all()                    # every kept step sees its objects
        g = ds["grips"][d, :n]
        assert np.all(np.abs(g) <= 1.0) and g.max() == 1.0 and g.min() < 0   # open and (maybe partly) closed
        assert demos.step_sizes(ds["poses"][d, :n].astype(np.float64)).max() <= 1.0 + 1e-4
        assert set(context.relevant_ids(ep)) <= {o["id"] for o in ep.meta["objects"]}
    same = [(tuple(e.meta["skills"]), tuple(context.relevant_ids(e))) for e in eps]
    for i in range(D):
        for j in range(D):
            if same[i] == same[j]:
                assert ds["task"][i] == ds["task"][j]
    demos.save(tmp_path / "set.npz", ds)
    back = demos.load(tmp_path / "set.npz")
    np.testing.assert_array_equal(back["valid"], ds["valid"])
    np.testing.assert_allclose(back["points"], ds["points"].astype(np.float32))
    real = demos.to_device(demo_sources.load_source(tmp_path / "set.npz", tiny_cfg))
    b = jax.jit(lambda k: demos.sample_batch(k, real, 2, tiny_cfg, samples_per_task=2, p_recover=0.0,
                                             p_flip=0.0))(jax.random.PRNGKey(0))
    assert np.isfinite(np.asarray(b["T_gt"])).all() and b["cur"]["points"].shape == (2, 2, P, 3)


@pytest.mark.slow
def test_compact_task_data_pads_to_the_model_and_mixes_with_pseudo_batches(tiny_cfg, tiny_batch, tiny_params,
                                                                           tmp_path):
    """A demo set stored with fewer cloud points (compact task data) loads padded to the model's
    P with invalid slots, and its records concatenate with a pseudo batch into one finite loss."""
    from radar_mjx.policy import train_steps

    ds = _line_demo_set(tiny_cfg)
    small = dict(ds, points=ds["points"][:, :, :24], valid=ds["valid"][:, :, :24])
    demos.save(tmp_path / "td.npz", small)
    real_np = demo_sources.load_source(tmp_path / "td.npz", tiny_cfg)
    P = tiny_cfg.n_points
    assert real_np["points"].shape[2] == P and real_np["valid"][:, :, 24:].sum() == 0
    assert real_np["valid"][:, :, :24].all()
    real = demos.to_device(real_np)
    rb = demos.sample_batch(jax.random.PRNGKey(0), real, 2, tiny_cfg, samples_per_task=2)
    _, pb = tiny_batch
    pb = train_steps.strip_batch(pb)
    mixed = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), pb, rb)
    loss, aux = jax.jit(lambda b: train_steps.policy_loss(tiny_params["policy"], tiny_params["encoder"], b,
                                                    jax.random.PRNGKey(1), tiny_cfg))(mixed)
    assert np.isfinite(float(loss)) and mixed["ok"].shape == (4,)
