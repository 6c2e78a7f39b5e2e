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

import copy
import dataclasses
import functools
import os
from typing import Any, Callable, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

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

_S = mujoco.mjtState
FULLPHYSICS = int(_S.mjSTATE_FULLPHYSICS)
"""State spec of one world's record: time, qpos, qvel, act (+ history, plugin, plastic state)."""
CONTROL_SPEC = int(_S.mjSTATE_CTRL | _S.mjSTATE_MOCAP_POS | _S.mjSTATE_MOCAP_QUAT)
"""Inputs passed to `rollout` every substep: ctrl, then mocap_pos, then mocap_quat."""
_FULLPHYSICS_EXTRA = int(_S.mjSTATE_HISTORY | _S.mjSTATE_PLUGIN | _S.mjSTATE_PLASTIC)

_ST = mujoco.mjtSensor
MJX_SENSOR_TYPES = frozenset(
    int(t)
    for t in (
        # position stage
        _ST.mjSENS_MAGNETOMETER, _ST.mjSENS_CAMPROJECTION, _ST.mjSENS_RANGEFINDER,
        _ST.mjSENS_JOINTPOS, _ST.mjSENS_TENDONPOS, _ST.mjSENS_ACTUATORPOS, _ST.mjSENS_BALLQUAT,
        _ST.mjSENS_FRAMEPOS, _ST.mjSENS_FRAMEXAXIS, _ST.mjSENS_FRAMEYAXIS, _ST.mjSENS_FRAMEZAXIS,
        _ST.mjSENS_FRAMEQUAT, _ST.mjSENS_SUBTREECOM, _ST.mjSENS_CLOCK, _ST.mjSENS_CONTACT,
        # velocity stage
        _ST.mjSENS_VELOCIMETER, _ST.mjSENS_GYRO, _ST.mjSENS_JOINTVEL, _ST.mjSENS_TENDONVEL,
        _ST.mjSENS_ACTUATORVEL, _ST.mjSENS_BALLANGVEL, _ST.mjSENS_FRAMELINVEL,
        _ST.mjSENS_FRAMEANGVEL, _ST.mjSENS_SUBTREELINVEL, _ST.mjSENS_SUBTREEANGMOM,
        # acceleration stage
        _ST.mjSENS_TOUCH, _ST.mjSENS_ACCELEROMETER, _ST.mjSENS_FORCE, _ST.mjSENS_TORQUE,
        _ST.mjSENS_ACTUATORFRC, _ST.mjSENS_JOINTACTFRC, _ST.mjSENS_TENDONACTFRC,
        _ST.mjSENS_FRAMELINACC, _ST.mjSENS_FRAMEANGACC,
    )
)
"""Sensor types whose values MJX-JAX (mujoco-mjx 3.17) computes into ``d.sensordata``.

Read from the branches of ``mjx/_src/sensor.py``; MJX silently leaves any other type at zero (e.g.
TACTILE), and ``put_model`` rejects the types it does not know (GEOMDIST, JOINTLIMITPOS, E_KINETIC,
USER, PLUGIN, ...). `MjxEngine` refuses both at construction, naming the sensor.
"""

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


# --------------------------------------------------------------------------- cpu: MuJoCo C rollout


@dataclasses.dataclass(frozen=True)
class CpuSim:
    """State of W MuJoCo C worlds (read-only float64 numpy arrays).

    Attributes:
      state: [W, nstate] ``mjSTATE_FULLPHYSICS`` vectors (time, qpos, qvel, act, ...).
      ctrl: [W, nu] controls of the last step (or of the reset).
      mocap_pos: [W, nmocap, 3] mocap positions, passed to every substep.
      mocap_quat: [W, nmocap, 4] mocap orientations (w, x, y, z), passed to every substep.
      sensordata: [W, nsensordata] sensor values of the last substep's forward pass.
      stalled: [W] bool, True where MuJoCo raised a warning during the last step; `rollout` then
        stops stepping that world for the rest of the call (it counts as not finite).
    """

    state: np.ndarray
    ctrl: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    sensordata: np.ndarray
    stalled: np.ndarray


class CpuEngine:
    """W worlds of MuJoCo C, stepped by a persistent `mujoco.rollout.Rollout` thread pool.

    Each `step` is one `rollout` call over all worlds: the FULLPHYSICS state goes in, ctrl and mocap
    pose are passed as ``CONTROL_SPEC`` inputs for each substep, and only the last substep's state and
    sensordata are kept. Output buffers are allocated once per substep count and reused, so the
    per-call overhead is a few numpy copies of [W, nstate]. Not thread safe (shared buffers).

    The solver warm start (``qacc_warmstart``, not part of FULLPHYSICS) restarts from zero at every
    call; with the Newton solver this changes trajectories by ~1e-9 against a plain ``mj_step`` loop.
    """

    name = "cpu"

    def __init__(
        self,
        model: mujoco.MjModel,
        nworld: int,
        *,
        nthread: int | None = None,
        chunk_size: int | None = None,
    ):
        """Args:
          model: the compiled scene; the engine keeps its own copy (`engine.model`, auto-reset off).
          nworld: number of worlds W.
          nthread: pool threads; default: the CPUs this process may use. 1 runs on the calling thread.
          chunk_size: worlds per pool task; default ``max(1, W // (10 * nthread))`` as in `rollout`.
        """
        self.model = _engine_model(model)
        self.nworld = _check_nworld(nworld)
        m = self.model
        if nthread is None:
            nthread = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        nthread = max(1, min(int(nthread), self.nworld))
        self.nthread = nthread
        self.chunk_size = int(chunk_size) if chunk_size else max(1, self.nworld // (10 * nthread))
        self._rollout = mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0)
        self._datas = [mujoco.MjData(m) for _ in range(nthread)]
        self._models = [m] * self.nworld  # rollout(skip_checks=True) wants one model per world
        self._nstate = mujoco.mj_stateSize(m, FULLPHYSICS)
        self._ncontrol = mujoco.mj_stateSize(m, CONTROL_SPEC)
        self._buffers: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._scratch = mujoco.MjData(m)  # for resets

    # -- lifecycle

    def close(self) -> None:
        """Stop the thread pool (also happens when the engine is garbage collected)."""
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None

    # -- reset

    def _reset_rows(self, q, v, mpos, mquat, ctrl, rows):
        """Forward pass of the given worlds from mj_resetData defaults; returns (state, sensordata).

        A row whose inputs are not valid (`_valid_worlds`) gets no forward pass: its state holds the
        given values and its sensordata is NaN, so `is_finite` reports it and `reset_where` repairs it.
        """
        m, d = self.model, self._scratch
        state = np.empty((len(rows), self._nstate))
        sens = np.empty((len(rows), m.nsensordata))
        rows = np.asarray(rows)
        valid = _valid_worlds(q[rows], v[rows], mpos[rows], mquat[rows], ctrl[rows])
        for k, w in enumerate(rows):
            mujoco.mj_resetData(m, d)
            d.qpos[:] = q[w]
            d.qvel[:] = v[w]
            d.mocap_pos[:] = mpos[w]
            d.mocap_quat[:] = mquat[w]
            d.ctrl[:] = ctrl[w]
            if valid[k]:
                mujoco.mj_forward(m, d)
                sens[k] = d.sensordata
            else:
                sens[k] = np.nan
            mujoco.mj_getState(m, d, state[k], FULLPHYSICS)
        return state, sens

    def reset(self, init: SimInit) -> CpuSim:
        q, v, mpos, mquat, ctrl = _resolve_init(self.model, self.nworld, init, np, np.float64)
        state, sens = self._reset_rows(q, v, mpos, mquat, ctrl, range(self.nworld))
        return CpuSim(
            state=_readonly(state),
            ctrl=_readonly(ctrl.copy()),
            mocap_pos=_readonly(mpos.copy()),
            mocap_quat=_readonly(mquat.copy()),
            sensordata=_readonly(sens),
            stalled=_readonly(np.zeros(self.nworld, bool)),
        )

    def reset_where(self, sim: CpuSim, mask: Array, init: SimInit) -> CpuSim:
        mask = np.asarray(mask, bool)
        if mask.shape != (self.nworld,):
            raise ValueError(f"mask: expected shape ({self.nworld},), got {mask.shape}")
        if not mask.any():
            return sim
        q, v, mpos, mquat, ctrl = _resolve_init(self.model, self.nworld, init, np, np.float64)
        rows = np.flatnonzero(mask)
        state_r, sens_r = self._reset_rows(q, v, mpos, mquat, ctrl, rows)

        def put(old, new_rows):
            out = old.copy()
            out[rows] = new_rows
            return _readonly(out)

        return CpuSim(
            state=put(sim.state, state_r),
            ctrl=put(sim.ctrl, ctrl[rows]),
            mocap_pos=put(sim.mocap_pos, mpos[rows]),
            mocap_quat=put(sim.mocap_quat, mquat[rows]),
            sensordata=put(sim.sensordata, sens_r),
            stalled=put(sim.stalled, False),
        )

    # -- step

    def _new_buffers(self, n: int, nsub: int):
        """(control, state, sensordata) rollout buffers for n worlds and nsub substeps."""
        return (
            np.zeros((n, nsub, self._ncontrol)),  # ctrl | mocap_pos | mocap_quat per substep
            np.empty((n, nsub, self._nstate)),
            np.empty((n, nsub, self.model.nsensordata)),
        )

    def _buffers_for(self, nsub: int):
        """The reused all-world buffers for nsub substeps."""
        buf = self._buffers.get(nsub)
        if buf is None:
            buf = self._buffers[nsub] = self._new_buffers(self.nworld, nsub)
        return buf

    def step(self, sim: CpuSim, ctrl: Array, nsub: int) -> CpuSim:
        """Hold ``ctrl`` for ``nsub`` substeps. Worlds whose state or inputs are not valid (NaN/inf, or
        qpos/qvel beyond mjMAXVAL, or non-finite ctrl/mocap) are not passed to MuJoCo: they keep their
        state, count as stalled and read as not finite until `reset_where` replaces them. (MuJoCo 4.1's
        capsule-box collider recurses without bound on a NaN pose and overflows the stack, so a blown-up
        world stepped again would take the whole process down.)"""
        _check_nsub(nsub)
        nsub = int(nsub)
        m, W = self.model, self.nworld
        ctrl = np.asarray(ctrl, np.float64)
        if ctrl.shape != (W, m.nu):
            raise ValueError(f"ctrl: expected shape ({W}, {m.nu}), got {ctrl.shape}")
        if self._rollout is None:
            raise RuntimeError("CpuEngine.step after close()")
        nq, nv = m.nq, m.nv
        st = sim.state
        valid = _valid_worlds(st[:, 1 : 1 + nq], st[:, 1 + nq : 1 + nq + nv], sim.mocap_pos, sim.mocap_quat, ctrl,
                              other=st)
        if valid.all():
            state_in, rows = sim.state, None
            control, state_out, sens_out = self._buffers_for(nsub)
        else:
            rows = np.flatnonzero(valid)
            state_in = sim.state[rows]
            control, state_out, sens_out = self._new_buffers(len(rows), nsub)
        if state_in.shape[0]:
            sel = slice(None) if rows is None else rows
            nu, nmp, n = m.nu, 3 * m.nmocap, state_in.shape[0]
            control[:, :, :nu] = ctrl[sel, None, :]
            control[:, :, nu : nu + nmp] = sim.mocap_pos[sel].reshape(n, 1, nmp)
            control[:, :, nu + nmp :] = sim.mocap_quat[sel].reshape(n, 1, 4 * m.nmocap)
            self._rollout.rollout(
                self._models[:n],
                self._datas,
                state_in,
                control,
                control_spec=CONTROL_SPEC,
                skip_checks=True,
                nstep=nsub,
                state=state_out,
                sensordata=sens_out,
                chunk_size=self.chunk_size if rows is None else max(1, n // (10 * self.nthread)),
            )
        if rows is None:
            state, sens = state_out[:, -1].copy(), sens_out[:, -1].copy()
        else:
            state, sens = sim.state.copy(), sim.sensordata.copy()
            state[rows], sens[rows] = state_out[:, -1], sens_out[:, -1]
        # rollout stops stepping a world at its first MuJoCo warning and repeats that state: its
        # clock then falls short of nsub substeps. Worlds held back here stall the same way.
        stalled = state[:, 0] < sim.state[:, 0] + (nsub - 0.5) * m.opt.timestep
        stalled |= ~valid
        return CpuSim(
            state=_readonly(state),
            ctrl=_readonly(ctrl.copy()),
            mocap_pos=sim.mocap_pos,
            mocap_quat=sim.mocap_quat,
            sensordata=_readonly(sens),
            stalled=_readonly(stalled),
        )

    # -- read-outs (read-only numpy views into the sim)

    def qpos(self, sim: CpuSim) -> np.ndarray:
        return sim.state[:, 1 : 1 + self.model.nq]

    def qvel(self, sim: CpuSim) -> np.ndarray:
        nq, nv = self.model.nq, self.model.nv
        return sim.state[:, 1 + nq : 1 + nq + nv]

    def sensordata(self, sim: CpuSim) -> np.ndarray:
        return sim.sensordata

    def time(self, sim: CpuSim) -> np.ndarray:
        return sim.state[:, 0]

    def mocap(self, sim: CpuSim) -> tuple[np.ndarray, np.ndarray]:
        return sim.mocap_pos, sim.mocap_quat

    def full_state(self, sim: CpuSim) -> np.ndarray:
        return sim.state.copy()

    def is_finite(self, sim: CpuSim) -> np.ndarray:
        """Also False where MuJoCo raised a warning during the last step (`CpuSim.stalled`)."""
        x = sim.state[:, 1 : 1 + self.model.nq + self.model.nv]
        ok = np.all(np.isfinite(x) & (np.abs(x) < _MAXVAL), axis=1)
        return ok & ~sim.stalled


# --------------------------------------------------------------------------- mjx: MJX-JAX


def _check_mjx_model(m: mujoco.MjModel) -> None:
    """Refuse, naming it, what this engine cannot run through MJX-JAX."""
    for i in range(m.nsensor):
        t = int(m.sensor_type[i])
        if t not in MJX_SENSOR_TYPES:
            name = m.sensor(i).name or f"sensor{i}"
            raise NotImplementedError(
                f"mjx engine: sensor {name!r} of type {mujoco.mjtSensor(t).name} is not computed by "
                "MJX-JAX; use the cpu engine or another sensor type (supported: framepos, framequat, "
                "framelinvel, frameangvel, jointpos, jointvel, ... see engines.MJX_SENSOR_TYPES)"
            )
    extra = mujoco.mj_stateSize(m, _FULLPHYSICS_EXTRA)
    if extra:
        raise NotImplementedError(
            f"mjx engine: the model has {extra} history/plugin/plastic state entries in "
            "mjSTATE_FULLPHYSICS, which MJX-JAX does not simulate"
        )


def _select_worlds(mask, new, old):
    """Per-world select over two batched pytrees: where(mask[w], new[w], old[w])."""

    def sel(a, b):
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(sel, new, old)


class MjxEngine:
    """W worlds of MJX-JAX; the sim is a batched `mjx.Data` and read-outs are jax arrays.

    ``step`` is ``jit(vmap(fori_loop over nsub substeps of mjx.step, ctrl held))`` with the substep
    count a traced loop bound, so one compiled program serves every ``nsub``. ``reset`` fills batched
    data from a template, runs one substep of that same program to get a forward pass, and puts the
    reset qpos/qvel/act/time back: the sim then holds the forward quantities (sensordata, poses,
    contacts) of the reset state, exactly as ``mjx.forward`` would, without a second physics compile
    (on this 2-core CPU each physics compile takes 20-50 s). The only difference from ``mjx.forward``
    is ``qacc_warmstart``, which holds the reset state's qacc (a better warm start than zeros).

    Numbers are float32 unless ``jax_enable_x64`` is on. Collision support and costs are MJX's: see
    DESIGN.md (cap contacts with the ``max_contact_points`` custom numeric).
    """

    name = "mjx"

    def __init__(self, model: mujoco.MjModel, nworld: int):
        """Args:
          model: the compiled scene; the engine keeps its own copy (`engine.model`), read once here.
          nworld: number of worlds W.

        Raises:
          NotImplementedError: a sensor type or model feature MJX-JAX does not support (named).
        """
        from mujoco import mjx  # deferred: importing mjx is slow and chatty (warp probe)

        self.model = _engine_model(model)
        self.nworld = _check_nworld(nworld)
        _check_mjx_model(self.model)
        self.mjx_model = mjx.put_model(self.model, impl="jax")
        template = mjx.make_data(self.mjx_model)
        self._dtype = template.qpos.dtype
        mx = self.mjx_model

        def build(qpos, qvel, mocap_pos, mocap_quat, ctrl):
            return template.replace(
                qpos=qpos, qvel=qvel, mocap_pos=mocap_pos, mocap_quat=mocap_quat, ctrl=ctrl
            )

        def advance(d, ctrl, nsub):
            d = d.replace(ctrl=ctrl)
            return jax.lax.fori_loop(0, nsub, lambda _, d: mjx.step(mx, d), d)

        self._build = jax.jit(jax.vmap(build))
        self._advance = jax.jit(jax.vmap(advance, in_axes=(0, 0, None)))
        self._select = jax.jit(_select_worlds)

    def reset(self, init: SimInit):
        q, v, mpos, mquat, ctrl = _resolve_init(self.model, self.nworld, init, jnp, self._dtype)
        d = self._advance(self._build(q, v, mpos, mquat, ctrl), ctrl, jnp.int32(1))
        return d.replace(
            qpos=q, qvel=v, act=jnp.zeros_like(d.act), time=jnp.zeros_like(d.time)
        )

    def reset_where(self, sim, mask: Array, init: SimInit):
        mask = jnp.asarray(mask, bool)
        if mask.shape != (self.nworld,):
            raise ValueError(f"mask: expected shape ({self.nworld},), got {mask.shape}")
        return self._select(mask, self.reset(init), sim)

    def step(self, sim, ctrl: Array, nsub: int):
        _check_nsub(nsub)
        ctrl = jnp.asarray(ctrl, self._dtype)
        if ctrl.shape != (self.nworld, self.model.nu):
            raise ValueError(f"ctrl: expected shape ({self.nworld}, {self.model.nu}), got {ctrl.shape}")
        return self._advance(sim, ctrl, jnp.asarray(nsub, jnp.int32))

    # -- read-outs (jax arrays)

    def qpos(self, sim) -> jax.Array:
        return sim.qpos

    def qvel(self, sim) -> jax.Array:
        return sim.qvel

    def sensordata(self, sim) -> jax.Array:
        return sim.sensordata

    def time(self, sim) -> jax.Array:
        return sim.time

    def mocap(self, sim) -> tuple[jax.Array, jax.Array]:
        return sim.mocap_pos, sim.mocap_quat

    def full_state(self, sim) -> np.ndarray:
        """FULLPHYSICS layout [time, qpos, qvel, act] as float64 numpy (copies to the host)."""
        parts = (sim.time[:, None], sim.qpos, sim.qvel, sim.act)
        return np.concatenate([np.asarray(p, np.float64) for p in parts], axis=1)

    def is_finite(self, sim) -> jax.Array:
        x = jnp.concatenate([sim.qpos, sim.qvel], axis=1)
        return jnp.all(jnp.isfinite(x) & (jnp.abs(x) < _MAXVAL), axis=1)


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
