"""Per-world episode buffers: the last C ticks of every world's records, kept where the tick makes them.

A task group's tick writes its records into slot `chunk % C` of a ring buffer [W, C, ...] (on `mjx`
inside the jitted tick, the buffer donated so that XLA updates it in place on the device; on `cpu`
into numpy arrays). Nothing travels to the host per tick: a recording that spans chunks
[start, end) is read once, when it is stored, by `take` (on `mjx` one device gather whose copy to
the host starts at once; the writer thread reads it). Its replay states are the `state` slots of the
chunks start - 1 .. end - 1 (the state before its first chunk, then after each).

A recording fits while end - start + 1 <= C. `capacity_chunks` sizes C from the run's tasks and
library: the longest forward plus reverse chain with every subtask at its timeout, plus homing.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.envs.rows import first_matches

SLACK_TICKS_PER_SUBTASK = 2   # the tick the verdict is routed in, and the one the next subtask begins at


@dataclasses.dataclass(frozen=True)
class Chunks:
    """Chunk records: [W, ...] for one tick (H control steps), [W, C, ...] in a buffer, [n, ...] taken.

    sd [.., H, ns] sensordata after each control step; ctrl [.., H, nu] the commands sent;
    target [.., H, 4, 4] the executor's EE targets (world frame, m); grip [.., H] (1 = open);
    points [.., P, 3] float16 the full cloud at the chunk start (world frame, m), ids [.., P] int16
    its object ids; state [.., nstate] the full physics state after the chunk (FULLPHYSICS layout,
    the engine's dtype)."""

    sd: jax.Array | np.ndarray
    ctrl: jax.Array | np.ndarray
    target: jax.Array | np.ndarray
    grip: jax.Array | np.ndarray
    points: jax.Array | np.ndarray
    ids: jax.Array | np.ndarray
    state: jax.Array | np.ndarray

    @property
    def nbytes(self) -> int:
        return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(self))


jax.tree_util.register_dataclass(Chunks, data_fields=[f.name for f in dataclasses.fields(Chunks)], meta_fields=[])


def spec(w: int, h: int, ns: int, nu: int, points: int, nstate: int, physics_dtype, executor_dtype,
         state_dtype) -> Chunks:
    """ShapeDtypeStructs of one tick's records for W worlds: sd and ctrl in physics_dtype, target and
    grip in executor_dtype, state in state_dtype."""
    s = jax.ShapeDtypeStruct
    return Chunks(sd=s((w, h, ns), physics_dtype), ctrl=s((w, h, nu), physics_dtype),
                  target=s((w, h, 4, 4), executor_dtype), grip=s((w, h), executor_dtype),
                  points=s((w, points, 3), np.float16), ids=s((w, points), np.int16), state=s((w, nstate), state_dtype))


def allocate(one_tick: Chunks, capacity: int, on_device: bool) -> Chunks:
    """A zeroed buffer [W, C, ...] for records shaped like `one_tick` (ShapeDtypeStructs or arrays)."""
    if capacity < 2:
        raise ValueError(f"episode buffer capacity must be >= 2 chunks, got {capacity}")
    zeros = jnp.zeros if on_device else np.zeros
    return jax.tree.map(lambda x: zeros((x.shape[0], capacity) + tuple(x.shape[1:]), x.dtype), one_tick)


def _check(buf: Chunks, rec: Chunks) -> None:
    for name in (f.name for f in dataclasses.fields(Chunks)):
        b, r = getattr(buf, name), getattr(rec, name)
        if b.dtype != r.dtype or b.shape[:1] + b.shape[2:] != r.shape:
            raise TypeError(f"episode buffer field {name!r}: record {r.dtype}{list(r.shape)} does not fit the "
                            f"buffer's {b.dtype}{list(b.shape)}")


def write(buf: Chunks, slot, rec: Chunks) -> Chunks:
    """buf with slot `slot` (a traced int32 inside jit) of every world set to rec [W, ...] (jax, traceable)."""
    _check(buf, rec)
    return jax.tree.map(lambda b, r: jax.lax.dynamic_update_index_in_dim(b, r, slot, axis=1), buf, rec)


def write_host(buf: Chunks, slot: int, rec: Chunks) -> Chunks:
    """The numpy buffer with slot `slot` of every world set to rec [W, ...] (in place; returns buf)."""
    _check(buf, rec)
    for b, r in zip(jax.tree.leaves(buf), jax.tree.leaves(rec)):
        b[:, slot] = r
    return buf


@jax.jit
def _gather(buf: Chunks, world: jax.Array, slots: jax.Array) -> Chunks:
    return jax.tree.map(lambda a: a[world, slots], buf)


def fits(start: int, end: int, capacity: int) -> bool:
    """Whether a recording of chunks [start, end) and the state before them is still in the buffer."""
    return end - start + 1 <= capacity


def take(buf: Chunks, world: int, start: int, end: int) -> Chunks:
    """World `world`'s chunks start - 1 .. end - 1, [end - start + 1, ...] (the first row: the chunk
    before the recording, whose `state` is the recording's initial state). numpy copies on the host for
    a numpy buffer; for a device buffer, device arrays whose copies to the host have started, their slot
    count padded to a power of two (at most C) with repeats of the first: at most log2(C) + 1 compiled
    gathers per run, and at most twice the rows travel (padding to C would move a short forward's
    rows several times over); `to_host` keeps the first end - start + 1 rows."""
    capacity = buf.sd.shape[1]
    if not fits(start, end, capacity):
        raise ValueError(f"chunks [{start}, {end}) no longer fit the episode buffer of {capacity} chunks")
    n = end - start + 1
    slots = np.arange(start - 1, end) % capacity
    if isinstance(buf.sd, np.ndarray):
        return jax.tree.map(lambda a: a[world, slots], buf)
    padded = min(capacity, 1 << (n - 1).bit_length())
    out = _gather(buf, jnp.int32(world), jnp.asarray(np.concatenate([slots, np.full(padded - n, slots[0])]), jnp.int32))
    for leaf in jax.tree.leaves(out):
        leaf.copy_to_host_async()
    return out


@functools.partial(jax.jit, static_argnums=(3,))
def _object_points(pts, pid, obj_ids, n: int):
    """pts [k, P, 3] float16, pid [k, P], obj_ids [k] -> (points [k, n, 3] float32, ok [k, n])."""

    def one(p, i, o):
        m = i == o
        ok = jnp.arange(n) < jnp.sum(m)
        return jnp.where(ok[:, None], p[first_matches(m, n)].astype(jnp.float32), 0.0), ok

    return jax.vmap(one)(pts, pid, obj_ids)


@functools.partial(jax.jit, static_argnums=(4,))
def _object_points_at(points, ids, slots, obj_ids, n: int):
    """A device buffer's points [W, C, P, 3] / ids [W, C, P] at slots [W] -> _object_points of every world."""
    w = jnp.arange(points.shape[0])
    return _object_points(points[w, slots], ids[w, slots], obj_ids, n)


def object_points(buf: Chunks, chunks: np.ndarray, obj_ids: np.ndarray, n: int):
    """For every world w: the first n points of object obj_ids[w] in the cloud of its chunk chunks[w]
    ([W] each), in cloud order, float32 [W, n, 3] zero-filled past its count, and ok [W, n]. Device
    arrays, computed where the buffer is (nothing is read back from a device buffer; one compiled
    shape per run); the chunks of the worlds whose rows are used must still be in the buffer, the
    others' rows are don't-cares (callers copy the rows they need: carry.copy_rows)."""
    slots = (np.asarray(chunks) % buf.points.shape[1]).astype(np.int32)
    obj = np.asarray(obj_ids).astype(np.int32)
    if isinstance(buf.points, np.ndarray):
        w = np.arange(buf.points.shape[0])
        return _object_points(buf.points[w, slots], buf.ids[w, slots], obj, n)
    return _object_points_at(buf.points, buf.ids, jnp.asarray(slots), jnp.asarray(obj), n)


def to_host(rows: Chunks, n: int) -> Chunks:
    """The first n rows of `take`'s result as numpy (waits for the device copies)."""
    return jax.tree.map(lambda a: np.asarray(a)[:n], rows)


def capacity_chunks(chains, library, h: int, ctrl_dt_s: float, slack_s: float, home_steps: int) -> int:
    """Buffer size C (chunks of h control steps) for the longest recording span of a run.

    chains: (forward, reverse) subtask sequences of every task the run can plan. A span runs from a
    forward's first chunk to its reverse's last (a finished forward waits for its reverse to decide
    dual or single storage): per subtask its timeout (the longest library demo of its skill +
    slack_s) and SLACK_TICKS_PER_SUBTASK ticks, plus one homing motion (home_steps) and the chunk
    before."""
    by_skill = library.ids_by_skill()
    longest = max(float(library.duration_s(d)) for ids in by_skill.values() for d in ids)

    def timeout_ticks(skill: str) -> int:
        ids = by_skill.get(skill, ())
        dur = max((float(library.duration_s(d)) for d in ids), default=longest)
        return math.ceil(int((dur + slack_s) / ctrl_dt_s) / h) + SLACK_TICKS_PER_SUBTASK

    span = max(sum(timeout_ticks(st.skill) for st in (*fwd, *rev)) for fwd, rev in chains)
    return span + math.ceil(home_steps / h) + 2
