"""Panda FK (envs/kinematics.py) against a reference Panda and MuJoCo C; rotation helpers (envs/math.py)."""

import functools
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from radar_mjx.envs import kinematics
from radar_mjx.envs import math as rm

_PANDA_XML = pathlib.Path(kinematics.__file__).parent / "assets" / "panda.xml"
_TOLERANCE = 1e-5  # float32 FK vs MuJoCo's float64 (m, and unitless for rotation entries)


def _load_panda(degree: bool = False) -> mujoco.MjModel:
    """panda.xml compiled with angles in radians (its ranges are written in radians)."""
    spec = mujoco.MjSpec.from_file(str(_PANDA_XML))
    spec.compiler.degree = degree
    return spec.compile()


def _assert_eq(a, b, name: str, tol: float = _TOLERANCE):
    a, b = np.asarray(a), np.asarray(b)
    err = np.max(np.abs(a - b))
    assert err < tol, f"{name}: max abs error {err:.3g} >= {tol:.3g}\n got {a}\n want {b}"


@pytest.fixture(scope="module")
def model():
    return _load_panda()


@pytest.fixture(scope="module")
def chain(model):
    return kinematics.ArmChain.from_model(model)


# Hand body world pose from an independent reference Panda model (MuJoCo), computed once.
_REFERENCE = [
    ([0.0, 0.3, 0.0, -1.57079, 0.0, 2.0, -0.7853],
     (0.664483, 0.0, 0.481075), (0.045649, 0.705666, 0.705597, 0.045653)),
    ([0.5, -0.4, 0.3, -2.0, 0.2, 1.6, 0.4],
     (0.270481, 0.340818, 0.611323), (-0.039923, 0.837165, 0.54526, -0.015878)),
    ([-1.0, 0.8, -0.5, -1.2, 1.0, 2.5, 1.5],
     (0.182582, -0.770773, 0.403916), (-0.124677, 0.246255, -0.895397, 0.349397)),
]


@functools.partial(jax.jit, static_argnums=0)
def _hand_pose_quat(chain, q):
    T = kinematics.fk_hand(chain, q)
    return T, rm.mat_to_quat(T[:3, :3])


@pytest.mark.parametrize("q, pos, quat", _REFERENCE)
def test_fk_hand_matches_reference_panda(chain, q, pos, quat):
    """fk_hand reproduces the reference Panda's hand pose (position m, quaternion up to sign)."""
    T, got = _hand_pose_quat(chain, jnp.asarray(q, jnp.float32))
    _assert_eq(T[:3, 3], pos, "hand pos")
    got = np.asarray(got)
    want = np.asarray(quat)
    got = got if np.dot(got, want) >= 0 else -got
    _assert_eq(got, want, "hand quat")


def test_fk_matches_mujoco_kinematics(model, chain):
    """fk / fk_all equal mj_kinematics site_xpos/site_xmat of tcp and body xpos/xmat for random q."""
    d = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    qs = rng.uniform(chain.jnt_range[:, 0], chain.jnt_range[:, 1], size=(16, 7))
    T_tcp = np.asarray(jax.jit(jax.vmap(lambda q: kinematics.fk(chain, q)))(qs.astype(np.float32)))
    T_all = np.asarray(jax.jit(jax.vmap(lambda q: kinematics.fk_all(chain, q)))(qs.astype(np.float32)))
    bodies = [model.body(n).id for n in kinematics.ARM_BODIES]
    site = model.site("tcp").id
    for k, q in enumerate(qs):
        d.qpos[:] = model.qpos0
        d.qpos[chain.qpos_adr] = q
        mujoco.mj_kinematics(model, d)
        _assert_eq(T_tcp[k, :3, 3], d.site_xpos[site], f"tcp pos, q={q}")
        _assert_eq(T_tcp[k, :3, :3], d.site_xmat[site].reshape(3, 3), f"tcp rot, q={q}")
        _assert_eq(T_all[k, :8, :3, 3], d.xpos[bodies], f"body pos, q={q}")
        _assert_eq(T_all[k, :8, :3, :3], d.xmat[bodies].reshape(-1, 3, 3), f"body rot, q={q}")
        _assert_eq(T_all[k, 8], T_tcp[k], "fk_all[8] vs fk")


def test_jacobian_matches_mujoco_and_jacfwd(model, chain):
    """jacobian equals mj_jacSite of tcp, and its linear rows equal jacfwd of the fk position."""
    d = mujoco.MjData(model)
    site = model.site("tcp").id
    rng = np.random.default_rng(1)
    jac_pos = jax.jit(jax.jacfwd(lambda q: kinematics.fk(chain, q)[:3, 3]))
    jac = jax.jit(lambda q: kinematics.jacobian(chain, q))
    for q in rng.uniform(chain.jnt_range[:, 0], chain.jnt_range[:, 1], size=(4, 7)):
        d.qpos[chain.qpos_adr] = q
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        mujoco.mj_jacSite(model, d, jp, jr, site)
        T, J = jac(jnp.asarray(q, jnp.float32))
        _assert_eq(J[:3], jp[:, chain.dof_adr], "J linear")
        _assert_eq(J[3:], jr[:, chain.dof_adr], "J angular")
        _assert_eq(J[:3], jac_pos(jnp.asarray(q, jnp.float32)), "J linear vs jacfwd", 1e-4)


def test_from_model_reads_static_chain(chain):
    """from_model reads addresses, radian limits, the tcp offset and q_home from panda.xml."""
    np.testing.assert_array_equal(chain.qpos_adr, np.arange(7))
    np.testing.assert_array_equal(chain.dof_adr, np.arange(7))
    _assert_eq(chain.jnt_range[3], (-3.0718, -0.0698), "joint4 range")
    _assert_eq(chain.tcp_pos, (0.0, 0.0, 0.1034), "tcp pos")
    _assert_eq(chain.q_home, kinematics.Q_HOME, "q_home")
    assert chain == kinematics.ArmChain.from_model(_load_panda()) and hash(chain) == hash(
        kinematics.ArmChain.from_model(_load_panda())), "equal models give equal (static) chains"


def test_from_model_refuses_degree_compiled_ranges():
    """A model compiled with angle="degree" (ranges shrunk 57x) is refused, naming the fix."""
    with pytest.raises(ValueError, match='angle="radian"'):
        kinematics.ArmChain.from_model(_load_panda(degree=True))


def test_from_model_in_bigger_scene(tmp_path):
    """In a scene with a free body first and a mounted base, addresses shift and fk still matches."""
    scene = f"""
    <mujoco>
      <compiler angle="radian"/>
      <worldbody>
        <body name="block" pos="0.5 0 0.05"><freejoint/><geom type="box" size="0.02 0.02 0.02"/></body>
      </worldbody>
      <include file="{_PANDA_XML}"/>
    </mujoco>"""
    path = tmp_path / "scene.xml"
    path.write_text(scene)
    spec = mujoco.MjSpec.from_file(str(path))
    spec.body("link0").pos = [0.1, -0.2, 0.05]
    spec.body("link0").quat = [np.cos(0.2), 0.0, 0.0, np.sin(0.2)]
    m = spec.compile()
    chain = kinematics.ArmChain.from_model(m)
    np.testing.assert_array_equal(chain.qpos_adr, 7 + np.arange(7))
    np.testing.assert_array_equal(chain.dof_adr, 6 + np.arange(7))
    d = mujoco.MjData(m)
    q = np.array([0.5, -0.4, 0.3, -2.0, 0.2, 1.6, 0.4])
    d.qpos[chain.qpos_adr] = q
    mujoco.mj_kinematics(m, d)
    T = jax.jit(kinematics.fk, static_argnums=0)(chain, jnp.asarray(q, jnp.float32))
    _assert_eq(T[:3, 3], d.site("tcp").xpos, "tcp pos in scene")
    _assert_eq(T[:3, :3], d.site("tcp").xmat.reshape(3, 3), "tcp rot in scene")


def _random_axis_angles(rng, n):
    ax = rng.normal(size=(n, 3))
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    ang = np.concatenate([
        rng.uniform(0.0, np.pi, n - 3 * (n // 8)),
        np.full(n // 8, 1e-9),  # near 0
        np.abs(rng.normal(0.0, 1e-4, n // 8)),
        np.pi - np.abs(rng.normal(0.0, 1e-4, n // 8)),  # near pi
    ])
    return ax * ang[:, None], ang


def test_so3_log_exp_round_trip():
    """so3_log(so3_exp(w)) == w (< 1e-6, float64) for |w| in [0, pi), incl. near 0 and near pi."""
    rng = np.random.default_rng(0)
    w, _ = _random_axis_angles(rng, 4096)
    @jax.jit
    def round_trip(w):
        R = rm.so3_exp(w)
        rodrigues = rm.axis_angle_to_mat(w, jnp.linalg.norm(w, axis=-1))
        return R, rm.so3_log(R), rodrigues, rm.so3_exp(rm.so3_log(R))

    with jax.enable_x64(True):
        w64 = jnp.asarray(w, jnp.float64)
        R, log_R, rodrigues, _ = round_trip(w64)
        _assert_eq(log_R, w64, "so3_log(so3_exp(w)) float64", 1e-6)
        _assert_eq(rodrigues, R, "rodrigues vs exp", 1e-9)
    # float32 (what the IK runs in): exact up to the pi ambiguity, checked on the rotation itself.
    R32, _, _, back = round_trip(jnp.asarray(w, jnp.float32))
    _assert_eq(back, R32, "so3_exp(so3_log(R)) float32", 1e-6)


def test_quat_mat_round_trip_and_products():
    """mat_to_quat(quat_to_mat(q)) == +-q; quat_mul matches matrix products; pose_inv inverts."""
    rng = np.random.default_rng(1)
    q = rng.normal(size=(1000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[:4] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # 0 and pi rotations
    p = rng.normal(size=(500, 3))

    @jax.jit
    def check(q, p):
        a, b = q[:500], q[500:]
        T = rm.make_pose(rm.quat_to_mat(a), p)
        return dict(
            back=rm.mat_to_quat(rm.quat_to_mat(q)),
            mul=rm.quat_to_mat(rm.quat_mul(a, b)), mul_want=rm.quat_to_mat(a) @ rm.quat_to_mat(b),
            conj=rm.quat_to_mat(rm.quat_conj(a)), conj_want=jnp.swapaxes(rm.quat_to_mat(a), -1, -2),
            inv=rm.pose_inv(T) @ T, R7=rm.quat_to_mat(q[7]),
        )

    with jax.enable_x64(True):
        out = jax.tree.map(np.asarray, check(jnp.asarray(q), jnp.asarray(p)))
    sign = np.sign(np.sum(out["back"] * q, -1, keepdims=True))
    _assert_eq(out["back"] * sign, q, "mat_to_quat(quat_to_mat(q))", 1e-9)
    _assert_eq(out["mul"], out["mul_want"], "quat_mul", 1e-9)
    _assert_eq(out["conj"], out["conj_want"], "quat_conj", 1e-9)
    _assert_eq(out["inv"], np.broadcast_to(np.eye(4), out["inv"].shape), "pose_inv", 1e-9)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q[7])
    _assert_eq(out["R7"], m.reshape(3, 3), "quat_to_mat vs mju_quat2Mat", 1e-9)


def test_down_grasp_rotation_axes():
    """down_grasp_rotation(yaw): hand y = (cos, sin, 0), z = (0, 0, -1), x = y x z; [..., 3, 3] rotation."""
    yaw = jnp.linspace(-np.pi / 2, np.pi / 2, 7).reshape(7, 1)  # extra batch dim on purpose
    R = rm.down_grasp_rotation(yaw)
    assert R.shape == (7, 1, 3, 3)
    c, s = np.cos(np.asarray(yaw)), np.sin(np.asarray(yaw))
    _assert_eq(R[..., :, 1], np.stack([c, s, 0 * c], -1), "hand y")
    _assert_eq(R[..., :, 2], np.broadcast_to([0.0, 0.0, -1.0], R.shape[:-1]), "hand z")
    _assert_eq(R[..., :, 0], np.cross(R[..., :, 1], R[..., :, 2]), "hand x")
    _assert_eq(np.linalg.det(np.asarray(R)), 1.0, "det")
    _assert_eq(rm.yaw_to_mat(yaw) @ rm.down_grasp_rotation(0.0), R, "yaw_to_mat composes")
