"""Fixtures of the planner tests; the scene builders live in planner_worlds.py (a unique module name,
so they do not collide with other folders' conftest modules)."""

import pytest

from planner_worlds import task_worlds  # noqa: F401
from planner_worlds import *  # noqa: F401,F403


@pytest.fixture(scope="session")
def all_task_worlds():
    """20 walked worlds of each of the ten tasks (200 in all)."""
    return {tid: task_worlds(tid, 20, seed=1) for tid in tasks.TASK_IDS}
