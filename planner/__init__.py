"""VLM client, backends, prompts, plan validation, VQA.

    from radar_mjx.planner import Planner, world_states, vqa_checks
    planner = Planner("scene-oracle")          # embedded default; or "openai" with base_url=, model=
    plans = planner.plan_round(world_states(info, readout, worlds))
    verdicts = planner.vqa_round(vqa_checks(info, final_ro, init_ro, worlds, commands, goals))

Modules: schema (messages + JSON Schemas), validate (rejections with reasons), templates
(prompt files in prompts/), worlds (per-world inputs), backend (Protocol + registry), oracle
(`scene-oracle`), openai_backend (`openai`), vqa (three-stage check), propose (UCB task
choice), stats (round and success statistics), rounds (Planner), images (rendering, data URLs).
"""

from radar_mjx.planner.backend import BACKENDS, DEFAULT_BACKEND, VlmBackend, make_backend
from radar_mjx.planner.rounds import (PlannerConfig, PlanOutcome, PlanRound, Planner, ResolvedPlan, ResolvedStep,
                                      VqaRound)
from radar_mjx.planner.stats import RoundLog, RoundStats, SuccessStats
from radar_mjx.planner.vqa import VqaOutcome
from radar_mjx.planner.worlds import VqaCheck, WorldState, vqa_checks, world_states

__all__ = [
    "BACKENDS", "DEFAULT_BACKEND", "VlmBackend", "make_backend", "Planner", "PlannerConfig", "PlanOutcome",
    "PlanRound", "ResolvedPlan", "ResolvedStep", "VqaRound", "RoundLog", "RoundStats", "SuccessStats",
    "VqaOutcome", "VqaCheck", "WorldState", "vqa_checks", "world_states",
]
