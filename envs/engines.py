"""Physics engines: W worlds of one compiled MjModel behind one interface.

Two implementations of the `Engine` protocol:

- ``cpu``: MuJoCo C through `mujoco.rollout.Rollout`, used as a persistent thread pool. The sim is a
  `CpuSim` of numpy arrays: one ``mjSTATE_FULLPHYSICS`` vector per world plus the inputs that are not
  part of it (ctrl, mocap pose). Read-outs return read-only numpy arrays.
- ``mjx``: MJX-JAX. The sim is a batched `mjx.Data` (leading world axis) and read-outs return jax
  arrays (float32 unless ``jax_enable_x64``). Every public method is traceable, so the factory can call
  it inside its own jit; called from the host, one compiled program serves every substep count.

Both engines agree on what a read-out means: after ``step(sim, ctrl, n)`` the state (qpos, qvel, time)
is the one after the n-th substep, while ``sensordata`` is what the n-th substep's forward pass
computed, i.e. position/velocity sensors describe the state at the *start* of the last substep
(``time - timestep``), as ``mj_step`` leaves ``d.sensordata``. After ``reset`` the sensors describe
the reset state itself (a forward pass, no integration).

Example:
    engine = make_engine(default_engine_name(), model, nworld=64)
    sim = engine.reset(default_init(engine.model, 64))
    sim = engine.step(sim, ctrl, 5)                       # ctrl [64, nu], held for 5 substeps
    box_pos = engine.sensordata(sim)[:, sensor_slices(engine.model)["box0_pos"]]
"""

from __future__ import annotations

from typing import Callable

import jax
import mujoco

from radar_mjx.envs.engine_base import CONTROL_SPEC, FULLPHYSICS, Engine, SimInit, default_init, sensor_slices
from radar_mjx.envs.engine_cpu import CpuEngine, CpuSim
from radar_mjx.envs.engine_mjx import MJX_SENSOR_TYPES, MjxEngine

__all__ = [
    "CONTROL_SPEC",
    "ENGINES",
    "FULLPHYSICS",
    "MJX_SENSOR_TYPES",
    "CpuEngine",
    "CpuSim",
    "Engine",
    "MjxEngine",
    "SimInit",
    "default_engine_name",
    "default_init",
    "make_engine",
    "sensor_slices",
]

# --------------------------------------------------------------------------- registry

ENGINES: dict[str, Callable[..., Engine]] = {"cpu": CpuEngine, "mjx": MjxEngine}
"""Engine name -> constructor ``(model, nworld, **kw)``."""


def default_engine_name() -> str:
    """'mjx' when JAX sees a GPU/TPU, else 'cpu' (MJX-JAX on a CPU is ~1000x slower than MuJoCo C)."""
    return "mjx" if jax.default_backend() in ("gpu", "cuda", "rocm", "tpu") else "cpu"


def make_engine(name: str, model: mujoco.MjModel, nworld: int, **kw) -> Engine:
    """Build the engine registered under ``name`` for ``nworld`` worlds of ``model``.

    Raises:
      ValueError: unknown name (the message lists the known engines).
    """
    try:
        ctor = ENGINES[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(ENGINES))
        raise ValueError(f"unknown engine {name!r}; known engines: {known}") from None
    return ctor(model, nworld, **kw)
