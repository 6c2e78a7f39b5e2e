"""Contract tests for envs/engines.py: the cpu (MuJoCo C rollout) and mjx (MJX-JAX) engines.

The scene is built here from envs/assets/panda.xml: a floor plane (the table top, z = 0), two free
5 cm boxes, one mocap "tray" (static furniture whose pose is set per world) and pose sensors. MJX on
this CPU is ~1000x slower than MuJoCo C and compiles for 20-50 s, so the MJX part is 2 worlds and 40
substeps, sharing one engine (one compile) through a module fixture; that parity test is marked slow,
and the default suite checks parity on a small scene of balls, a servo and a tray instead.
"""

from __future__ import annotations

import functools
import subprocess
import sys
import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pytest

import radar_mjx.envs as envs_pkg
from radar_mjx.envs.engines import (
    ENGINES,
    CpuEngine,
    Engine,
    SimInit,
    default_engine_name,
    default_init,
    make_engine,
    sensor_slices,
)

_PANDA = Path(envs_pkg.__file__).parent / "assets" / "panda.xml"
_HOME = np.array([0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, -0.7854])  # arm joints, rad
_GRIP_OPEN = 0.04  # finger opening target, m
_BOX_HALF = 0.025  # box half size, m
_BOX_XY = ((0.5, -0.1), (0.5, 0.1))
_TRAY_HALF = (0.06, 0.06, 0.02)
_TRAY_POS = (0.4, 0.3, 0.02)
_TOLERANCE = 1e-3  # m for positions, rad for joints: cpu float64 vs mjx float32 over 40 substeps
_NSUB = 5  # substeps per control step (25 ms)


# --------------------------------------------------------------------------- scene


@functools.lru_cache(maxsize=None)
def _scene() -> mujoco.MjModel:
    """Panda + floor + 2 free boxes + a mocap tray, with pose sensors; MJX-friendly options."""
    spec = mujoco.MjSpec.from_file(str(_PANDA))
    spec.compiler.degree = False  # panda.xml gives joint ranges in radians but has no <compiler angle>
    spec.option.timestep = 0.005
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.iterations = 5
    spec.option.ls_iterations = 8
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    spec.add_numeric(name="max_contact_points", data=[24])
    # Nothing touches the finger pads in these tests. Their condim-4 (torsional friction) contact
    # group makes MJX-JAX on a 2-core CPU run this tiny scene many times slower (minutes per few
    # substeps), so the parity scene gives them condim 3; box/table contacts are unchanged.
    for g in spec.geoms:
        if g.name in ("left_pad", "right_pad"):
            g.condim = 3
    G, O, S = mujoco.mjtGeom, mujoco.mjtObj, mujoco.mjtSensor
    wb = spec.worldbody
    wb.add_geom(name="table", type=G.mjGEOM_PLANE, size=[1, 1, 0.01], contype=1, conaffinity=6)
    for i, (x, y) in enumerate(_BOX_XY):
        box = wb.add_body(name=f"box{i}", pos=[x, y, _BOX_HALF])
        box.add_freejoint(name=f"box{i}_free")
        box.add_geom(name=f"box{i}_geom", type=G.mjGEOM_BOX, size=[_BOX_HALF] * 3, mass=0.1,
                     contype=2, conaffinity=7)
    tray = wb.add_body(name="tray", pos=list(_TRAY_POS), mocap=True)
    tray.add_geom(name="tray_geom", type=G.mjGEOM_BOX, size=list(_TRAY_HALF), contype=1, conaffinity=6)
    tray.add_site(name="tray_top", pos=[0, 0, _TRAY_HALF[2]])

    def sensor(name, stype, otype, obj):
        spec.add_sensor(name=name, type=stype, objtype=otype, objname=obj)

    for i in range(2):
        sensor(f"box{i}_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_XBODY, f"box{i}")
        sensor(f"box{i}_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_XBODY, f"box{i}")
    sensor("tcp_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_SITE, "tcp")
    sensor("hand_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_XBODY, "hand")
    sensor("tray_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_XBODY, "tray")
    sensor("tray_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_XBODY, "tray")
    sensor("tray_top_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_SITE, "tray_top")
    sensor("joint1_pos", S.mjSENS_JOINTPOS, O.mjOBJ_JOINT, "joint1")
    sensor("box0_linvel", S.mjSENS_FRAMELINVEL, O.mjOBJ_XBODY, "box0")
    sensor("tcp_angvel", S.mjSENS_FRAMEANGVEL, O.mjOBJ_SITE, "tcp")
    sensor("joint4_vel", S.mjSENS_JOINTVEL, O.mjOBJ_JOINT, "joint4")
    return spec.compile()


def _qpos_home(m: mujoco.MjModel) -> np.ndarray:
    q = m.qpos0.copy()  # boxes at their body pos, resting on the floor
    q[:7] = _HOME
    q[7:9] = _GRIP_OPEN
    return q


def _hold(nworld: int, arm: np.ndarray = _HOME) -> np.ndarray:
    """Position targets [W, nu] holding the arm at ``arm`` ([7] or [W, 7] rad), gripper open."""
    arm = np.broadcast_to(arm, (nworld, 7))
    return np.concatenate([arm, np.full((nworld, 1), _GRIP_OPEN)], axis=1)


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _init(m: mujoco.MjModel, nworld: int, tray_xy=None, tray_yaw=None) -> SimInit:
    """Home pose in every world; optional per-world tray position (x, y) and yaw."""
    base = default_init(m, nworld, _qpos_home(m))
    pos, quat = base.mocap_pos.copy(), base.mocap_quat.copy()
    if tray_xy is not None:
        pos[:, 0, :2] = tray_xy
    if tray_yaw is not None:
        quat[:, 0] = [_yaw_quat(a) for a in tray_yaw]
    return SimInit(qpos=base.qpos, mocap_pos=pos, mocap_quat=quat, ctrl=_hold(nworld))


def _rot_z(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v [3] by each unit quaternion of quat [W, 4] (w, x, y, z) -> [W, 3]."""
    out = np.empty((len(quat), 3))
    for k, q in enumerate(quat):
        mujoco.mju_rotVecQuat(out[k], v, q)
    return out


def _assert_close(actual, expected, name: str, tol: float = _TOLERANCE) -> None:
    """Fail naming the field and the worst error when |actual - expected| > tol anywhere."""
    a, e = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    assert a.shape == e.shape, f"{name}: shape {a.shape} != {e.shape}"
    err = np.abs(a - e)
    worst = float(np.nanmax(err)) if err.size else 0.0
    assert np.all(err <= tol), f"{name}: max |difference| {worst:.3g} > {tol:.3g}"


def _read(engine, sim, name: str) -> np.ndarray:
    return np.asarray(engine.sensordata(sim))[:, sensor_slices(engine.model)[name]]


# --------------------------------------------------------------------------- shared helpers


def test_sensor_slices_map_names_into_sensordata():
    """sensor_slices gives each sensor its adr:adr+dim slice, covering sensordata without overlap."""
    m = _scene()
    sl = sensor_slices(m)
    assert sl["box0_pos"] == slice(0, 3) and sl["box0_quat"] == slice(3, 7)
    assert sl["joint1_pos"].stop - sl["joint1_pos"].start == 1
    assert sum(s.stop - s.start for s in sl.values()) == m.nsensordata


def test_make_engine_rejects_unknown_name_listing_known_ones():
    """An unknown engine name raises ValueError naming it and listing every registered engine."""
    with pytest.raises(ValueError, match="unknown engine 'warp'") as err:
        make_engine("warp", _scene(), 2)
    for name in ENGINES:
        assert name in str(err.value)


def test_make_engine_builds_a_protocol_engine_and_default_follows_backend():
    """make_engine('cpu') returns an Engine; default_engine_name is 'cpu' without a GPU/TPU."""
    import jax

    eng = make_engine("cpu", _scene(), 3, nthread=2)
    assert isinstance(eng, Engine) and eng.name == "cpu" and eng.nworld == 3
    expected = "mjx" if jax.default_backend() in ("gpu", "cuda", "rocm", "tpu") else "cpu"
    assert default_engine_name() == expected
    with pytest.raises(ValueError, match="nworld"):
        make_engine("cpu", _scene(), 0)


def test_engine_copies_model_and_disables_autoreset():
    """The engine steps its own copy of the model, with MuJoCo's silent auto-reset turned off."""
    m = _scene()
    eng = CpuEngine(m, 1)
    assert eng.model is not m
    assert eng.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
    assert not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET


# --------------------------------------------------------------------------- cpu engine


def test_cpu_rest_stays_finite_and_boxes_stay_on_floor():
    """2 s at rest from the spawn: every world finite, boxes on the floor where they were put."""
    m, W = _scene(), 4
    eng = CpuEngine(m, W, nthread=2)
    sim = eng.reset(_init(m, W))
    for _ in range(80):  # 80 x 5 x 5 ms = 2 s
        sim = eng.step(sim, _hold(W), _NSUB)
    assert eng.is_finite(sim).all()
    np.testing.assert_allclose(eng.time(sim), 2.0, atol=1e-9)
    for i, (x, y) in enumerate(_BOX_XY):
        pos = _read(eng, sim, f"box{i}_pos")
        _assert_close(pos[:, :2], np.tile([x, y], (W, 1)), f"box{i} xy drift")
        assert np.all(np.abs(pos[:, 2] - _BOX_HALF) < 1e-3), f"box{i} z {pos[:, 2]}"
        _assert_close(np.abs(_read(eng, sim, f"box{i}_quat")[:, 0]), np.ones(W), f"box{i} tilt", 1e-4)


def test_cpu_step_matches_sequential_mj_step():
    """One step call = nsub mj_step calls: same final state, sensordata of the last substep."""
    m = _scene()
    eng = CpuEngine(m, 1, nthread=1)
    init = _init(m, 1)
    sim = eng.reset(init)
    d = mujoco.MjData(eng.model)
    d.qpos[:], d.ctrl[:] = init.qpos[0], init.ctrl[0]
    mujoco.mj_forward(eng.model, d)
    _assert_close(eng.sensordata(sim), d.sensordata[None], "sensordata after reset", 1e-12)
    rng = np.random.default_rng(0)
    for k in range(10):
        ctrl = _hold(1, _HOME + 0.2 * rng.standard_normal(7))
        sim = eng.step(sim, ctrl, 4)
        d.ctrl[:] = ctrl[0]
        for _ in range(4):
            mujoco.mj_step(eng.model, d)
        # rollout zeroes the solver warm start at each call; with Newton that costs ~1e-9
        _assert_close(eng.qpos(sim), d.qpos[None], f"qpos after call {k}", 1e-6)
        _assert_close(eng.qvel(sim), d.qvel[None], f"qvel after call {k}", 1e-5)
        _assert_close(eng.sensordata(sim), d.sensordata[None], f"sensordata after call {k}", 1e-6)
        _assert_close(eng.time(sim), [d.time], "time", 1e-12)
    state = np.empty(mujoco.mj_stateSize(eng.model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(eng.model, d, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    _assert_close(eng.full_state(sim), state[None], "full_state", 1e-5)


def test_cpu_reset_where_changes_only_masked_worlds():
    """reset_where resets the masked worlds to init and leaves the others bit-for-bit unchanged."""
    m, W = _scene(), 4
    eng = CpuEngine(m, W, nthread=2)
    sim = eng.reset(_init(m, W))
    wave = _hold(W, _HOME + np.array([0.3, 0.2, 0, -0.2, 0, 0.2, 0]))
    for _ in range(8):
        sim = eng.step(sim, wave, _NSUB)
    before = eng.full_state(sim)
    mask = np.array([True, False, True, False])
    init = _init(m, W, tray_xy=np.tile([0.3, -0.3], (W, 1)))
    fresh = eng.reset(init)
    after = eng.reset_where(sim, mask, init)
    np.testing.assert_array_equal(eng.full_state(after)[~mask], before[~mask])
    np.testing.assert_array_equal(eng.sensordata(after)[~mask], eng.sensordata(sim)[~mask])
    np.testing.assert_array_equal(eng.full_state(after)[mask], eng.full_state(fresh)[mask])
    np.testing.assert_array_equal(eng.sensordata(after)[mask], eng.sensordata(fresh)[mask])
    np.testing.assert_array_equal(eng.mocap(after)[0][mask], init.mocap_pos[mask])
    np.testing.assert_array_equal(eng.mocap(after)[0][~mask], eng.mocap(sim)[0][~mask])
    np.testing.assert_allclose(eng.time(after), [0.0, 0.2, 0.0, 0.2], atol=1e-9)
    np.testing.assert_array_equal(eng.full_state(sim), before)  # the input sim is untouched


def test_cpu_mocap_pose_per_world_is_respected():
    """Each world's tray pose reaches its sensors and its collisions: a box rests on its tray."""
    m, W = _scene(), 3
    eng = CpuEngine(m, W, nthread=2)
    tray_xy = np.array([[0.35, 0.25], [0.45, 0.30], [0.40, 0.40]])
    yaw = np.array([0.0, 0.4, -0.8])
    init = _init(m, W, tray_xy=tray_xy, tray_yaw=yaw)
    qpos = init.qpos.copy()  # box0 spawned on top of its world's tray
    qpos[:, 9:11] = tray_xy
    qpos[:, 11] = 2 * _TRAY_HALF[2] + _BOX_HALF
    qpos[:, 12:16] = [_yaw_quat(a) for a in yaw]
    init = SimInit(qpos=qpos, mocap_pos=init.mocap_pos, mocap_quat=init.mocap_quat, ctrl=init.ctrl)
    sim = eng.reset(init)
    for t in range(2):
        pos, quat = eng.mocap(sim)
        np.testing.assert_array_equal(pos, init.mocap_pos)
        np.testing.assert_array_equal(quat, init.mocap_quat)
        _assert_close(_read(eng, sim, "tray_pos"), init.mocap_pos[:, 0], "tray_pos", 1e-12)
        _assert_close(_read(eng, sim, "tray_quat"), init.mocap_quat[:, 0], "tray_quat", 1e-12)
        top = init.mocap_pos[:, 0] + _rot_z(init.mocap_quat[:, 0], np.array([0, 0, _TRAY_HALF[2]]))
        _assert_close(_read(eng, sim, "tray_top_pos"), top, "tray_top_pos", 1e-12)
        for _ in range(40):  # 1 s
            sim = eng.step(sim, _hold(W), _NSUB)
    box = _read(eng, sim, "box0_pos")
    _assert_close(box[:, :2], tray_xy, "box0 xy on its tray", 2e-3)
    _assert_close(box[:, 2], np.full(W, 2 * _TRAY_HALF[2] + _BOX_HALF), "box0 z on its tray", 1e-3)


def test_cpu_is_finite_flags_blown_up_world_and_reset_where_repairs_it(tmp_path, monkeypatch):
    """A NaN world is reported by is_finite, does not disturb the others, and reset_where fixes it."""
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    m, W = _scene(), 2
    eng = CpuEngine(m, W, nthread=2)
    init = _init(m, W)
    bad_qvel = np.zeros((W, m.nv))
    bad_qvel[1, 9] = np.nan
    bad = SimInit(qpos=init.qpos, qvel=bad_qvel, mocap_pos=init.mocap_pos,
                  mocap_quat=init.mocap_quat, ctrl=init.ctrl)
    sim = eng.reset(bad)
    np.testing.assert_array_equal(eng.is_finite(sim), [True, False])
    for _ in range(4):
        sim = eng.step(sim, _hold(W), _NSUB)
    np.testing.assert_array_equal(eng.is_finite(sim), [True, False])
    np.testing.assert_allclose(eng.time(sim)[0], 0.1, atol=1e-9)
    sim = eng.reset_where(sim, ~eng.is_finite(sim), init)
    assert eng.is_finite(sim).all()
    sim = eng.step(sim, _hold(W), _NSUB)
    assert eng.is_finite(sim).all()
    np.testing.assert_allclose(eng.time(sim), [0.125, 0.025], atol=1e-9)


@pytest.mark.parametrize("field", ["qpos", "qpos_huge", "ctrl", "mocap_pos", "blows_up"])
def test_cpu_never_steps_an_invalid_world(field, tmp_path, monkeypatch):
    """A world with a NaN arm pose (the state that crashed MuJoCo 4.1's capsule-box collider), a qpos
    beyond mjMAXVAL, a NaN ctrl, a NaN mocap pose, or one that blows up in its first step (arm speed
    1e9 rad/s, valid until integrated) is held back: it keeps its state, reads as not finite, the
    other world steps on bit-exact as if alone, and reset_where repairs it."""
    monkeypatch.chdir(tmp_path)
    m, W = _scene(), 2
    eng = CpuEngine(m, W, nthread=2)
    init = _init(m, W)
    q, mpos, ctrl = init.qpos.copy(), init.mocap_pos.copy(), _hold(W)
    if field == "qpos":
        q[1, 0] = np.nan                     # arm joint 1: every link capsule pose becomes NaN
    elif field == "qpos_huge":
        q[1, 9] = 1e11
    elif field == "mocap_pos":
        mpos[1, 0, 0] = np.nan
    v = np.zeros((W, m.nv))
    if field == "blows_up":
        v[1, 0] = 1e9
    sim = eng.reset(SimInit(qpos=q, qvel=v, mocap_pos=mpos, mocap_quat=init.mocap_quat, ctrl=init.ctrl))
    good = CpuEngine(m, 1, nthread=1)
    ref = good.reset(SimInit(qpos=init.qpos[:1], mocap_pos=init.mocap_pos[:1],
                             mocap_quat=init.mocap_quat[:1], ctrl=init.ctrl[:1]))
    if field == "ctrl":
        ctrl[1, 0] = np.nan
    if field == "blows_up":
        sim = eng.step(sim, ctrl, _NSUB)
        ref = good.step(ref, _hold(1), _NSUB)
        assert not eng.is_finite(sim)[1] and np.abs(eng.qpos(sim)[1]).max() > 1e10
    held = sim.state[1].copy()
    for _ in range(4 - (field == "blows_up")):
        sim = eng.step(sim, ctrl, _NSUB)
        ref = good.step(ref, _hold(1), _NSUB)
    np.testing.assert_array_equal(eng.is_finite(sim), [True, False])
    np.testing.assert_array_equal(sim.state[0], ref.state[0])        # bit-exact, as if alone
    if field != "ctrl":
        np.testing.assert_array_equal(sim.state[1], held)            # never stepped
    sim = eng.reset_where(sim, ~eng.is_finite(sim), init)
    sim = eng.step(sim, _hold(W), _NSUB)
    assert eng.is_finite(sim).all()
    np.testing.assert_allclose(eng.time(sim), [0.125, 0.025], atol=1e-9)


def test_cpu_nan_world_does_not_kill_the_process(tmp_path):
    """In a child process on the installed MuJoCo, the scenario that segfaulted MuJoCo 4.1.0: a world
    with a NaN velocity (its next step makes qpos NaN, and the step after that crashed in the
    capsule-box collider). 20 control steps must neither crash nor disturb the other world."""
    code = textwrap.dedent(f"""
        import sys, numpy as np
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_engines import _scene, _init, _hold, _NSUB
        from radar_mjx.envs.engines import CpuEngine, SimInit
        m, W = _scene(), 2
        eng = CpuEngine(m, W, nthread=2)
        init = _init(m, W)
        v = np.zeros((W, m.nv)); v[1, 0] = np.nan
        sim = eng.reset(SimInit(qpos=init.qpos, qvel=v, mocap_pos=init.mocap_pos,
                                mocap_quat=init.mocap_quat, ctrl=init.ctrl))
        for _ in range(20):
            sim = eng.step(sim, _hold(W), _NSUB)
        assert list(eng.is_finite(sim)) == [True, False]
        print("contained", eng.time(sim)[0])
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                         timeout=300)
    assert res.returncode == 0, f"exit {res.returncode}: {res.stderr[-1500:]}"
    assert "contained 0.5" in res.stdout


def test_cpu_rejects_bad_shapes_naming_the_field():
    """reset and step check shapes and name the offending input."""
    m = _scene()
    eng = CpuEngine(m, 2, nthread=1)
    with pytest.raises(ValueError, match="SimInit.qpos"):
        eng.reset(SimInit(qpos=np.zeros((3, m.nq))))
    sim = eng.reset(SimInit(qpos=np.tile(_qpos_home(m), (2, 1))))  # defaults fill the rest
    with pytest.raises(ValueError, match="ctrl"):
        eng.step(sim, np.zeros((2, m.nu + 1)), 1)
    with pytest.raises(ValueError, match="nsub"):
        eng.step(sim, _hold(2), 0)


# --------------------------------------------------------------------------- mjx engine


def test_importing_mjx_keeps_stdout_for_the_commands_json():
    """mujoco-mjx prints "Failed to import warp" on stdout when Warp is absent; our import keeps
    stdout to what the program itself prints (the CLI's last stdout line is JSON)."""
    code = "from radar_mjx.envs.engine_base import import_mjx; print(import_mjx().__name__)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == "mujoco.mjx\n"


def test_mjx_refuses_unsupported_sensor_naming_it():
    """Building the mjx engine on a model with a sensor MJX cannot compute fails, naming it."""
    pytest.importorskip("mujoco.mjx")
    from radar_mjx.envs.engines import MjxEngine

    spec = mujoco.MjSpec.from_string(
        "<mujoco><worldbody><geom name='a' size='.1'/><body pos='1 0 0'><freejoint/>"
        "<geom name='b' size='.1'/></body></worldbody></mujoco>"
    )
    spec.add_sensor(name="gap", type=mujoco.mjtSensor.mjSENS_GEOMDIST, objtype=mujoco.mjtObj.mjOBJ_GEOM,
                    objname="a", reftype=mujoco.mjtObj.mjOBJ_GEOM, refname="b")
    with pytest.raises(NotImplementedError, match="'gap'.*GEOMDIST"):
        MjxEngine(spec.compile(), 2)


# Two free balls on the table (one dropped from 2 cm), a slider driven by a position servo, a mocap tray:
# contacts, an actuator, mocap and sensors at a fraction of the Panda scene's MJX compile (spheres on a
# plane only: box contacts doubled the compile here).
_SMALL_XML = """<mujoco><option timestep="0.005" integrator="implicitfast" iterations="5" ls_iterations="8"/>
<worldbody><geom name="table" type="plane" size="1 1 .01"/>
<body name="ball0" pos="0.5 -0.1 0.045"><freejoint/><geom type="sphere" size=".025" mass=".1"/></body>
<body name="ball1" pos="0.5 0.1 0.025"><freejoint/><geom type="sphere" size=".025" mass=".1"/></body>
<body name="slider" pos="0.3 0 0.03"><joint name="slide" type="slide" axis="1 0 0" range="-0.2 0.3"/>
<geom type="sphere" size=".02" mass=".5" contype="0" conaffinity="0"/></body>
<body name="tray" pos="0.4 0.3 0.02" mocap="true"><geom type="box" size=".06 .06 .02" contype="0" conaffinity="0"/>
</body></worldbody>
<actuator><position name="push" joint="slide" kp="200" kv="20"/></actuator>
<sensor><framepos name="ball0_pos" objtype="xbody" objname="ball0"/><framepos name="ball1_pos" objtype="xbody"
objname="ball1"/><framepos name="tray_pos" objtype="xbody" objname="tray"/><jointpos name="slide_pos" joint="slide"/>
</sensor></mujoco>"""


def test_mjx_matches_cpu_on_a_small_scene():
    """The default suite's MJX parity check (the Panda scene's below is marked slow): over 40 substeps
    with a different servo target per world, cpu and mjx agree within _TOLERANCE on sensors, qpos and
    time; reset_where resets only the masked world, as on cpu."""
    pytest.importorskip("mujoco.mjx")
    m, W = mujoco.MjModel.from_xml_string(_SMALL_XML), 2
    mj, cpu = make_engine("mjx", m, W), CpuEngine(m, W, nthread=2)
    base = default_init(m, W, m.qpos0.copy())
    pos = base.mocap_pos.copy()
    pos[1, 0, :2] = (0.45, 0.25)                                  # the worlds' trays differ
    init = SimInit(qpos=base.qpos, mocap_pos=pos, mocap_quat=base.mocap_quat, ctrl=np.zeros((W, m.nu)))
    s_mjx, s_cpu = mj.reset(init), cpu.reset(init)
    q0, swing = np.asarray(cpu.qpos(s_cpu)), np.zeros(W)
    for k in range(40 // _NSUB):
        ctrl = np.array([[0.1], [0.15]]) * np.sin(np.pi * (k + 1) / 8)
        s_mjx, s_cpu = mj.step(s_mjx, ctrl, _NSUB), cpu.step(s_cpu, ctrl, _NSUB)
        swing = np.maximum(swing, np.abs(np.asarray(cpu.qpos(s_cpu))[:, -1] - q0[:, -1]))
        _assert_close(mj.sensordata(s_mjx), cpu.sensordata(s_cpu), f"sensordata at step {k}")
        _assert_close(mj.qpos(s_mjx), cpu.qpos(s_cpu), f"qpos at step {k}")
        _assert_close(mj.time(s_mjx), cpu.time(s_cpu), f"time at step {k}", 1e-5)
    assert np.asarray(mj.is_finite(s_mjx)).all()
    _assert_close(np.asarray(mj.mocap(s_mjx)[0]), pos, "mocap_pos", 1e-6)
    # the slider swung and the dropped ball fell, or the comparison proves little
    fell = q0[:, 2] - np.asarray(cpu.qpos(s_cpu))[:, 2]
    assert np.all(swing > 0.01) and fell[0] > 0.015, (swing, fell)
    mask = np.array([True, False])
    r_mjx, r_cpu = mj.reset_where(s_mjx, mask, init), cpu.reset_where(s_cpu, mask, init)
    _assert_close(mj.full_state(r_mjx)[1], mj.full_state(s_mjx)[1], "unmasked world", 0.0)
    _assert_close(mj.full_state(r_mjx)[:, : 1 + m.nq], cpu.full_state(r_cpu)[:, : 1 + m.nq],
                  "full_state after reset_where")


@pytest.fixture(scope="module")
def mjx_engine():
    pytest.importorskip("mujoco.mjx")
    return make_engine("mjx", _scene(), 2)


@pytest.mark.slow
def test_mjx_matches_cpu_on_the_same_controls(mjx_engine):
    """cpu and mjx agree within _TOLERANCE on boxes, TCP, hand and joints over 40 substeps."""
    m, W = _scene(), 2
    mj, cpu = mjx_engine, CpuEngine(m, W, nthread=2)
    assert isinstance(mj, Engine)
    init = _init(m, W, tray_xy=[[0.35, 0.3], [0.4, 0.35]], tray_yaw=[0.0, 0.5])
    s_mjx, s_cpu = mj.reset(init), cpu.reset(init)
    names = ["box0_pos", "box1_pos", "tcp_pos", "hand_pos", "tray_pos", "tray_top_pos", "joint1_pos"]
    for name in names:
        _assert_close(_read(mj, s_mjx, name), _read(cpu, s_cpu, name), f"{name} after reset")
    for k in range(40 // _NSUB):
        # Targets stay within reach of the servos' force limits: where an actuator saturates at its
        # forcerange, MuJoCo C drops its kv from the implicitfast damping and MJX-JAX does not, so
        # the engines then differ by design (~6% of a wrist's velocity change per substep).
        wave = np.array([0.1, 0.08, 0.08, -0.08, 0.0, 0.03, 0.0]) * np.sin(np.pi * (k + 1) / 8)
        ctrl = _hold(W, _HOME + wave * np.array([[1.0], [0.7]]))  # the two worlds move differently
        s_mjx, s_cpu = mj.step(s_mjx, ctrl, _NSUB), cpu.step(s_cpu, ctrl, _NSUB)
        for name in names:
            _assert_close(_read(mj, s_mjx, name), _read(cpu, s_cpu, name), f"{name} at step {k}")
        _assert_close(mj.qpos(s_mjx), cpu.qpos(s_cpu), f"qpos at step {k}")
        _assert_close(mj.time(s_mjx), cpu.time(s_cpu), f"time at step {k}", 1e-5)
    assert np.asarray(mj.is_finite(s_mjx)).all()
    _assert_close(mj.full_state(s_mjx)[:, : 1 + m.nq], cpu.full_state(s_cpu)[:, : 1 + m.nq],
                  "full_state time+qpos")
    for a, b, name in zip(mj.mocap(s_mjx), cpu.mocap(s_cpu), ("mocap_pos", "mocap_quat")):
        _assert_close(a, b, name, 1e-6)
    # the hand must really move, or the comparison above proves little
    moved = np.linalg.norm(_read(cpu, s_cpu, "tcp_pos") - _read(cpu, cpu.reset(init), "tcp_pos"), axis=1)
    assert np.all(moved > 0.02), f"tcp moved only {moved} m"

    # reset_where: world 0 back to init, world 1 untouched
    mask = np.array([True, False])
    r_mjx, r_cpu = mj.reset_where(s_mjx, mask, init), cpu.reset_where(s_cpu, mask, init)
    _assert_close(mj.full_state(r_mjx)[1], mj.full_state(s_mjx)[1], "unmasked world", 0.0)
    _assert_close(mj.full_state(r_mjx)[:, : 1 + m.nq], cpu.full_state(r_cpu)[:, : 1 + m.nq],
                  "full_state after reset_where")
    # one compiled physics program served reset and every step (the substep count is traced)
    s_mjx = mj.step(r_mjx, _hold(W), 3)
    assert mj._advance._cache_size() == 1
    assert np.asarray(mj.is_finite(s_mjx)).all()
