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


def pad_pow2(idx) -> np.ndarray:
    """idx [n] (n >= 1) padded to the next power of two with repeats of its first entry, int32: a jitted
    gather or scatter over it compiles for log2 of the sizes it meets, not once per count (a repeated
    entry reads, or writes, the same row)."""
    idx = np.asarray(idx)
    n = 1 << (len(idx) - 1).bit_length()
    return np.concatenate([idx, np.full(n - len(idx), idx[0], idx.dtype)]).astype(np.int32)


def set_rows(tree: Any, rows: dict[int, Any]) -> Any:
    """tree (a pytree of [W, ...] leaves) with row w replaced by rows[w] (one world's pytree of the
    same structure, numpy or JAX leaves) for every w in rows, updated on the device.

    Only the new rows travel: the per-world demo context is ~50 KB a world (200 MB at 4,096
    worlds), too much to copy to the host and back whenever a few worlds begin a subtask. The
    row count is padded to a power of two (repeating the first row) so that a run compiles at most
    log2(W) scatter shapes."""
    pad = pad_pow2(np.fromiter(rows, dtype=np.int32, count=len(rows)))
    leaves, treedef = jax.tree.flatten(tree)
    per_row = [jax.tree.leaves(rows[int(w)]) for w in pad]
    out = [a.at[jnp.asarray(pad)].set(jnp.asarray(np.stack([np.asarray(r[i]) for r in per_row]).astype(a.dtype)))
           for i, a in enumerate(leaves)]
    return jax.tree.unflatten(treedef, out)
