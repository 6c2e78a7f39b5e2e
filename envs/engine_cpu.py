"""The ``cpu`` engine: W MuJoCo C worlds stepped by a persistent `mujoco.rollout.Rollout` pool."""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from radar_mjx.envs.engine_base import (
    _MAXVAL,
    CONTROL_SPEC,
    FULLPHYSICS,
    Array,
    SimInit,
    _check_nsub,
    _check_nworld,
    _engine_model,
    _readonly,
    _resolve_init,
    _valid_worlds,
)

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
