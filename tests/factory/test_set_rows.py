"""factory.set_rows: per-world rows of the device-side executor context replaced in place."""

import jax.numpy as jnp
import numpy as np

from radar_mjx.carry import set_rows


def test_set_rows_replaces_exactly_the_given_rows():
    a = jnp.zeros((7, 2, 3), jnp.float32)
    rows = {5: {"x": np.full((2, 3), 5.0)}, 1: {"x": np.full((2, 3), 1.0)}, 2: {"x": np.full((2, 3), 2.0)}}
    out = np.asarray(set_rows(a, rows, "x"))      # 3 rows, padded to 4 with a repeat of the first
    assert out.dtype == np.float32
    for w in range(7):
        np.testing.assert_array_equal(out[w], np.full((2, 3), float(w) if w in rows else 0.0))


def test_set_rows_casts_to_the_array_dtype():
    a = jnp.zeros((3, 4), bool)
    out = np.asarray(set_rows(a, {0: {"ok": np.array([1, 0, 1, 0])}}, "ok"))
    assert out.dtype == bool and out[0].tolist() == [True, False, True, False] and not out[1:].any()
