"""What both physics engines share: the initial-state pytree, state-vector specs, input checks and
the `Engine` protocol (see `engines` for the overview and the registry)."""

from __future__ import annotations

import copy
import dataclasses
import functools
from typing import Any, Protocol, runtime_checkable

import jax
import mujoco
import numpy as np

_S = mujoco.mjtState
FULLPHYSICS = int(_S.mjSTATE_FULLPHYSICS)
"""State spec of one world's record: time, qpos, qvel, act (+ history, plugin, plastic state)."""
CONTROL_SPEC = int(_S.mjSTATE_CTRL | _S.mjSTATE_MOCAP_POS | _S.mjSTATE_MOCAP_QUAT)
"""Inputs passed to `rollout` every substep: ctrl, then mocap_pos, then mocap_quat."""
_FULLPHYSICS_EXTRA = int(_S.mjSTATE_HISTORY | _S.mjSTATE_PLUGIN | _S.mjSTATE_PLASTIC)

_MAXVAL = float(mujoco.mjMAXVAL)  # MuJoCo's "bad value" bound for qpos/qvel/qacc (1e10)

Array = Any  # np.ndarray or jax.Array


# --------------------------------------------------------------------------- shared helpers


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl"],
    meta_fields=[],
)
@dataclasses.dataclass(frozen=True)
class SimInit:
    """Initial state of W worlds (numpy or jax arrays; a pytree, so it may cross a jit boundary).

    Attributes:
      qpos: [W, nq] joint positions (free-joint quaternions w, x, y, z).
      qvel: [W, nv] joint velocities; None means zeros.
      mocap_pos: [W, nmocap, 3] mocap body positions, world frame, m; None means the model's.
      mocap_quat: [W, nmocap, 4] mocap body orientations (w, x, y, z); None means the model's.
      ctrl: [W, nu] actuator controls applied by the reset's forward pass; None means zeros.
    """

    qpos: Array
    qvel: Array | None = None
    mocap_pos: Array | None = None
    mocap_quat: Array | None = None
    ctrl: Array | None = None


def import_mjx():
    """`mujoco.mjx`, imported with its warp probe kept off stdout: mujoco-mjx prints "Failed to import
    warp" there when the optional Warp backend is absent (this project runs MJX-JAX, impl="jax"), and
    the CLI's commands end their stdout with a JSON line that scripts parse."""
    import contextlib
    import io
    import sys

    if "mujoco.mjx" not in sys.modules:
        with contextlib.redirect_stdout(io.StringIO()):
            import mujoco.mjx  # noqa: F401
    return sys.modules["mujoco.mjx"]


def sensor_slices(m: mujoco.MjModel) -> dict[str, slice]:
    """Sensor name -> slice into ``sensordata`` (from ``m.sensor_adr`` / ``m.sensor_dim``).

    Unnamed sensors are keyed ``sensor<i>``.
    """
    out = {}
    for i in range(m.nsensor):
        name = m.sensor(i).name or f"sensor{i}"
        adr, dim = int(m.sensor_adr[i]), int(m.sensor_dim[i])
        out[name] = slice(adr, adr + dim)
    return out


def _mocap_defaults(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """Model default mocap pose: pos [nmocap, 3], quat [nmocap, 4], ordered by mocap id."""
    pos = np.zeros((m.nmocap, 3))
    quat = np.zeros((m.nmocap, 4))
    for b in range(m.nbody):
        k = m.body_mocapid[b]
        if k >= 0:
            pos[k] = m.body_pos[b]
            quat[k] = m.body_quat[b]
    return pos, quat


def default_init(m: mujoco.MjModel, nworld: int, qpos: Array | None = None) -> SimInit:
    """SimInit with every world at ``qpos`` ([nq] or [W, nq]; default ``m.qpos0``), zero velocity,
    zero ctrl and the model's mocap poses."""
    q = m.qpos0 if qpos is None else np.asarray(qpos, np.float64)
    pos, quat = _mocap_defaults(m)
    return SimInit(
        qpos=np.broadcast_to(q, (nworld, m.nq)).copy(),
        qvel=np.zeros((nworld, m.nv)),
        mocap_pos=np.broadcast_to(pos, (nworld, m.nmocap, 3)).copy(),
        mocap_quat=np.broadcast_to(quat, (nworld, m.nmocap, 4)).copy(),
        ctrl=np.zeros((nworld, m.nu)),
    )


def _resolve_init(m: mujoco.MjModel, nworld: int, init: SimInit, xp, dtype):
    """Fill SimInit defaults and check shapes; returns (qpos, qvel, mocap_pos, mocap_quat, ctrl)."""
    if not isinstance(init, SimInit):
        raise TypeError(f"expected a SimInit, got {type(init).__name__}")
    pos0, quat0 = _mocap_defaults(m)
    fields = {
        "qpos": (init.qpos, (nworld, m.nq), None),
        "qvel": (init.qvel, (nworld, m.nv), 0.0),
        "mocap_pos": (init.mocap_pos, (nworld, m.nmocap, 3), pos0),
        "mocap_quat": (init.mocap_quat, (nworld, m.nmocap, 4), quat0),
        "ctrl": (init.ctrl, (nworld, m.nu), 0.0),
    }
    out = []
    for name, (value, shape, default) in fields.items():
        if value is None:
            if default is None:
                raise ValueError(f"SimInit.{name} is required")
            value = xp.broadcast_to(xp.asarray(default, dtype), shape)
        value = xp.asarray(value, dtype)
        if tuple(value.shape) != shape:
            raise ValueError(f"SimInit.{name}: expected shape {shape}, got {tuple(value.shape)}")
        out.append(value)
    return tuple(out)


def _engine_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """The engine's own copy of ``model``, with MuJoCo's auto-reset disabled.

    With auto-reset on, MuJoCo C silently puts a world whose acceleration blew up back at qpos0; with it
    off the bad values stay in the state, `is_finite` reports the world and `reset_where` repairs it, as
    with MJX (which never auto-resets).
    """
    if not isinstance(model, mujoco.MjModel):
        raise TypeError(f"expected a mujoco.MjModel, got {type(model).__name__}")
    m = copy.copy(model)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    return m


def _check_nworld(nworld: int) -> int:
    if isinstance(nworld, bool) or not isinstance(nworld, (int, np.integer)) or nworld < 1:
        raise ValueError(f"nworld must be a positive int, got {nworld!r}")
    return int(nworld)


def _check_nsub(nsub) -> None:
    """nsub must be an int >= 1 (a traced int inside a caller's jit passes unchecked)."""
    bad_type = isinstance(nsub, (bool, np.bool_, float, np.floating))
    if bad_type or (isinstance(nsub, (int, np.integer)) and nsub < 1):
        raise ValueError(f"nsub must be an int >= 1, got {nsub!r}")


def _valid_worlds(qpos, qvel, mocap_pos, mocap_quat, ctrl, other=None) -> np.ndarray:
    """[n] bool: the worlds' inputs may be passed to MuJoCo C: every value finite, |qpos| and |qvel|
    below mjMAXVAL. Arguments are [n, ...] arrays; `other` ([n, k], e.g. time and act) must be finite too."""
    n = len(qpos)
    ok = np.ones(n, bool)
    for x in (qpos, qvel, mocap_pos, mocap_quat, ctrl) + (() if other is None else (other,)):
        ok &= np.all(np.isfinite(np.reshape(x, (n, -1))), axis=1)
    for x in (qpos, qvel):
        ok &= np.all(np.abs(np.reshape(x, (n, -1))) < _MAXVAL, axis=1)
    return ok


def _readonly(x: np.ndarray) -> np.ndarray:
    x.flags.writeable = False
    return x


# --------------------------------------------------------------------------- the protocol


@runtime_checkable
class Engine(Protocol):
    """W worlds of one compiled MjModel, stepped in lockstep.

    ``sim`` is engine specific (`CpuSim` or batched `mjx.Data`); treat it as an immutable value:
    every method returns a new one and leaves its input valid.
    """

    name: str
    model: mujoco.MjModel
    nworld: int

    def reset(self, init: SimInit) -> Any:
        """Sim at ``init`` (time 0) after a forward pass, so read-outs describe the reset state."""

    def reset_where(self, sim: Any, mask: Array, init: SimInit) -> Any:
        """Replace the worlds where ``mask`` [W] bool is True by ``init``'s rows ([W, ...] arrays;
        rows of unmasked worlds are ignored); the other worlds are left bit-for-bit unchanged."""

    def step(self, sim: Any, ctrl: Array, nsub: int) -> Any:
        """Hold ``ctrl`` [W, nu] for ``nsub`` substeps of ``model.opt.timestep``."""

    def qpos(self, sim: Any) -> Array:
        """Joint positions [W, nq]."""

    def qvel(self, sim: Any) -> Array:
        """Joint velocities [W, nv]."""

    def sensordata(self, sim: Any) -> Array:
        """Sensor values [W, nsensordata] of the last substep's forward pass (see module doc)."""

    def time(self, sim: Any) -> Array:
        """Simulation time [W], s."""

    def mocap(self, sim: Any) -> tuple[Array, Array]:
        """Mocap poses: pos [W, nmocap, 3] m, quat [W, nmocap, 4] (w, x, y, z)."""

    def full_state(self, sim: Any) -> np.ndarray:
        """``mjSTATE_FULLPHYSICS`` vectors [W, nstate] float64 (numpy), for replay records."""

    def is_finite(self, sim: Any) -> Array:
        """[W] bool: False where qpos/qvel hold NaN/inf or exceed mjMAXVAL (1e10), i.e. the physics
        blew up and the world needs `reset_where`."""
