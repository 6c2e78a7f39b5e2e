"""Scripted experts solve every task and its LIFO reverse (seeded, cpu engine, 2 worlds each).

The full 100-rollout table is benchmarks/experts.py; this is the smoke test over the registry.
"""

import pytest

from radar_mjx.envs import runner, tasks


# One task in the default suite (open_box: an articulated lid, the cheapest here); the other nine are
# marked slow (30-80 s each on the shared 2-core VM).
DEFAULT_TASK = "open_box"


@pytest.mark.parametrize("tid", [t if t == DEFAULT_TASK else pytest.param(t, marks=pytest.mark.slow)
                                 for t in tasks.TASK_IDS])
def test_expert_solves_forward_and_reverse(tid):
    res = runner.run_experts(tasks.get_task(tid), worlds=2, seed=0, engine="cpu")
    assert res.finite.all()
    assert res.forward.all(), (tid, res.forward_subtasks)
    assert res.reverse.all(), (tid, res.reverse_subtasks)
