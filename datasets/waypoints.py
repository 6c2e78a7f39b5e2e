"""Waypoint extraction from a recorded trajectory, as Instant Policy does it.

`extract_waypoints(T_WE, grip, L)` picks L step indices of a demonstration, in this order:
  1. the first and the last step;
  2. every gripper change (the last step before the change and the first step after it): the
     command crossing half-open, or jumping by more than GRIP_JUMP (a partial opening such as
     the 0.3 before pinching a drawer's bar handle is a change too);
  3. "slow" steps: pose change to the next step (translation m + rotation rad) below
     `slow_tol`, more than `min_gap` steps from every waypoint chosen so far (never more
     than the L-slot budget left after 1-2);
  4. the remaining slots, spread over the segments between chosen waypoints in proportion
     to each segment's path length (translation + rotation), at evenly spaced arc length.
If 1-2 alone exceed L, gripper changes are thinned evenly (start and end are kept).
Both executors consume these waypoints. Pure numpy: it runs once per demo on the host.
"""

from __future__ import annotations

import numpy as np

from .rotations import rot_angle

SLOW_TOL = 3.5e-3
MIN_GAP = 5
GRIP_JUMP = 0.1    # of the command's 0 (closed) .. 1 (open) range, between two steps


def step_distances(T: np.ndarray) -> np.ndarray:
    """Pose change between consecutive steps [T-1]: translation (m) + rotation (rad)."""
    dp = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=-1)
    dr = rot_angle(T[:-1, :3, :3], T[1:, :3, :3])
    return dp + dr


def extract_waypoints(T_WE: np.ndarray, grip: np.ndarray, L: int = 10, *, slow_tol: float = SLOW_TOL,
                      min_gap: int = MIN_GAP) -> np.ndarray:
    """Indices [L] (sorted, int64) of the waypoints of a trajectory.

    Args:
      T_WE: [T, 4, 4] end-effector poses (world frame).
      grip: [T] gripper command, 0 closed .. 1 open (or -1 .. +1); a change is any step where it
        crosses half-open or moves by more than GRIP_JUMP of that range.
      L: number of waypoints (>= 2).
    """
    T_WE = np.asarray(T_WE, np.float64)
    n = T_WE.shape[0]
    if n < 2 or L < 2:
        raise ValueError(f"need at least 2 steps and L >= 2, got {n} steps, L={L}")
    g = np.asarray(grip, np.float64)
    g01 = g if g.min() >= 0 else (g + 1.0) / 2.0
    closed = g01 < 0.5
    jump = np.abs(np.diff(g01)) > GRIP_JUMP
    change = np.nonzero((closed[1:] != closed[:-1]) | jump)[0]          # change between i and i+1
    must = {0, n - 1}
    grip_idx = sorted({int(i) for c in change for i in (c, c + 1)})
    if len(must) + len(grip_idx) > L:
        keep = np.linspace(0, len(grip_idx) - 1, L - 2).round().astype(int)
        grip_idx = [grip_idx[k] for k in keep]
    chosen = sorted(must | set(grip_idx))

    d = step_distances(T_WE)
    slow = np.nonzero(d < slow_tol)[0]
    for i in slow:
        if len(chosen) >= L:
            break
        if min(abs(int(i) - c) for c in chosen) > min_gap:
            chosen = sorted(set(chosen) | {int(i)})

    # Fill the rest by path length, segment by segment.
    cum = np.concatenate([[0.0], np.cumsum(d)])
    while len(chosen) < L:
        segs = [(cum[b] - cum[a], a, b) for a, b in zip(chosen[:-1], chosen[1:]) if b - a > 1]
        if not segs:  # fewer distinct steps than L: repeat the last index
            chosen = chosen + [chosen[-1]] * (L - len(chosen))
            break
        length, a, b = max(segs)
        if length <= 0:
            mid = (a + b) // 2
        else:
            target = cum[a] + length / 2
            mid = int(np.clip(np.searchsorted(cum, target), a + 1, b - 1))
        chosen = sorted(set(chosen) | {mid}) if mid not in chosen else chosen + [mid]
        chosen = sorted(chosen)
    return np.asarray(sorted(chosen)[:L], np.int64)
