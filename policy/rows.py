"""Per-world work done only for the worlds that need it, inside a jitted batch of W worlds.

Executors keep per-world state [W, ...] and some of their steps are costly and rare: a subtask's
begin (cloud registration of the demo to the scene), a re-estimation at a waypoint, re-encoding a
demo context. Under `vmap` + `where` such a step costs W worlds whenever any one world needs it,
which in a desynchronised factory is nearly every tick. `update_rows` gathers the worlds that need
it, `rows` at a time (a `lax.while_loop`: shapes stay fixed, one compile), runs the step on those
only and scatters the results back; a tick where none needs it does no work. `first_matches`
is the index compaction this (and the executors' cloud selection) is built on; `set_rows` scatters
a few worlds' rows from the host.
"""

from __future__ import annotations

from typing import Any, Callable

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


def default_rows(num_worlds: int) -> int:
    """Rows per gathered batch: 8 for small W, W / 32 for large W (few loop trips on a GPU)."""
    return max(1, min(num_worlds, max(8, num_worlds // 32)))


def update_rows(fn: Callable[..., Any], mask: jax.Array, inputs: tuple, current: Any, *,
                rows: int | None = None) -> Any:
    """`current` (a pytree of [W, ...] leaves) with row w replaced by fn(*inputs[w]) where mask [W].

    inputs: a tuple of pytrees of [W, ...] leaves, fn's arguments for one world; fn returns a pytree
    shaped like one row of `current`. Rows without mask are `current`'s bit for bit. Work is
    proportional to the number of masked worlds (ceil(n / rows) calls of vmap(fn) over `rows`
    gathered worlds), in world order. Pure and jittable."""
    W = mask.shape[0]
    rows = default_rows(W) if rows is None else max(1, min(int(rows), W))
    order = first_matches(mask, W)                   # masked worlds first, in world order
    n = jnp.sum(mask)

    def body(carry):
        i, cur = carry
        slot = i * rows + jnp.arange(rows)
        live = slot < n
        idx = order[jnp.clip(slot, 0, W - 1)]
        new = jax.vmap(fn)(*jax.tree.map(lambda x: x[idx], inputs))
        # Slots past n are dropped (index W is out of range), so no world is written twice.
        dst = jnp.where(live, idx, W)
        return i + 1, jax.tree.map(lambda a, b: a.at[dst].set(b.astype(a.dtype), mode="drop"), cur, new)

    _, out = jax.lax.while_loop(lambda c: c[0] * rows < n, body, (jnp.asarray(0), current))
    return out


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
def _set_leaves(leaves: list, dst: jax.Array, vals: list) -> list:
    return [a.at[dst].set(v, mode="drop") for a, v in zip(leaves, vals)]


def set_rows(tree: Any, rows: dict[int, Any]) -> Any:
    """tree (a pytree of [W, ...] leaves) with row w replaced by rows[w] (one world's pytree of the
    same structure, numpy or JAX leaves, cast to the leaf's dtype) for every w in rows, updated on the device.

    Only the new rows travel: the per-world demo context is ~50 KB a world (200 MB at 4,096
    worlds), too much to copy to the host and back whenever a few worlds begin a subtask. One jitted
    scatter per `write_batches` batch (one compiled shape per run)."""
    worlds = np.fromiter(rows, dtype=np.int64, count=len(rows))
    leaves, treedef = jax.tree.flatten(tree)
    if not len(worlds):
        return tree
    w = leaves[0].shape[0]
    for pos, dst in write_batches(worlds, w):
        per_row = [jax.tree.leaves(rows[int(x)]) for x in worlds[pos]]
        vals = [pad_rows(np.stack([np.asarray(r[i]) for r in per_row]).astype(a.dtype), len(dst))
                for i, a in enumerate(leaves)]
        leaves = _set_leaves(leaves, jnp.asarray(dst), vals)
    return jax.tree.unflatten(treedef, leaves)
