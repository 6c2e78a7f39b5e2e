"""Waypoint extraction on hand-made trajectories."""

import numpy as np
import pytest

from radar_mjx.datasets.waypoints import extract_waypoints


def _line(n, speed=0.01):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = speed * np.arange(n)
    return T


def test_straight_line_is_spread_by_path_length():
    """No gripper change, constant speed: start, end and evenly spaced fill."""
    idx = extract_waypoints(_line(101), np.ones(101), L=5)
    assert idx.tolist() == [0, 25, 50, 75, 100]


def test_gripper_change_steps_are_kept():
    """Both sides of a gripper change are waypoints."""
    g = np.ones(80)
    g[30:] = 0.0
    idx = extract_waypoints(_line(80), g, L=10)
    assert {0, 29, 30, 79} <= set(idx.tolist())
    assert len(idx) == 10 and np.all(np.diff(idx) >= 0)


def test_partial_opening_changes_are_kept():
    """A release to a partial opening (0.3, below half-open: the fingers around a drawer's bar) is a
    gripper change, as is the jump to it from fully open; a slow ramp crossing half-open still is."""
    g = np.ones(120)
    g[10:40] = 0.3
    g[40:90] = 0.0
    g[90:] = 0.3
    idx = extract_waypoints(_line(120), g, L=12)
    assert {9, 10, 39, 40, 89, 90} <= set(idx.tolist()), idx
    ramp = np.clip(np.linspace(1.2, -0.2, 120), 0, 1)          # 0.012 per step, crosses 0.5 at step 60
    idx = extract_waypoints(_line(120), ramp, L=6)
    assert {59, 60} <= set(idx.tolist()), idx


def test_slow_pause_becomes_a_waypoint():
    """A pause away from other waypoints is picked as a slow point."""
    x = np.concatenate([np.linspace(0, 0.3, 40), np.full(20, 0.3), np.linspace(0.3, 0.6, 40)])
    T = np.tile(np.eye(4), (100, 1, 1))
    T[:, 0, 3] = x
    idx = extract_waypoints(T, np.ones(100), L=4)
    assert any(40 <= i < 60 for i in idx)


def test_rotation_counts_as_path():
    """A pure rotation segment receives fill waypoints (rotation is part of the path length)."""
    n = 61
    T = np.tile(np.eye(4), (n, 1, 1))
    ang = np.linspace(0, np.pi / 2, n)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = np.cos(ang), -np.sin(ang), np.sin(ang), np.cos(ang)
    idx = extract_waypoints(T, np.ones(n), L=3)
    assert idx.tolist() == [0, 30, 60]


def test_many_gripper_changes_are_thinned_to_L():
    g = (np.arange(100) // 5) % 2
    idx = extract_waypoints(_line(100), g.astype(float), L=6)
    assert len(idx) == 6 and idx[0] == 0 and idx[-1] == 99


def test_short_trajectory_repeats_last():
    idx = extract_waypoints(_line(3), np.ones(3), L=5)
    assert len(idx) == 5 and idx[-1] == 2


def test_rejects_degenerate_input():
    with pytest.raises(ValueError):
        extract_waypoints(_line(1), np.ones(1), L=5)
