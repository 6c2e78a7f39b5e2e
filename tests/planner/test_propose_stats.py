"""Task proposal (SOAR UCB on a zone of proximal development) and run statistics."""

import math

import numpy as np
import pytest

from radar_mjx.envs import tasks
from radar_mjx.planner.propose import ProposalConfig, propose, scene_tasks, ucb_score
from radar_mjx.planner.stats import RoundLog, RoundStats, SuccessStats


def test_ucb_score_matches_the_formula():
    """1 - |succ - 0.3| + w sqrt(ln(N+1)/(n+1)); e.g. succ 0.5, n 3, N 10, w 2:
    1 - 0.2 + 2 * sqrt(ln 11 / 4) = 0.8 + 2 * 0.7742 = 2.3485."""
    cfg = ProposalConfig(zone_center=0.3, ucb_weight=2.0)
    assert ucb_score(0.5, 3, 10, cfg) == pytest.approx(0.8 + 2 * math.sqrt(math.log(11) / 4))


def test_proposal_prefers_the_zone_of_proximal_development():
    """With equal attempts, a task near 30% success ranks above one at 100% and one at 0%."""
    s = SuccessStats()
    for tid, succ in (("close_box", 10), ("open_box", 3), ("close_open_box", 0)):
        for i in range(10):
            s.record_task(tid, i < succ)
    ranked = propose(["close_box", "open_box", "close_open_box"], s, np.random.default_rng(0),
                     ProposalConfig(epsilon=0.0))
    assert [c.task_id for c in ranked] == ["open_box", "close_open_box", "close_box"]
    assert ranked[0].successes == 3 and ranked[0].attempts == 10


def test_exploration_bonus_favours_untried_tasks():
    """An untried task outranks a task in the zone once the others have many attempts."""
    s = SuccessStats()
    for i in range(100):
        s.record_task("open_box", i % 10 < 3)
    ranked = propose(["open_box", "close_box"], s, np.random.default_rng(0), ProposalConfig(epsilon=0.0))
    assert ranked[0].task_id == "close_box"


def test_epsilon_puts_a_random_candidate_first_at_about_its_rate():
    """epsilon = 0.5 over 3 candidates: the best is first about 1 - 0.5 * 2/3 = 2/3 of the time."""
    s = SuccessStats()
    rng = np.random.default_rng(1)
    firsts = [propose(["close_box", "open_box", "close_open_box"], s, rng, ProposalConfig(epsilon=0.5))[0].task_id
              for _ in range(3000)]
    assert abs(np.mean([f == "close_box" for f in firsts]) - 2 / 3) < 0.04


def test_scene_tasks_need_every_non_distractor_object():
    """The push & stack scene supports push_block and stack_block too; a container scene only
    its own task."""
    assert set(scene_tasks(tasks.get_task("push_stack_blocks").objects)) == {
        "push_block", "stack_block", "push_stack_blocks"}
    assert scene_tasks(tasks.get_task("container_cup").objects) == ("container_cup",)
    assert scene_tasks(tasks.get_task("close_box").objects, allowed={"open_box"}) == ("open_box",)


def test_success_stats_persist_as_json(tmp_path):
    """save then load keeps task (forward/reverse) and skill counts; a missing file is empty."""
    s = SuccessStats()
    s.record_task("push_block", True)
    s.record_task("push_block", False)
    s.record_task("push_block", True, "reverse")
    s.record_skill("push", True)
    p = tmp_path / "run" / "planner_stats.json"
    s.save(str(p))
    t = SuccessStats.load(str(p))
    assert t.to_dict() == s.to_dict()
    assert t.rate("push_block") == 0.5 and t.rate("push_block", "reverse") == 1.0 and t.skill_rate("push") == 1.0
    assert SuccessStats.load(str(tmp_path / "none.json")).to_dict() == {"tasks": {}, "skills": {}}
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json"):
        SuccessStats.load(str(tmp_path / "bad.json"))


def test_round_log_reports_requests_per_round_and_latency():
    """Per stage: rounds, requests per round, mean/max latency, errors and rejections."""
    log = RoundLog()
    log.add(RoundStats("plan", 1, 8, 0.5, {"timeout": 1}, {"not_lifo": 2}, retries=3))
    log.add(RoundStats("plan", 2, 2, 0.1))
    s = log.summary()["plan"]
    assert s["rounds"] == 2 and s["requests_per_round"] == 5.0
    assert s["mean_latency_s"] == pytest.approx(0.3) and s["max_latency_s"] == pytest.approx(0.5)
    assert s["errors"] == {"timeout": 1} and s["rejections"] == {"not_lifo": 2} and s["retries"] == 3


def test_planner_statistics_steer_the_next_proposal(tmp_path):
    """After close_box succeeds every time, the planner offers open_box / close_open_box first
    (closer to the 30% zone); the statistics persist with the run."""
    from planner_worlds import task_worlds

    from radar_mjx.planner import Planner, PlannerConfig, world_states

    tw = task_worlds("close_box", 1, walk=False)      # lid open: close_box and close_open_box feasible
    with Planner("scene-oracle", config=PlannerConfig(proposal=ProposalConfig(epsilon=0.0))) as pl:
        first = pl.plan_round(world_states(tw.info, tw.init, [0])).outcomes[0]
        assert first.plan.task_id == "close_box"
        for _ in range(20):
            pl.record_forward("close_box", True, skills=[("close_lid", True)])
        o = pl.plan_round(world_states(tw.info, tw.init, [0])).outcomes[0]
        assert o.candidates[-1].task_id == "close_box" and o.plan.task_id == "close_open_box"
        pl.save_stats(str(tmp_path / "stats.json"))
    assert SuccessStats.load(str(tmp_path / "stats.json")).skills == {"close_lid": [20, 20]}
