"""How a task group's tick runs on its engine: one Stepper per engine, chosen once (`STEPPERS`).

    stepper = make_stepper(engine_name, static, mesh)     # at TaskGroup construction
    buf = stepper.new_buffer(c, sim, capacity)            # the episode buffer [W, C, ...]
    c, sim, buf = stepper.tick(c, sim, buf, chunk, key, params)

`FusedStepper` (MJX: physics traceable): `chunk.chunk_step` and the write of the chunk's records
into slot chunk % C of the episode buffer are one jit, the buffer donated so that XLA updates it in
place; physics, carry and buffer live on the device (sharded over the mesh). `HostStepper`
(MuJoCo C: physics on the host): the same pieces (`chunk_begin`, `control`, `post`), jitted,
around the engine's own stepping, the records in a numpy buffer; it times the physics alone
(`physics_s`). Both place the carry on the mesh; only physics and buffer placement differ.
"""

from __future__ import annotations

import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx import chunk, episode_buffer, sharding
from radar_mjx.carry import Carry
from radar_mjx.chunk import H, NUM_POINTS, ChunkStatic
from radar_mjx.envs import scene as scene_lib


class _Placed:
    """Placement of world-axis pytrees on the group's mesh (None: one device, a no-op)."""

    def __init__(self, static: ChunkStatic, mesh):
        self.static, self.mesh = static, mesh
        self.engine = static.engine
        self.model = static.engine.model

    def place(self, tree):
        """Shard a pytree's world-axis leaves over the mesh (a no-op on one device, and for leaves
        already placed so). Host routing rebuilds carry leaves from numpy; this puts them back."""
        if self.mesh is None:
            return tree
        return sharding.shard_worlds(tree, self.mesh, self.static.w)

    def _spec(self, sd_dtype, nstate: int) -> episode_buffer.Chunks:
        fdt = jnp.zeros(()).dtype                  # what the jitted executor emits (float32 unless x64)
        m = self.model
        return episode_buffer.spec(self.static.w, H, m.nsensordata, m.nu, NUM_POINTS, nstate, sd_dtype, fdt, sd_dtype)


class FusedStepper(_Placed):
    """The whole tick in one jit on the device (see the module docstring)."""

    physics_s = None   # physics is fused with control: not timed apart

    def __init__(self, static: ChunkStatic, mesh=None):
        super().__init__(static, mesh)

        def fused(c, sim, buf, slot, key, params=None):
            c, sim, rec = chunk.chunk_step(static, c, sim, key, params)
            return c, sim, episode_buffer.write(buf, slot, rec)

        # The buffer is donated: XLA writes the tick's slot in place instead of copying [W, C, ...].
        self._fused = jax.jit(fused, donate_argnums=(2,))

    def place_sim(self, sim):
        return self.place(sim)

    def new_buffer(self, c: Carry, sim, capacity: int) -> episode_buffer.Chunks:
        """A zeroed device buffer [W, capacity, ...] (on the mesh), in the engine's dtype."""
        m = self.model
        one = self._spec(np.dtype(self.engine.sensordata(sim).dtype), 1 + m.nq + m.nv + m.na)
        return self.place(episode_buffer.allocate(one, capacity, on_device=True))

    def tick(self, c: Carry, sim, buf: episode_buffer.Chunks, chunk_index: int, key, params):
        """(carry, sim, buffer); the buffer passed in is donated: do not use it again."""
        slot = chunk_index % buf.sd.shape[1]
        return self._fused(c, sim, buf, jnp.int32(slot), key, params)


class HostStepper(_Placed):
    """Jitted control around host physics (see the module docstring)."""

    def __init__(self, static: ChunkStatic, mesh=None):
        super().__init__(static, mesh)
        self.physics_s = 0.0          # seconds spent in engine.step by tick
        self._chunk_begin = jax.jit(functools.partial(chunk.chunk_begin, static))
        self._control = jax.jit(functools.partial(chunk.control, static))
        self._post = jax.jit(functools.partial(chunk.post, static))

    def place_sim(self, sim):
        return sim   # MuJoCo C's state stays on the host

    def new_buffer(self, c: Carry, sim, capacity: int) -> episode_buffer.Chunks:
        """A zeroed numpy buffer [W, capacity, ...]; physics records in float64 (MuJoCo C's)."""
        one = self._spec(np.dtype(np.float64), self.engine.full_state(sim).shape[1])
        return episode_buffer.allocate(one, capacity, on_device=False)

    def tick(self, c: Carry, sim, buf: episode_buffer.Chunks, chunk_index: int, key, params):
        """(carry, sim, buffer); the buffer is written in place."""
        slot = chunk_index % buf.sd.shape[1]
        c, tg, gr, run, full = self._chunk_begin(c, key, params)
        tg, gr = np.asarray(tg), np.asarray(gr)    # sliced per step on the host: a device slice is a dispatch
        sds, ctrls = [], []
        for j in range(H):
            c, ctrl = self._control(c, tg[:, j], gr[:, j], run)
            ctrl_np = np.asarray(ctrl, np.float64)
            t0 = time.perf_counter()
            sim = self.engine.step(sim, ctrl_np, scene_lib.N_SUBSTEPS)
            self.physics_s += time.perf_counter() - t0
            sd = np.asarray(self.engine.sensordata(sim))
            c = self._post(c, jnp.asarray(sd))
            sds.append(sd.copy())   # the engine may reuse its sensordata array
            ctrls.append(ctrl_np)
        c = c.replace(finite=self.place(jnp.asarray(self.engine.is_finite(sim))))   # sharded like the carry
        rec = chunk.records(tg, gr, full, np.stack(sds, 1), np.stack(ctrls, 1), self.engine.full_state(sim))
        return c, sim, episode_buffer.write_host(buf, slot, rec)


STEPPERS = {"mjx": FusedStepper, "cpu": HostStepper}
"""Engine name -> its Stepper (an engine whose `step` traces inside jit fuses the tick)."""


def make_stepper(engine_name: str, static: ChunkStatic, mesh=None):
    """The Stepper registered for `engine_name` (STEPPERS)."""
    if engine_name not in STEPPERS:
        raise ValueError(f"no stepper for engine {engine_name!r}; known: {', '.join(STEPPERS)}")
    return STEPPERS[engine_name](static, mesh)
