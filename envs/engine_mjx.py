"""The ``mjx`` engine: W worlds of MJX-JAX as one batched `mjx.Data`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from radar_mjx.envs.engine_base import (
    _FULLPHYSICS_EXTRA,
    _MAXVAL,
    Array,
    SimInit,
    _check_nsub,
    _check_nworld,
    _engine_model,
    _resolve_init,
    import_mjx,
)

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
        mjx = import_mjx()  # deferred: importing mjx is slow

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

    def state_array(self, sim) -> jax.Array:
        """FULLPHYSICS layout [W, 1 + nq + nv + na]: time, qpos, qvel, act, in the engine's dtype
        (traceable: the factory's fused tick records it on the device)."""
        return jnp.concatenate([sim.time[:, None], sim.qpos, sim.qvel, sim.act], axis=1)

    def full_state(self, sim) -> np.ndarray:
        """`state_array` as float64 numpy (copies to the host)."""
        return np.asarray(self.state_array(sim), np.float64)

    def is_finite(self, sim) -> jax.Array:
        x = jnp.concatenate([sim.qpos, sim.qvel], axis=1)
        return jnp.all(jnp.isfinite(x) & (jnp.abs(x) < _MAXVAL), axis=1)
