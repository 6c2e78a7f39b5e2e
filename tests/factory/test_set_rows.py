"""policy.rows.set_rows / carry.scatter_leaves / carry.copy_rows (envs.rows.scatter_rows): per-world rows of device-side leaves replaced."""

import jax.numpy as jnp
import numpy as np

from radar_mjx import carry as carry_lib
from radar_mjx.carry import scatter_leaves
from radar_mjx.envs.rows import write_batches, write_rows
from radar_mjx.policy.rows import set_rows


def test_set_rows_replaces_exactly_the_given_rows():
    a = jnp.zeros((7, 2, 3), jnp.float32)
    rows = {5: np.full((2, 3), 5.0), 1: np.full((2, 3), 1.0), 2: np.full((2, 3), 2.0)}
    out = np.asarray(set_rows(a, rows))           # 3 rows, padded to 7 with dropped entries
    assert out.dtype == np.float32
    for w in range(7):
        np.testing.assert_array_equal(out[w], np.full((2, 3), float(w) if w in rows else 0.0))


def test_set_rows_casts_to_the_array_dtype():
    a = jnp.zeros((3, 4), bool)
    out = np.asarray(set_rows(a, {0: np.array([1, 0, 1, 0])}))
    assert out.dtype == bool and out[0].tolist() == [True, False, True, False] and not out[1:].any()


def test_set_rows_sets_every_leaf_of_a_pytree():
    tree = {"p": jnp.zeros((4, 2)), "ok": jnp.zeros((4,), bool)}
    out = set_rows(tree, {3: {"p": np.array([1.0, 2.0]), "ok": True}})
    assert np.asarray(out["p"])[3].tolist() == [1.0, 2.0] and np.asarray(out["ok"]).tolist() == [False] * 3 + [True]
    assert not np.asarray(out["p"])[:3].any()


def test_scatter_leaves_sets_only_the_given_rows_in_each_leaf_dtype():
    """3 rows (padded to the write batch with dropped entries) land where idx says in every named leaf, cast to
    its dtype; other rows and unnamed leaves keep theirs."""
    leaves = {"a": jnp.arange(6, dtype=jnp.int32) * 10, "b": jnp.zeros((6, 2), bool), "c": jnp.ones(6)}
    out = scatter_leaves(leaves, np.array([4, 0, 2]), {"a": np.array([7, 8, 9], np.int64),
                                                       "b": np.array([[1, 0], [0, 1], [1, 1]])})
    assert sorted(out) == ["a", "b"]
    a, b = np.asarray(out["a"]), np.asarray(out["b"])
    assert a.dtype == np.int32 and a.tolist() == [8, 10, 9, 30, 7, 50]
    assert b.dtype == bool and b.tolist() == [[False, True], [False, False], [True, True], [False, False],
                                              [True, False], [False, False]]


def test_copy_leaves_takes_the_named_rows_of_device_sources():
    """Values computed on the device for every world (a pose) land in the named rows only, cast to the
    leaf's dtype, without a trip to the host."""
    leaves = {"pose": jnp.zeros((5, 2, 2)), "n": jnp.zeros(5, jnp.int32)}
    src = {"pose": jnp.arange(20.0).reshape(5, 2, 2), "n": jnp.arange(5.0) + 0.5}
    out = carry_lib.copy_leaves(leaves, np.array([3, 1]), src)
    pose, n = np.asarray(out["pose"]), np.asarray(out["n"])
    np.testing.assert_array_equal(pose[[3, 1]], np.asarray(src["pose"])[[3, 1]])
    assert not pose[[0, 2, 4]].any()
    assert n.dtype == np.int32 and n.tolist() == [0, 1, 0, 3, 0]


def test_write_batches_have_one_shape_whatever_the_count():
    """Any number of rows is written in batches of write_rows(W) entries padded with W (dropped), so a
    run compiles each write once: 1, 5 and 64 rows of 64 worlds are one batch of 64; 300 of 4,096 worlds
    are two of 256."""
    for n, w in ((1, 64), (5, 64), (64, 64), (300, 4096)):
        idx = np.arange(n) * (w // max(n, 1))
        got = list(write_batches(idx, w))
        r = write_rows(w)
        assert all(len(dst) == r for _, dst in got) and len(got) == -(-n // r)
        flat = np.concatenate([dst for _, dst in got])
        assert flat[:n].tolist() == idx.tolist() and (flat[n:] == w).all()
