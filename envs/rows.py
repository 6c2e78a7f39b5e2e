"""Per-world rows of world-axis arrays [W, ...]: index compaction and fixed-shape host writes.

The factory core, the executors and the episode buffer all touch a few worlds' rows of arrays
that carry a leading world axis. `first_matches` compacts a mask into an index list (prefix sums,
no sort); `scatter_rows` writes host values into a few rows of device arrays in batches of a fixed
size (`write_batches`), so each call site compiles one shape for the whole run, whatever the
number of worlds an event names. This module sits at the bottom of the import graph (envs imports
none of the others), so every layer can share these helpers.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def first_matches(m, n):
    """Indices [n] (n <= N) of the True entries of m [N] in order, then the False ones in order: the
    first n of `argsort(~m, stable=True)`, by prefix sums (an O(N) scatter; XLA's CPU sort of 512 entries
    per world cost 6 ms a tick at 64 worlds)."""
    N = m.shape[0]
    n_true = jnp.sum(m)
    pos = jnp.where(m, jnp.cumsum(m) - 1, n_true + jnp.cumsum(~m) - 1)
    return jnp.zeros(n, jnp.int32).at[pos].set(jnp.arange(N, dtype=jnp.int32), mode="drop")


def write_rows(num_worlds: int) -> int:
    """Rows per host write batch (`write_batches`) for W worlds: W up to 64, then W / 16 (few calls on a GPU)."""
    return max(1, min(num_worlds, max(64, num_worlds // 16)))


def write_batches(idx, num_worlds: int):
    """World indices idx [n] in batches of exactly R = write_rows(W) entries: yields (positions, dst) with
    positions a slice of idx and dst int32 [R] its worlds, padded with W (out of range: a
    ``mode="drop"`` scatter writes nothing there, a gather reads the last world and its value is dropped).

    Every host-side write of a few worlds' rows goes through these: one compiled shape per call site for
    the whole run, whatever the number of worlds an event names. (Padding to powers of two compiled log2(W)
    shapes per site, each compiled when first met inside the loop.)"""
    idx = np.asarray(idx)
    r = write_rows(num_worlds)
    for start in range(0, len(idx), r):
        part = idx[start:start + r]
        dst = np.full(r, num_worlds, np.int32)
        dst[:len(part)] = part
        yield slice(start, start + len(part)), dst


def pad_rows(vals: np.ndarray, n: int) -> np.ndarray:
    """vals [k, ...] (k >= 1) padded to n rows with repeats of its first (the rows a dropped index would write)."""
    return np.concatenate([vals, np.repeat(vals[:1], n - len(vals), 0)]) if n > len(vals) else vals


@jax.jit
def _scatter(leaves: list, dst: jax.Array, vals: list) -> list:
    return [a.at[dst].set(v, mode="drop") for a, v in zip(leaves, vals)]


def scatter_rows(tree: Any, idx, vals: Any) -> Any:
    """tree (a pytree of [W, ...] leaves) with rows idx [n] of each leaf set to the matching leaf of
    vals (the same structure, [n, ...] numpy, cast to the leaf's dtype), updated on the device: one
    jitted scatter per `write_batches` batch, so only the new rows travel."""
    idx = np.asarray(idx)
    leaves, treedef = jax.tree.flatten(tree)
    if not len(idx) or not leaves:
        return tree
    vals = [np.asarray(v, a.dtype) for a, v in zip(leaves, treedef.flatten_up_to(vals))]
    for pos, dst in write_batches(idx, leaves[0].shape[0]):
        leaves = _scatter(leaves, jnp.asarray(dst), [pad_rows(v[pos], len(dst)) for v in vals])
    return jax.tree.unflatten(treedef, leaves)
