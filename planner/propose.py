"""Scene-relevant task proposal, ranked by SOAR's success-rate-targeted UCB.

Candidates are the tasks of a registry the grounded scene supports: every non-distractor object
of the task is a grounded object of the scene (same name, kind and colour). The registry is the
ten tasks (envs.tasks.TASKS), a scene file's fixed tasks, or a scene's open proposals (the
chains envs.compose derives from its objects' affordances). They are ranked by

    score_i = 1 - |succ_i - zone_center| + w * sqrt(ln(N + 1) / (n_i + 1))

(succ_i: the run's forward success rate of task i, n_i its attempts, N all attempts), a zone
of proximal development that prefers tasks the system solves about `zone_center` of the
time, plus an exploration bonus (SOAR, Zhou et al. 2024: zone_center 0.3, random pick with
p = 0.2; SOAR's w = 100 makes the bonus dominate, our default w = 1 lets the zone term count).
With probability `epsilon` a uniformly random candidate is moved to the front. The plan stage
takes the first *feasible* candidate of the ranking (its goal must not hold already).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Mapping, Sequence

import numpy as np

from radar_mjx.envs.objects import ObjectSpec
from radar_mjx.envs.tasks import TASKS, TaskSpec
from radar_mjx.planner.backend import Candidate
from radar_mjx.planner.stats import SuccessStats


@dataclasses.dataclass(frozen=True)
class ProposalConfig:
    """zone_center: target success rate. ucb_weight: w of the exploration bonus.
    epsilon: probability of putting a random candidate first."""

    zone_center: float = 0.3
    ucb_weight: float = 1.0
    epsilon: float = 0.2

    def __post_init__(self):
        if not 0.0 <= self.zone_center <= 1.0:
            raise ValueError(f"zone_center must be in [0, 1], got {self.zone_center}")
        if self.ucb_weight < 0:
            raise ValueError(f"ucb_weight must be >= 0, got {self.ucb_weight}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon}")


def _same(a: ObjectSpec, b: ObjectSpec) -> bool:
    return a.name == b.name and a.kind == b.kind and a.color == b.color


def scene_tasks(objects: Sequence[ObjectSpec], registry: Mapping[str, TaskSpec] = TASKS,
                allowed: Collection[str] | None = None) -> tuple[str, ...]:
    """Ids of registry tasks whose non-distractor objects are all among `objects`, in
    registry order (restricted to `allowed` if given)."""
    out = []
    for tid, t in registry.items():
        if allowed is not None and tid not in allowed:
            continue
        if all(any(_same(o, s) for s in objects) for o in t.objects if not o.distractor):
            out.append(tid)
    return tuple(out)


def ucb_score(success_rate: float, n_i: int, n_total: int, cfg: ProposalConfig) -> float:
    """SOAR's zone-of-proximal-development UCB score of one task."""
    bonus = math.sqrt(math.log(n_total + 1) / (n_i + 1))
    return 1.0 - abs(success_rate - cfg.zone_center) + cfg.ucb_weight * bonus


def rank(task_ids: Sequence[str], stats: SuccessStats, cfg: ProposalConfig = ProposalConfig(),
         registry: Mapping[str, TaskSpec] = TASKS) -> tuple[Candidate, ...]:
    """Candidate tasks by UCB score, best first (ties keep the order of task_ids); draws nothing."""
    n_total = stats.total_attempts()
    cands = []
    for tid in task_ids:
        n = stats.attempts(tid)
        s = stats.successes(tid)
        score = ucb_score(s / n if n else 0.0, n, n_total, cfg)
        cands.append(Candidate(tid, registry[tid].instruction, round(score, 6), s, n))
    order = sorted(range(len(cands)), key=lambda i: -cands[i].score)
    return tuple(cands[i] for i in order)


def explore(ranked: Sequence[Candidate], rng: np.random.Generator,
            cfg: ProposalConfig = ProposalConfig()) -> tuple[Candidate, ...]:
    """`ranked` with, with probability epsilon, a uniformly random candidate moved to the front:
    one uniform (and one index when it fires) from `rng`."""
    ranked = list(ranked)
    if ranked and rng.random() < cfg.epsilon:
        j = int(rng.integers(len(ranked)))
        ranked.insert(0, ranked.pop(j))
    return tuple(ranked)


def propose(task_ids: Sequence[str], stats: SuccessStats, rng: np.random.Generator,
            cfg: ProposalConfig = ProposalConfig(), registry: Mapping[str, TaskSpec] = TASKS,
            shuffle_ties: bool = False) -> tuple[Candidate, ...]:
    """Rank candidate tasks, best first (ties keep registry order, or with `shuffle_ties` a random
    order: a scene's open proposals start untried and equal, and the worlds planning together should
    not all take the first one), then `explore`.

    Draws one uniform (and one index when it fires) from `rng` per call, plus one permutation with
    shuffle_ties, so the same seed and call order give the same rankings.
    """
    if shuffle_ties and len(task_ids) > 1:
        task_ids = [task_ids[i] for i in rng.permutation(len(task_ids))]
    return explore(rank(task_ids, stats, cfg, registry), rng, cfg)
