"""Checkpoints and shipped weights that travel: every file under the limit ON DISK (npz overhead
counted), bfloat16 weights split into parts when needed, and the IP-S weights in one < 16 MiB file."""

import jax
import numpy as np
import pytest

from radar_mjx.policy import checkpoint, config, model


def _many_small_arrays(n=3000, size=85):
    rng = np.random.default_rng(0)
    return {f"layer{i}": {"w": rng.normal(size=size).astype(np.float32)} for i in range(n)}


def test_checkpoint_shards_fit_on_disk(tmp_path):
    """3000 arrays of 340 bytes (1.02 MB of data, ~0.7 MB of npz headers) under a 1 MiB limit:
    every written shard is <= 1 MiB on disk (counting array bytes alone overran by ~60 %), and the
    tree comes back exactly."""
    tree = _many_small_arrays()
    lim = 2 ** 20
    ck = checkpoint.save(tmp_path, tree, step=1, max_shard_bytes=lim)
    sizes = {k: v for k, v in checkpoint.files_size(ck).items() if k.endswith(".npz")}
    assert len(sizes) >= 2 and max(sizes.values()) <= lim, sizes
    back, step, _ = checkpoint.load(ck)
    assert step == 1
    for k in tree:
        np.testing.assert_array_equal(back[k]["w"], tree[k]["w"])


def test_bf16_weights_split_into_parts_under_the_limit(tmp_path):
    """Weights larger than one file are written as parts, each <= the limit, and load back
    (to bfloat16 precision)."""
    rng = np.random.default_rng(1)
    params = {"encoder": {"w": rng.normal(size=(300, 1000)).astype(np.float32)},
              "policy": {"a": rng.normal(size=(500, 1000)).astype(np.float32), "b": np.ones(7, np.float32)}}
    lim = 512 * 1024                      # 1.6 MB of bf16 data -> at least 4 files
    path = checkpoint.save_weights(tmp_path / "w.npz", params, config.tiny(), {"step": 3}, dtype="bfloat16",
                                   max_file_bytes=lim)
    files = checkpoint.weight_files(path)
    assert len(files) >= 4 and all(f.stat().st_size <= lim for f in files)
    back, cfg_d, meta = checkpoint.load_weights(path)
    assert meta == {"step": 3} and cfg_d["hidden"] == config.tiny().hidden
    np.testing.assert_allclose(back["policy"]["a"], params["policy"]["a"], rtol=1e-2, atol=1e-2)
    np.testing.assert_array_equal(back["policy"]["b"], params["policy"]["b"])


@pytest.mark.slow
def test_ip_s_bf16_weights_ship_in_one_small_file(tmp_path):
    """The default IP-S model's bfloat16 weights: every file < 16 MiB, all files <= 40 MB."""
    cfg = config.IPConfig()
    params = model.init(jax.random.PRNGKey(0), cfg)
    path = checkpoint.save_weights(tmp_path / "ip_s.npz", params, cfg, dtype="bfloat16")
    sizes = [f.stat().st_size for f in checkpoint.weight_files(path)]
    assert max(sizes) < 16 * 2 ** 20 and sum(sizes) <= 40e6, sizes
