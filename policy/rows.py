"""Per-world work done only for the worlds that need it, inside a jitted batch of W worlds.

Executors keep per-world state [W, ...] and some of their steps are costly and rare: a subtask's
begin (cloud registration of the demo to the scene), a re-estimation at a waypoint, re-encoding a
demo context. Under `vmap` + `where` such a step costs W worlds whenever any one world needs it,
which in a desynchronised factory is nearly every tick. `update_rows` gathers the worlds that need
it, `rows` at a time (a `lax.while_loop`: shapes stay fixed, one compile), runs the step on those
only and scatters the results back; a tick where none needs it does no work. It is built on
`envs.rows.first_matches` (index compaction); `set_rows` scatters a few worlds' rows of an
executor's state from the host (envs.rows.scatter_rows).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs.rows import first_matches, scatter_rows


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


def set_rows(tree: Any, rows: dict[int, Any]) -> Any:
    """tree (a pytree of [W, ...] leaves) with row w replaced by rows[w] (one world's pytree of the
    same structure, numpy or JAX leaves, cast to the leaf's dtype) for every w in rows, updated on the device.

    Only the new rows travel: the per-world demo context is ~50 KB a world (200 MB at 4,096
    worlds), too much to copy to the host and back whenever a few worlds begin a subtask
    (envs.rows.scatter_rows: one compiled shape per run)."""
    worlds = np.fromiter(rows, dtype=np.int64, count=len(rows))
    if not len(worlds):
        return tree
    per_row = [jax.tree.leaves(rows[int(x)]) for x in worlds]
    leaves, treedef = jax.tree.flatten(tree)
    vals = [np.stack([np.asarray(r[i]) for r in per_row]) for i in range(len(leaves))]
    return scatter_rows(tree, worlds, jax.tree.unflatten(treedef, vals))
