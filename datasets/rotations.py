"""Rotation helpers of the file side, in NumPy float64 (exact, no JAX: encoder processes import
only numpy). The device-side (JAX) helpers are radar_mjx.envs.math; these are their float64 twins
for what is written to and read from files. Quaternions are MuJoCo's (w, x, y, z) unless named xyzw.
"""

from __future__ import annotations

import numpy as np


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of unit quaternions q [..., 4] (w, x, y, z), not renormalized."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def mat_to_quat_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] -> unit quaternions [..., 4] (x, y, z, w), w >= 0."""
    m = R.reshape(-1, 3, 3)
    t = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Four candidate magnitudes (Shepperd): pick the largest for stability.
    cand = np.stack([1 + t, 1 + 2 * m[:, 0, 0] - t, 1 + 2 * m[:, 1, 1] - t,
                     1 + 2 * m[:, 2, 2] - t], -1)
    k = np.argmax(cand, -1)
    s = np.sqrt(np.maximum(cand[np.arange(len(k)), k], 1e-300))
    q = np.empty((len(k), 4))  # w, x, y, z
    d = {  # for each branch, the other three components x 4 s
        0: (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]),
        1: (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]),
        2: (m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], m[:, 1, 2] + m[:, 2, 1]),
        3: (m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]),
    }
    others = {0: (1, 2, 3), 1: (0, 2, 3), 2: (0, 1, 3), 3: (0, 1, 2)}
    for b in range(4):
        sel = k == b
        if not sel.any():
            continue
        q[sel, b] = 0.5 * s[sel]
        for j, num in zip(others[b], d[b]):
            q[sel, j] = num[sel] / (2 * s[sel])
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q[:, [1, 2, 3, 0]].reshape(R.shape[:-2] + (4,))


def rot_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) between rotations Ra, Rb [..., 3, 3]."""
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))
