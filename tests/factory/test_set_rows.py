"""policy.rows.set_rows / carry.scatter_leaves: per-world rows of device-side leaves replaced in place."""

import jax.numpy as jnp
import numpy as np

from radar_mjx.carry import scatter_leaves
from radar_mjx.policy.rows import set_rows


def test_set_rows_replaces_exactly_the_given_rows():
    a = jnp.zeros((7, 2, 3), jnp.float32)
    rows = {5: np.full((2, 3), 5.0), 1: np.full((2, 3), 1.0), 2: np.full((2, 3), 2.0)}
    out = np.asarray(set_rows(a, rows))           # 3 rows, padded to 4 with a repeat of the first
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
    """3 rows (padded to 4 with a repeat of the first) land where idx says in every named leaf, cast to
    its dtype; other rows and unnamed leaves keep theirs."""
    leaves = {"a": jnp.arange(6, dtype=jnp.int32) * 10, "b": jnp.zeros((6, 2), bool), "c": jnp.ones(6)}
    out = scatter_leaves(leaves, np.array([4, 0, 2]), {"a": np.array([7, 8, 9], np.int64),
                                                       "b": np.array([[1, 0], [0, 1], [1, 1]])})
    assert sorted(out) == ["a", "b"]
    a, b = np.asarray(out["a"]), np.asarray(out["b"])
    assert a.dtype == np.int32 and a.tolist() == [8, 10, 9, 30, 7, 50]
    assert b.dtype == bool and b.tolist() == [[False, True], [False, False], [True, True], [False, False],
                                              [True, False], [False, False]]


def test_scatter_leaves_takes_device_values_as_they_are():
    """Values already on the device (a pose computed there) are scattered without a trip to the host."""
    leaves = {"pose": jnp.zeros((5, 2, 2))}
    vals = jnp.arange(8.0).reshape(2, 2, 2)
    out = np.asarray(scatter_leaves(leaves, np.array([3, 1]), {"pose": vals})["pose"])
    np.testing.assert_array_equal(out[3], [[0, 1], [2, 3]])
    np.testing.assert_array_equal(out[1], [[4, 5], [6, 7]])
    assert not out[[0, 2, 4]].any()
