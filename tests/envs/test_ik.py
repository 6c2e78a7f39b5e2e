"""Panda tcp IK (envs/ik.py): reaches tabletop targets, respects limits, batches like per-world calls.

Every batched call uses W = 64 worlds, so `solve_batch` compiles once for the whole module.
"""

import itertools
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from radar_mjx.envs import ik, kinematics
from radar_mjx.envs import math as rm

_PANDA_XML = pathlib.Path(kinematics.__file__).parent / "assets" / "panda.xml"
W = 64  # worlds per batched call
POS_TOL_M = 5e-3
ROT_TOL_RAD = np.deg2rad(2.0)
CALLS = 3  # warm-started solve_batch calls (20 iterations each), as the control loop makes


@pytest.fixture(scope="module")
def chain():
    spec = mujoco.MjSpec.from_file(str(_PANDA_XML))
    spec.compiler.degree = False  # panda.xml writes its joint ranges in radians
    return kinematics.ArmChain.from_model(spec.compile())


def _solve_from_home(chain, targets, calls=CALLS):
    """Runs solve_batch `calls` times warm-started from q_home on targets [N*W, 4, 4] (world)."""
    n = len(targets)
    assert n % W == 0
    q = np.tile(chain.q_home.astype(np.float32), (n, 1))
    out = []
    for k in range(0, n, W):
        qk, tk = q[k:k + W], jnp.asarray(targets[k:k + W], jnp.float32)
        for _ in range(calls):
            qk, pe, re = ik.solve_batch(chain, qk, tk)
        out.append((np.asarray(qk), np.asarray(pe), np.asarray(re)))
    return tuple(np.concatenate(x) for x in zip(*out))


def _in_limits(chain, q):
    return np.all((q >= chain.jnt_range[:, 0]) & (q <= chain.jnt_range[:, 1]) & np.isfinite(q))


def _random_tabletop_targets(chain, n, seed):
    """tcp poses [n, 4, 4] and their q [n, 7]: FK of uniform q in limits, kept if the tcp lies in
    the tabletop box x in [0.3, 0.7], y in [-0.35, 0.35], z in [0.02, 0.45] m, the gripper points
    down within 60 deg and the finger axis yaw is in [-90, 90] deg (the parallel gripper is
    symmetric under yaw + 180, so experts command yaw in that half)."""
    rng = np.random.default_rng(seed)
    qs = rng.uniform(chain.jnt_range[:, 0], chain.jnt_range[:, 1], size=(40000, 7)).astype(np.float32)
    T = np.asarray(jax.jit(jax.vmap(lambda q: kinematics.fk(chain, q)))(qs))
    p, z, y = T[:, :3, 3], T[:, :3, 2], T[:, :3, 1]
    keep = ((p[:, 0] > 0.3) & (p[:, 0] < 0.7) & (np.abs(p[:, 1]) < 0.35) & (p[:, 2] > 0.02)
            & (p[:, 2] < 0.45) & (z[:, 2] < -np.cos(np.deg2rad(60))) & (y[:, 0] >= 0))
    assert keep.sum() >= n, keep.sum()
    return T[keep][:n], qs[keep][:n]


def test_reaches_random_fk_targets_from_home(chain):
    """>= 97% of random reachable tabletop targets (FK of random q) are reached within 5 mm / 2 deg.

    Local IK from one seed cannot promise every branch of a 7-DoF arm: the misses (about 0.5% on
    large samples) are strongly tilted poses close to the base that need a fully folded elbow."""
    targets, _ = _random_tabletop_targets(chain, 2 * W, seed=0)
    q, pe, re = _solve_from_home(chain, targets)
    ok = (pe < POS_TOL_M) & (re < ROT_TOL_RAD)
    assert ok.mean() >= 0.97, f"reached {ok.mean():.3f}; misses pos {pe[~ok]} rot {re[~ok]}"
    assert _in_limits(chain, q)


def test_reaches_down_grasps_at_any_yaw_across_workspace(chain):
    """Every top-down grasp (hand z = -world z, yaw in [-90, 90] deg) over the table is reached.

    Box x in [0.3, 0.7], y in [-0.35, 0.35], z in [0.02, 0.30] m: above z ~0.33 m the far corners
    (radius 0.78 m) are out of the Panda's reach with the gripper vertical."""
    grid = np.array(list(itertools.product(
        [0.3, 0.5, 0.7], [-0.35, 0.0, 0.35], [0.02, 0.16, 0.30],
        [-np.pi / 2, -np.pi / 4, 0.0, np.pi / 4, np.pi / 2])))  # [135, 4]: x, y, z, yaw
    rng = np.random.default_rng(0)
    n_rand = 3 * W - len(grid)
    rand = np.stack([rng.uniform(0.3, 0.7, n_rand), rng.uniform(-0.35, 0.35, n_rand),
                     rng.uniform(0.02, 0.30, n_rand), rng.uniform(-np.pi / 2, np.pi / 2, n_rand)], -1)
    xyzy = np.concatenate([grid, rand]).astype(np.float32)
    targets = np.asarray(rm.make_pose(rm.down_grasp_rotation(xyzy[:, 3]), xyzy[:, :3]))
    q, pe, re = _solve_from_home(chain, targets)
    ok = (pe < POS_TOL_M) & (re < ROT_TOL_RAD)
    assert ok.all(), f"missed (x, y, z, yaw) {xyzy[~ok]}: pos {pe[~ok]} rot {re[~ok]}"
    assert _in_limits(chain, q)


def test_respects_joint_limits_for_unreachable_targets(chain):
    """Targets anywhere (most out of reach, random orientations) give finite q inside the limits."""
    rng = np.random.default_rng(2)
    p = rng.uniform(-1.5, 1.5, size=(W, 3)).astype(np.float32)
    quat = rng.normal(size=(W, 4)).astype(np.float32)
    targets = np.asarray(rm.make_pose(rm.quat_to_mat(quat), p))
    q, pe, re = _solve_from_home(chain, targets)
    assert _in_limits(chain, q)
    assert np.all(np.isfinite(pe)) and np.all(np.isfinite(re))


def test_solution_is_a_fixed_point(chain):
    """Warm-started at an exact solution, the null-space pull toward q_home leaves the tcp in place.

    Typical drift is ~1e-6 m; near the wrist singularity (joint6 ~ 0, sigma_min ~ 1e-3) DLS removes
    the pull's second-order drift slowly, so the bound there is 2 mm / 0.1 deg."""
    targets, q_true = _random_tabletop_targets(chain, W, seed=3)
    q, pe, re = ik.solve_batch(chain, q_true, jnp.asarray(targets))
    pe, re = np.asarray(pe), np.asarray(re)
    assert np.median(pe) < 1e-5 and np.median(re) < 1e-5, (np.median(pe), np.median(re))
    assert pe.max() < 2e-3 and re.max() < np.deg2rad(0.1), (pe.max(), re.max())
    assert _in_limits(chain, np.asarray(q))


def test_tracks_moving_target_with_one_call_per_step(chain):
    """A down-grasp target moving 1 cm per 20 ms step is tracked to < 1 mm with one call per step."""
    phase = np.linspace(0.0, 2 * np.pi, W, endpoint=False)
    q = np.tile(chain.q_home.astype(np.float32), (W, 1))
    worst = 0.0
    for t in range(40):
        ang = phase + t * 0.05  # 0.2 m radius * 0.05 rad = 1 cm per step
        pos = np.stack([0.5 + 0.15 * np.cos(ang), 0.2 * np.sin(ang), 0.15 + 0.1 * np.sin(2 * ang)], -1)
        yaw = 1.2 * np.sin(ang)
        targets = rm.make_pose(rm.down_grasp_rotation(jnp.asarray(yaw, jnp.float32)),
                               jnp.asarray(pos, jnp.float32))
        q, pe, re = ik.solve_batch(chain, q, targets)
        if t >= 2:  # the first calls move the arm from q_home onto the circle
            worst = max(worst, float(jnp.max(pe)))
            assert float(jnp.max(re)) < 1e-2
    assert worst < 1e-3, worst
    assert _in_limits(chain, np.asarray(q))


def test_batch_matches_per_world_calls(chain):
    """solve_batch over 64 worlds equals solve called world by world (same q, errors).

    Up to float32 reassociation: worlds still converging (20 iterations from a perturbed home) can
    differ by ~1e-4 rad; converged ones agree to ~1e-7."""
    targets, _ = _random_tabletop_targets(chain, W, seed=4)
    rng = np.random.default_rng(4)
    q_init = (chain.q_home + rng.normal(0.0, 0.2, size=(W, 7))).astype(np.float32)
    qb, peb, reb = ik.solve_batch(chain, q_init, jnp.asarray(targets, jnp.float32))
    one = jax.jit(ik.solve, static_argnums=0)
    for k in range(0, W, 4):
        qk, pek, rek = one(chain, jnp.asarray(q_init[k]), jnp.asarray(targets[k], jnp.float32))
        np.testing.assert_allclose(qb[k], qk, atol=1e-3, err_msg=f"world {k}: q")
        np.testing.assert_allclose(peb[k], pek, atol=1e-5, err_msg=f"world {k}: pos_err")
        np.testing.assert_allclose(reb[k], rek, atol=1e-4, err_msg=f"world {k}: rot_err")
