"""Scripted experts solve every task and its LIFO reverse (seeded, cpu engine, 2 worlds each).

The full 100-rollout table is benchmarks/experts.py; this is the smoke test over the registry.
"""

import pytest

from radar_mjx.envs import runner, tasks


@pytest.mark.slow   # 30-80 s a task on the 2-core VM; the default suite's expert check is tests/test_cli.py's
@pytest.mark.parametrize("tid", tasks.TASK_IDS)
def test_expert_solves_forward_and_reverse(tid):
    res = runner.run_experts(tasks.get_task(tid), worlds=2, seed=0, engine="cpu")
    assert res.finite.all()
    assert res.forward.all(), (tid, res.forward_subtasks)
    assert res.reverse.all(), (tid, res.reverse_subtasks)
