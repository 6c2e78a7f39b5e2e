"""Contract tests for policy/geometry.py: SO(3) round trip, frames, Kabsch, interpolation."""

import jax
import jax.numpy as jnp
import numpy as np

from radar_mjx.policy import geometry as geo

# float32: rotations built from unit-norm vectors carry ~1e-7 rounding per entry.
_TOLERANCE = 2e-6


def _random_rotvecs(n, key, max_angle=np.pi):
    k1, k2 = jax.random.split(key)
    axis = jax.random.normal(k1, (n, 3))
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * jax.random.uniform(k2, (n, 1), minval=0.0, maxval=max_angle)


def test_so3_log_exp_round_trip():
    """exp(log(R)) = R and log(exp(w)) = w for angles from 0 to just below pi, and near zero."""
    w = jnp.concatenate([_random_rotvecs(256, jax.random.PRNGKey(0), 3.1),
                         _random_rotvecs(16, jax.random.PRNGKey(1), 1e-4), jnp.zeros((1, 3))])
    R = geo.so3_exp(w)
    np.testing.assert_allclose(geo.so3_exp(geo.so3_log(R)), R, atol=_TOLERANCE)
    np.testing.assert_allclose(geo.so3_log(R), w, atol=1e-5)


def test_to_frame_is_the_exact_inverse():
    """to_frame(transform(T, p), T) = p, i.e. R^T (p - t), not R^T p - t."""
    T = geo.vec_to_pose(jnp.array([0.3, -0.2, 0.5, 0.4, -1.0, 2.0]))
    p = jax.random.normal(jax.random.PRNGKey(0), (10, 3))
    np.testing.assert_allclose(geo.to_frame(geo.transform(T, p), T), p, atol=1e-5)


def test_kabsch_recovers_the_transform_of_the_keypoints():
    """Kabsch of the (coplanar) gripper keypoints and their image gives back the rigid transform."""
    v = jnp.concatenate([jax.random.normal(jax.random.PRNGKey(2), (32, 3)) * 0.05,
                         _random_rotvecs(32, jax.random.PRNGKey(3))], -1)
    T = geo.vec_to_pose(v)
    kp = jnp.broadcast_to(jnp.asarray(geo.GRIPPER_KEYPOINTS), (32, 6, 3))
    T_hat = geo.kabsch(kp, geo.transform(T, kp))
    np.testing.assert_allclose(T_hat, T, atol=1e-5)


def test_interpolate_endpoints_and_midpoint():
    """u = 0 and 1 give the end poses; u = 0.5 halves translation and rotation angle."""
    T0 = geo.vec_to_pose(jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    T1 = geo.vec_to_pose(jnp.array([0.1, 0.0, 0.0, 0.0, 0.0, 1.0]))
    np.testing.assert_allclose(geo.interpolate(T0, T1, jnp.array(0.0)), T0, atol=1e-6)
    np.testing.assert_allclose(geo.interpolate(T0, T1, jnp.array(1.0)), T1, atol=1e-6)
    mid = geo.interpolate(T0, T1, jnp.array(0.5))
    np.testing.assert_allclose(geo.pose_to_vec(mid), [0.05, 0, 0, 0, 0, 0.5], atol=1e-6)
